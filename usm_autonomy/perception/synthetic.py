"""Synthetic pipe images drawn with OpenCV, for tests, benchmarks and smoke evaluation.

A textured sand seabed (low-frequency shading, grain noise, pebbles) crossed by an orange-
yellow pipe band with cylindrical shading; optional green shift (the thesis's "green light
shear": red attenuated, green boosted) and turbidity (the image-formation model
``I = J t + B_inf (1 - t)`` with one transmission ``t`` for the whole frame, reference
detection.md section 6). Labels are exact: the box of the drawn band's pixels, class 0.
This is a drawing aid for the detectors' unit tests; the training data comes from the
simulator renderer (:mod:`usm_autonomy.sim`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

__all__ = ["PipeScene", "draw_seabed", "draw_pipe_scene", "PIPE_BGR"]

#: OpenCV HSV (20, 230, 210): inside algorithm 2's bounds [18, 200, 30]..[22, 255, 255]
PIPE_BGR: tuple[int, int, int] = tuple(
    int(c) for c in cv2.cvtColor(np.array([[[20, 230, 210]]], np.uint8), cv2.COLOR_HSV2BGR)[0, 0]
)  # type: ignore[assignment]


@dataclass(frozen=True, slots=True)
class PipeScene:
    image_bgr: npt.NDArray[np.uint8]
    boxes_px: npt.NDArray[np.float64]  # (N, 4) xyxy ground truth
    class_ids: npt.NDArray[np.int64]
    mask: npt.NDArray[np.uint8]  # pipe pixels (255)


def draw_seabed(rng: np.random.Generator, hw: tuple[int, int]) -> npt.NDArray[np.float32]:
    """Sand texture in float BGR 0..255."""
    h, w = hw
    low = cv2.resize(rng.normal(0.0, 1.0, (max(2, h // 40), max(2, w // 40))).astype(np.float32),
                     (w, h), interpolation=cv2.INTER_CUBIC)
    base = np.array([95.0, 118.0, 128.0], np.float32)  # greyish sand, BGR
    img = base[None, None, :] * (1.0 + 0.15 * low[:, :, None])
    img += rng.normal(0.0, 9.0, (h, w, 1)).astype(np.float32)
    for _ in range(int(h * w / 4000)):
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        ax = (int(rng.integers(2, 9)), int(rng.integers(2, 7)))
        g = float(rng.uniform(50, 160))
        cv2.ellipse(img, c, ax, float(rng.uniform(0, 180)), 0, 360, (g, g * 1.05, g * 1.08), -1)
    return img


def draw_pipe_scene(
    rng: np.random.Generator,
    hw: tuple[int, int] = (482, 644),
    pipe: bool = True,
    angle_deg: float | None = None,
    width_px: float = 60.0,
    centre_px: tuple[float, float] | None = None,
    green_shift: float = 0.0,
    turbidity: float = 0.0,
    noise_sigma: float = 3.0,
) -> PipeScene:
    """One seabed image, with (``pipe=True``) a pipe band crossing it.

    ``green_shift`` in [0, 1] scales red down and green up; ``turbidity`` in [0, 1] is
    ``1 - t`` of the veiling-light blend towards a green-blue water colour.
    """
    if not (0.0 <= green_shift <= 1.0 and 0.0 <= turbidity <= 1.0):
        raise ValueError("green_shift and turbidity must lie in [0, 1]")
    h, w = hw
    img = draw_seabed(rng, hw)
    mask = np.zeros(hw, np.uint8)
    boxes = np.zeros((0, 4))
    if pipe:
        a = np.deg2rad(rng.uniform(0, 180) if angle_deg is None else angle_deg)
        cx, cy = centre_px if centre_px is not None else (
            w * rng.uniform(0.35, 0.65), h * rng.uniform(0.35, 0.65))
        d = np.array([np.cos(a), np.sin(a)])
        n = np.array([-d[1], d[0]])
        L = 2.0 * (h + w)
        half = width_px / 2.0
        c = np.array([cx, cy])
        poly = np.array([c - L * d - half * n, c + L * d - half * n, c + L * d + half * n,
                         c - L * d + half * n])
        # cast shadow beside the pipe (light from above-left), then the pipe itself
        shadow = np.zeros(hw, np.uint8)
        sp = poly + np.array([0.0, 0.0, 0.35 * width_px, 0.35 * width_px])[:, None] * n
        cv2.fillPoly(shadow, [np.round(sp).astype(np.int32)], 255)
        shadow_f = cv2.GaussianBlur(shadow, (0, 0), 3.0).astype(np.float32) / 255.0
        img *= (1.0 - 0.45 * shadow_f)[:, :, None]
        cv2.fillPoly(mask, [np.round(poly).astype(np.int32)], 255)
        yy, xx = np.nonzero(mask)
        if len(xx):
            # cylindrical shading across the band: brightness ~ cos of the surface normal
            off = ((xx - cx) * n[0] + (yy - cy) * n[1]) / half
            shade = 0.85 + 0.15 * np.sqrt(np.clip(1.0 - off**2, 0.0, 1.0))
            img[yy, xx] = np.asarray(PIPE_BGR, np.float32)[None, :] * shade[:, None]
            boxes = np.array([[xx.min(), yy.min(), xx.max() + 1.0, yy.max() + 1.0]])
    if green_shift > 0:
        img *= np.array([1.0 - 0.3 * green_shift, 1.0 + 0.25 * green_shift,
                         1.0 - 0.6 * green_shift], np.float32)
    if turbidity > 0:
        water = np.array([120.0, 140.0, 60.0], np.float32)
        img = img * (1.0 - turbidity) + water * turbidity
    if noise_sigma > 0:
        img += rng.normal(0.0, noise_sigma, img.shape).astype(np.float32)
    out = np.clip(img, 0, 255).astype(np.uint8)
    return PipeScene(out, boxes, np.zeros(len(boxes), np.int64), mask)

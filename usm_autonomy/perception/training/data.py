"""Labelled images for training: simulator YOLO exports and drawn scenes, plus degradations.

* :func:`load_yolo_export` reads a ``usm-autonomy sim export`` EuRoC folder: the left images
  ``mav0/cam0/data/<t_ns>.png`` and their labels ``mav0/truth/yolo/<t_ns>.txt`` (rows
  ``class cx cy w h`` normalised, classes 0 pipe segment, 1 junction/bend, 2 docking entrance).
* :func:`drawn_sample` draws a scene with :mod:`usm_autonomy.perception.synthetic` (randomised
  angle, width, green shift, turbidity, negatives of bare seabed).
* :func:`degrade` applies the domain randomisation of the reference (detection.md section 6):
  veiling-light blend (turbidity), green shift, forward-scatter blur, marine snow, noise.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from usm_autonomy.perception.synthetic import draw_pipe_scene

__all__ = ["Sample", "load_yolo_export", "drawn_sample", "degrade", "yolo_to_xyxy"]


@dataclass(frozen=True, slots=True)
class Sample:
    image_bgr: npt.NDArray[np.uint8]
    boxes_px: npt.NDArray[np.float64]  # (N, 4) xyxy
    class_ids: npt.NDArray[np.int64]
    tag: str = ""


def yolo_to_xyxy(rows: npt.NDArray[np.float64], hw: tuple[int, int]) -> npt.NDArray[np.float64]:
    """YOLO ``cx cy w h`` normalised rows -> xyxy pixels."""
    h, w = hw
    cx, cy, bw, bh = rows[:, 0] * w, rows[:, 1] * h, rows[:, 2] * w, rows[:, 3] * h
    return np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], axis=1)


def load_yolo_export(root: str | Path, rgb_images: bool = False) -> list[Sample]:
    """All labelled left images of every ``mav0`` folder under ``root``."""
    samples: list[Sample] = []
    for mav in sorted(Path(root).rglob("mav0")):
        for img_path in sorted((mav / "cam0" / "data").glob("*.png")):
            lab = mav / "truth" / "yolo" / (img_path.stem + ".txt")
            if not lab.is_file():
                continue
            img = cv2.imread(str(img_path), cv2.IMREAD_COLOR)
            if img is None:
                raise ValueError(f"cannot read image {img_path}")
            if rgb_images:
                img = img[:, :, ::-1].copy()
            rows = np.loadtxt(lab, ndmin=2) if lab.stat().st_size else np.zeros((0, 5))
            boxes = yolo_to_xyxy(rows[:, 1:5], img.shape[:2]) if len(rows) else np.zeros((0, 4))
            tag = f"sim:{mav.parent.name}"
            samples.append(Sample(img, boxes, rows[:, 0].astype(np.int64), tag))
    return samples


def degrade(image_bgr: npt.NDArray[np.uint8], rng: np.random.Generator,
            mild: bool = False) -> npt.NDArray[np.uint8]:
    """Random underwater degradations (turbidity, green shift, blur, snow, noise).

    ``mild`` (simulator frames, which already carry their water's attenuation and veiling
    light, and whose labels follow the visibility rule) uses weaker colour and turbidity
    changes so that a labelled object does not vanish.
    """
    img = image_bgr.astype(np.float32)
    k = 0.4 if mild else 1.0
    if rng.random() < 0.5:
        g = rng.uniform(0.0, 0.9 * k)
        img *= np.array([1.0 - 0.3 * g, 1.0 + 0.25 * g, 1.0 - 0.6 * g], np.float32)
    if rng.random() < 0.5:
        t = rng.uniform(0.0, 0.6 * k)
        water = np.array([rng.uniform(80, 160), rng.uniform(100, 170), rng.uniform(30, 90)],
                         np.float32)
        img = img * (1.0 - t) + water * t
    if rng.random() < 0.3:
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.5, 2.0 * k))
    if rng.random() < 0.3:
        h, w = img.shape[:2]
        for _ in range(int(rng.integers(10, 200))):
            c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
            v = float(rng.uniform(150, 255))
            cv2.circle(img, c, int(rng.integers(1, 3)), (v, v, v), -1)
    img += rng.normal(0.0, rng.uniform(0.0, 8.0), img.shape).astype(np.float32)
    img *= rng.uniform(0.6, 1.3)
    return np.clip(img, 0, 255).astype(np.uint8)


def drawn_sample(rng: np.random.Generator, hw: tuple[int, int] = (482, 644)) -> Sample:
    """A drawn scene: 15 % bare seabed, else one pipe of random angle and width."""
    sc = draw_pipe_scene(rng, hw, pipe=bool(rng.random() > 0.15),
                         width_px=float(rng.uniform(12, 110)),
                         green_shift=float(rng.uniform(0, 1) if rng.random() < 0.3 else 0.0),
                         turbidity=float(rng.uniform(0, 0.6) if rng.random() < 0.3 else 0.0))
    return Sample(sc.image_bgr, sc.boxes_px, sc.class_ids, "drawn")

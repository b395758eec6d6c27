"""Visibility labelling rule: keep only the parts of objects that can be seen in the image.

The simulator's boxes (:mod:`usm_autonomy.sim.truth`) are geometric: a pipe segment's box
bounds every surface point that is in front of the camera and not occluded, however far away
it is. In turbid water the direct signal decays as ``exp(-beta z)`` while the veiling light
grows as ``1 - exp(-beta z)`` (revised image formation model, detection.md section 6), so the
far end of a pipe fades into the background long before it stops being "in view": a box
reaching to the vanishing point cannot be matched by any detector (or a human labeller).

Rule (applied identically to training and test labels; documented in the model card):

1. local background ``B`` = normalised Gaussian blur (sigma ``bg_sigma_px``) of the image with
   all object pixels masked out;
2. an object pixel is *visible* when the RGB distance between the lightly smoothed image and
   ``B`` is at least ``min_contrast`` (in units of the 0..255 range);
3. the box of an object becomes the bounding box of its visible pixels (after a 3 x 3 opening
   that drops isolated noise pixels), restricted to its geometric box; the object keeps a box
   only with at least ``min_px`` visible pixels.

Pipe segments and dock entrances use their own instance pixels; a junction uses the pixels of
its pipe family (segments and joint) inside its geometric box, as the simulator's box does.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

__all__ = ["VisibilityRule", "contrast_map", "visible_boxes"]


@dataclass(frozen=True, slots=True)
class VisibilityRule:
    min_contrast: float = 0.08  # RGB distance / 255 between object and local background
    min_px: int = 30  # visible pixels an object needs to keep a box
    bg_sigma_px: float = 12.0

    def __post_init__(self) -> None:
        if not 0.0 < self.min_contrast < 1.0 or self.min_px < 1 or self.bg_sigma_px <= 0:
            raise ValueError("VisibilityRule: need 0 < min_contrast < 1, min_px >= 1, "
                             "bg_sigma_px > 0")


def contrast_map(image: npt.NDArray[np.uint8], object_mask: npt.NDArray[np.bool_],
                 bg_sigma_px: float = 12.0) -> npt.NDArray[np.float32]:
    """Per-pixel RGB distance (/255) of the image to its local object-free background."""
    if image.ndim != 3 or image.shape[:2] != object_mask.shape:
        raise ValueError(f"contrast_map: image {image.shape} and mask {object_mask.shape} "
                         "do not match (H, W, 3) / (H, W)")
    img = cv2.GaussianBlur(image.astype(np.float32), (3, 3), 0.0)
    bg_w = (~object_mask).astype(np.float32)
    num = cv2.GaussianBlur(img * bg_w[..., None], (0, 0), bg_sigma_px)
    den = cv2.GaussianBlur(bg_w, (0, 0), bg_sigma_px)
    bg = num / np.maximum(den, 1e-3)[..., None]
    # where the object covers the whole neighbourhood, widen the background estimate
    wide_num = cv2.GaussianBlur(img * bg_w[..., None], (0, 0), 4.0 * bg_sigma_px)
    wide_den = cv2.GaussianBlur(bg_w, (0, 0), 4.0 * bg_sigma_px)
    wide = wide_num / np.maximum(wide_den, 1e-3)[..., None]
    bg = np.where((den < 0.05)[..., None], wide, bg)
    return (np.linalg.norm(img - bg, axis=2) / 255.0).astype(np.float32)


def visible_boxes(
    image: npt.NDArray[np.uint8],
    label: npt.NDArray[np.integer],
    boxes_px: npt.NDArray[np.float64],
    class_ids: npt.NDArray[np.integer],
    instance_ids: npt.NDArray[np.integer],
    family_ids: Sequence[int],
    object_ids: Sequence[int],
    rule: VisibilityRule | None = None,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64], npt.NDArray[np.bool_]]:
    """Boxes shrunk to their visible pixels; returns (boxes, class ids, kept mask of input).

    ``family_ids``: instance ids of all pipe segments and joints (a junction's pixels);
    ``object_ids``: every labelled object instance (masked out of the background estimate).
    Class 1 (junction) uses the family pixels inside its box, other classes their own pixels.
    """
    rule = rule or VisibilityRule()
    boxes_px = np.asarray(boxes_px, np.float64).reshape(-1, 4)
    n = len(boxes_px)
    kept = np.zeros(n, bool)
    if n == 0:
        return np.zeros((0, 4)), np.zeros(0, np.int64), kept
    obj_mask = np.isin(label, np.asarray(object_ids, np.int64)) if len(object_ids) else (
        label > 0)
    contrast = contrast_map(image, obj_mask, rule.bg_sigma_px) >= rule.min_contrast
    family = np.isin(label, np.asarray(family_ids, np.int64))
    kernel = np.ones((3, 3), np.uint8)
    out: list[npt.NDArray[np.float64]] = []
    h, w = label.shape
    for k, (b, c, iid) in enumerate(zip(boxes_px, class_ids, instance_ids, strict=True)):
        x0, y0 = max(int(np.floor(b[0])), 0), max(int(np.floor(b[1])), 0)
        x1, y1 = min(int(np.ceil(b[2])) + 1, w), min(int(np.ceil(b[3])) + 1, h)
        if x1 <= x0 or y1 <= y0:
            continue
        sub = (family if int(c) == 1 else label == iid)[y0:y1, x0:x1]
        vis = (sub & contrast[y0:y1, x0:x1]).astype(np.uint8)
        vis = cv2.morphologyEx(vis, cv2.MORPH_OPEN, kernel)
        if int(vis.sum()) < rule.min_px:
            continue
        v, u = np.nonzero(vis)
        out.append(np.array([x0 + u.min(), y0 + v.min(), x0 + u.max(), y0 + v.max()], float))
        kept[k] = True
    boxes = np.vstack(out) if out else np.zeros((0, 4))
    return boxes, np.asarray(class_ids, np.int64)[kept], kept

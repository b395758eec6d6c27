"""Colour-threshold pipe detector, algorithm 2 of the thesis (section 10, "Color based pipe
detection").

The BGR image is converted to HSV (OpenCV ranges H 0..180, S and V 0..255), thresholded
with ``inRange`` between ``HSV_lower = [18, 200, 30]`` and ``HSV_upper = [22, 255, 255]``,
the mask is dilated then eroded (closing small holes), external contours are found, contours
with a pixel area outside ``[100, 100 000]`` are dropped and the remaining ones are enclosed
with bounding rectangles. The score of a box is the fraction of it the contour fills, so that
compact blobs rank above ragged ones in an mAP evaluation (the thesis published no score).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from usm_autonomy.perception.detector import DetectionSet, validate_image

__all__ = ["HsvParams", "HsvDetector", "hsv_mask"]


@dataclass(frozen=True, slots=True)
class HsvParams:
    """Parameters of algorithm 2 (defaults: the thesis's values)."""

    hsv_lower: tuple[int, int, int] = (18, 200, 30)
    hsv_upper: tuple[int, int, int] = (22, 255, 255)
    kernel_px: int = 5
    min_area_px: float = 100.0
    max_area_px: float = 100_000.0
    class_id: int = 0

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.hsv_lower), np.asarray(self.hsv_upper)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(lo > hi):
            raise ValueError(f"HSV bounds {self.hsv_lower}..{self.hsv_upper} are not ordered")
        if np.any(lo < 0) or hi[0] > 180 or np.any(hi[1:] > 255):
            raise ValueError("HSV bounds outside OpenCV's H 0..180, S/V 0..255")
        if self.kernel_px < 1:
            raise ValueError(f"kernel_px must be >= 1, got {self.kernel_px}")
        if not 0.0 <= self.min_area_px <= self.max_area_px:
            raise ValueError("contour area bounds must satisfy 0 <= min <= max")


def hsv_mask(image_bgr: npt.NDArray[np.uint8], params: HsvParams) -> npt.NDArray[np.uint8]:
    """Binary mask (0/255) of algorithm 2 lines 6-9: HSV, inRange, dilate, erode."""
    hsv = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2HSV)
    mask = cv2.inRange(hsv, np.array(params.hsv_lower, np.uint8),
                       np.array(params.hsv_upper, np.uint8))
    kernel = np.ones((params.kernel_px, params.kernel_px), np.uint8)
    mask = cv2.dilate(mask, kernel)
    return cv2.erode(mask, kernel)


class HsvDetector:
    """Algorithm 2 behind the :class:`~usm_autonomy.perception.detector.Detector` interface."""

    name = "hsv"

    def __init__(self, params: HsvParams | None = None) -> None:
        self.params = params or HsvParams()

    def detect(self, image_bgr: npt.NDArray[np.uint8]) -> DetectionSet:
        img = validate_image(image_bgr)
        p = self.params
        mask = hsv_mask(img, p)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        boxes: list[tuple[float, float, float, float]] = []
        scores: list[float] = []
        for c in contours:
            area = cv2.contourArea(c)
            if area < p.min_area_px or area > p.max_area_px:
                continue
            x, y, w, h = cv2.boundingRect(c)
            boxes.append((float(x), float(y), float(x + w), float(y + h)))
            scores.append(float(min(1.0, area / max(1.0, w * h))))
        if not boxes:
            return DetectionSet.empty()
        order = np.argsort(-np.asarray(scores), kind="stable")
        return DetectionSet(
            np.asarray(boxes)[order],
            np.full(len(boxes), p.class_id, np.int64),
            np.asarray(scores)[order],
        )

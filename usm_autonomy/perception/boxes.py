"""Box geometry shared by the detectors: IoU, non-maximum suppression, letterboxing.

NMS is the greedy per-class suppression used by single-stage detectors (a box is dropped when
its IoU with a higher-scoring box of the same class exceeds the threshold); it answers the
"trigger happy" duplicate boxes the thesis saw from YOLOv3-tiny (section 10.1.4).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from usm_autonomy.perception.preprocess import area_resize, letterbox_size

__all__ = ["iou_matrix", "nms", "Letterbox", "letterbox", "clip_boxes"]

FloatArray = npt.NDArray[np.float64]


def iou_matrix(a: npt.ArrayLike, b: npt.ArrayLike) -> FloatArray:
    """Pairwise IoU of xyxy boxes ``a`` (N, 4) and ``b`` (M, 4) -> (N, M)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x2 - x1, 0.0, None) * np.clip(y2 - y1, 0.0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0.0, inter / np.maximum(union, 1e-12), 0.0)


def nms(
    boxes: npt.ArrayLike,
    scores: npt.ArrayLike,
    iou_threshold: float = 0.5,
    class_ids: npt.ArrayLike | None = None,
    max_det: int = 100,
) -> npt.NDArray[np.int64]:
    """Greedy NMS; returns kept indices sorted by descending score.

    With ``class_ids`` the suppression is per class (boxes are offset by class so that boxes
    of different classes never overlap).
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    if len(b) != len(s):
        raise ValueError(f"nms: {len(b)} boxes but {len(s)} scores")
    if not 0.0 <= iou_threshold <= 1.0:
        raise ValueError(f"nms: iou_threshold {iou_threshold} outside [0, 1]")
    if len(b) == 0:
        return np.zeros(0, np.int64)
    if class_ids is not None:
        c = np.asarray(class_ids, dtype=np.float64).reshape(-1)
        span = float(np.max(b[:, 2:]) - min(np.min(b[:, :2]), 0.0)) + 1.0
        b = b + (c * span)[:, None]
    order = np.argsort(-s, kind="stable")
    x1, y1, x2, y2 = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    area = (x2 - x1) * (y2 - y1)
    keep: list[int] = []
    while order.size and len(keep) < max_det:
        i = int(order[0])
        keep.append(i)
        rest = order[1:]
        w = np.clip(np.minimum(x2[i], x2[rest]) - np.maximum(x1[i], x1[rest]), 0.0, None)
        h = np.clip(np.minimum(y2[i], y2[rest]) - np.maximum(y1[i], y1[rest]), 0.0, None)
        inter = w * h
        iou = inter / np.maximum(area[i] + area[rest] - inter, 1e-12)
        order = rest[iou <= iou_threshold]
    return np.asarray(keep, dtype=np.int64)


@dataclass(frozen=True, slots=True)
class Letterbox:
    """The scale and padding that map original pixels to network input pixels."""

    scale: float
    pad_x: float
    pad_y: float
    src_hw: tuple[int, int]
    dst_hw: tuple[int, int]

    def to_source(self, boxes_net: npt.ArrayLike) -> FloatArray:
        """Map xyxy boxes from network input pixels back to the source image (clipped)."""
        b = np.asarray(boxes_net, dtype=np.float64).reshape(-1, 4).copy()
        b[:, [0, 2]] = (b[:, [0, 2]] - self.pad_x) / self.scale
        b[:, [1, 3]] = (b[:, [1, 3]] - self.pad_y) / self.scale
        return clip_boxes(b, self.src_hw)

    def to_network(self, boxes_src: npt.ArrayLike) -> FloatArray:
        """Map xyxy boxes from the source image to network input pixels."""
        b = np.asarray(boxes_src, dtype=np.float64).reshape(-1, 4).copy()
        b[:, [0, 2]] = b[:, [0, 2]] * self.scale + self.pad_x
        b[:, [1, 3]] = b[:, [1, 3]] * self.scale + self.pad_y
        return b


def letterbox(
    image: npt.NDArray[np.uint8], dst_hw: tuple[int, int], pad_value: int = 114
) -> tuple[npt.NDArray[np.uint8], Letterbox]:
    """Resize keeping the aspect ratio (area resampling when shrinking) and pad (centred) to
    ``dst_hw``."""
    h, w = image.shape[:2]
    dh, dw = dst_hw
    scale, nh, nw, pad_y, pad_x = letterbox_size((h, w), dst_hw)
    if scale < 1:  # area resampling (OpenCV's INTER_AREA, ~4x faster for this factor)
        resized = area_resize(image, (nh, nw))
    else:
        resized = np.asarray(cv2.resize(image, (nw, nh), interpolation=cv2.INTER_LINEAR), np.uint8)
    out = np.full((dh, dw) + image.shape[2:], pad_value, dtype=np.uint8)
    out[pad_y:pad_y + nh, pad_x:pad_x + nw] = resized
    return out, Letterbox(scale, float(pad_x), float(pad_y), (h, w), (dh, dw))


def clip_boxes(boxes: npt.ArrayLike, hw: tuple[int, int]) -> FloatArray:
    """Clip xyxy boxes to an image of size ``hw``."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4).copy()
    b[:, [0, 2]] = np.clip(b[:, [0, 2]], 0.0, float(hw[1]))
    b[:, [1, 3]] = np.clip(b[:, [1, 3]], 0.0, float(hw[0]))
    return b

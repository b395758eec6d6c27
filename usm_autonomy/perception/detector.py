"""The detector interface shared by every pipe detector (HSV, edges, ONNX model).

A detector maps one BGR ``uint8`` image of shape ``(H, W, 3)`` to a :class:`DetectionSet`:
axis-aligned boxes in pixels (``x_min, y_min, x_max, y_max``, the convention of
:class:`usm_autonomy.core.messages.Detections`), integer class ids and scores in ``[0, 1]``.
This replaces the ``darknet_ros::BoundingBoxes`` message of the thesis (chapter 10).
Classes follow the simulator's labels: 0 pipe segment, 1 junction/bend, 2 docking entrance.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from usm_autonomy.core.messages import Detections

__all__ = [
    "CLASS_NAMES",
    "NO_CLASS",
    "PIPE_CLASSES",
    "ImageError",
    "DetectionSet",
    "Detector",
    "validate_image",
    "to_bgr",
]

#: semantic classes, index = class id (the simulator's YOLO export uses the same order)
CLASS_NAMES: tuple[str, ...] = ("pipe", "junction", "dock")
#: label of a map point or pixel without a class
NO_CLASS = -1
#: classes on the pipe axis: pipe segment and junction/bend
PIPE_CLASSES: tuple[int, ...] = (0, 1)

MIN_SIDE_PX = 8
MAX_SIDE_PX = 8192


class ImageError(ValueError):
    """An input image the detectors cannot use (wrong type, dtype, shape or size)."""


@dataclass(frozen=True, slots=True)
class DetectionSet:
    """Detections on one image: ``boxes_px`` (N, 4) xyxy float64, ``class_ids`` (N,) int64,
    ``scores`` (N,) float64."""

    boxes_px: npt.NDArray[np.float64]
    class_ids: npt.NDArray[np.int64]
    scores: npt.NDArray[np.float64]

    def __post_init__(self) -> None:
        b = np.asarray(self.boxes_px, dtype=np.float64).reshape(-1, 4)
        c = np.asarray(self.class_ids, dtype=np.int64).reshape(-1)
        s = np.asarray(self.scores, dtype=np.float64).reshape(-1)
        if not (len(b) == len(c) == len(s)):
            raise ValueError(
                f"DetectionSet: {len(b)} boxes, {len(c)} class ids and {len(s)} scores differ"
            )
        if len(b) and (np.any(b[:, 2] < b[:, 0]) or np.any(b[:, 3] < b[:, 1])):
            raise ValueError("DetectionSet: a box has x_max < x_min or y_max < y_min")
        object.__setattr__(self, "boxes_px", b)
        object.__setattr__(self, "class_ids", c)
        object.__setattr__(self, "scores", s)

    def __len__(self) -> int:
        return int(self.boxes_px.shape[0])

    @classmethod
    def empty(cls) -> DetectionSet:
        return cls(np.zeros((0, 4)), np.zeros(0, np.int64), np.zeros(0))

    def select(self, mask_or_idx: npt.ArrayLike) -> DetectionSet:
        """The subset given by a boolean mask or an index array."""
        idx = np.asarray(mask_or_idx)
        return DetectionSet(self.boxes_px[idx], self.class_ids[idx], self.scores[idx])

    def to_message(self, t_ns: int, frame_seq: int, detector: str) -> Detections:
        """The bus message for these detections."""
        return Detections(
            t_ns=t_ns,
            frame_seq=frame_seq,
            boxes_px=self.boxes_px.copy(),
            class_ids=self.class_ids.copy(),
            scores=self.scores.copy(),
            detector=detector,
        )

    @classmethod
    def from_message(cls, msg: Detections) -> DetectionSet:
        return cls(msg.boxes_px, msg.class_ids, msg.scores)


@runtime_checkable
class Detector(Protocol):
    """Anything with a name and ``detect(image_bgr) -> DetectionSet``."""

    name: str

    def detect(self, image_bgr: npt.NDArray[np.uint8]) -> DetectionSet:
        """Detect objects in one BGR uint8 image of shape (H, W, 3)."""
        ...


def validate_image(
    image: object, expected_hw: tuple[int, int] | None = None
) -> npt.NDArray[np.uint8]:
    """Check that ``image`` is a non-empty BGR ``uint8`` array (H, W, 3); return it contiguous.

    Raises :class:`ImageError` naming the problem (type, dtype, channel count, size).
    """
    if not isinstance(image, np.ndarray):
        raise ImageError(f"image must be a numpy array, got {type(image).__name__}")
    if image.size == 0:
        raise ImageError(f"image is empty (shape {image.shape})")
    if image.dtype != np.uint8:
        raise ImageError(f"image dtype must be uint8, got {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ImageError(f"image must have shape (H, W, 3) BGR, got {image.shape}")
    h, w = image.shape[:2]
    if min(h, w) < MIN_SIDE_PX or max(h, w) > MAX_SIDE_PX:
        raise ImageError(f"image size {w}x{h} px outside [{MIN_SIDE_PX}, {MAX_SIDE_PX}]")
    if expected_hw is not None and (h, w) != tuple(expected_hw):
        raise ImageError(
            f"image size {w}x{h} px does not match the expected {expected_hw[1]}x{expected_hw[0]}"
        )
    return np.ascontiguousarray(image)


def to_bgr(image: object, rgb: bool = False) -> npt.NDArray[np.uint8]:
    """Convert a grey (H, W) or (H, W, 1) image, or an RGB one (``rgb=True``), to BGR.

    Validation of dtype and size is done by :func:`validate_image` afterwards.
    """
    if not isinstance(image, np.ndarray):
        raise ImageError(f"image must be a numpy array, got {type(image).__name__}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        return np.ascontiguousarray(np.repeat(image[:, :, None], 3, axis=2))
    if rgb and image.ndim == 3 and image.shape[2] == 3:
        return np.ascontiguousarray(image[:, :, ::-1])
    return image

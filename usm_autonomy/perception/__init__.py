"""Pipe perception: detectors (HSV, edges, ONNX), temporal filter, semantic map (part IV, 16.2).

See docs/perception/README.md for the module map.
"""

from __future__ import annotations

from usm_autonomy.perception.detector import (
    CLASS_NAMES,
    NO_CLASS,
    DetectionSet,
    Detector,
    ImageError,
    validate_image,
)

__all__ = ["CLASS_NAMES", "NO_CLASS", "DetectionSet", "Detector", "ImageError", "validate_image"]

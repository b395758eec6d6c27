"""Calibration tools of thesis chapters 4-5: Allan deviation (4.2.3), stereo cameras (4.4.3)
and the camera-IMU time offset (5.1.2). Pure functions on arrays and images; the CLI wraps them.
"""

from __future__ import annotations

__all__: list[str] = []

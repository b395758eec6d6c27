"""Pressure sensor on the STIM300 AUX input: AUX voltage -> depth, and its calibration fit.

The Honeywell PX3 outputs a ratiometric 0.5-4.5 V that the STIM300 digitises on its AUX input
(thesis section 4.3.2). Depth is linear in the voltage, eq. (4.5) P = rho g D + v; section
4.3.3 fitted D = 8.86 V - 14.29 by linear least squares against a meter in seawater
(r^2 = 0.9999). ``fit_depth_calibration`` redoes that fit from (voltage, depth) pairs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from usm_autonomy.config.schema import DepthSection

__all__ = [
    "THESIS_SLOPE_M_PER_V",
    "THESIS_OFFSET_M",
    "DepthCalibrationError",
    "DepthCalibration",
    "DepthFit",
    "fit_depth_calibration",
]

#: section 4.3.3
THESIS_SLOPE_M_PER_V = 8.86
THESIS_OFFSET_M = -14.29


class DepthCalibrationError(ValueError):
    """Calibration data that cannot give a line (too few points, constant voltage, NaN)."""


@dataclass(frozen=True, slots=True)
class DepthCalibration:
    """D = slope * V + offset, depth positive down in metres (section 4.3.3)."""

    slope_m_per_v: float = THESIS_SLOPE_M_PER_V
    offset_m: float = THESIS_OFFSET_M

    def __post_init__(self) -> None:
        if not (np.isfinite(self.slope_m_per_v) and np.isfinite(self.offset_m)):
            raise DepthCalibrationError(
                f"depth calibration must be finite, got slope {self.slope_m_per_v}, "
                f"offset {self.offset_m}"
            )

    @classmethod
    def from_section(cls, section: DepthSection) -> DepthCalibration:
        return cls(section.slope_m_per_v, section.offset_m)

    def depth_m(self, voltage_v: float) -> float:
        """Depth for one AUX voltage."""
        return self.slope_m_per_v * voltage_v + self.offset_m

    def depth_m_array(self, voltage_v: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Depth for an array of AUX voltages."""
        return self.slope_m_per_v * np.asarray(voltage_v, dtype=np.float64) + self.offset_m

    def voltage_v(self, depth_m: float) -> float:
        """The voltage that reads as ``depth_m`` (the simulator's inverse)."""
        if self.slope_m_per_v == 0.0:
            raise DepthCalibrationError("a zero slope has no inverse")
        return (depth_m - self.offset_m) / self.slope_m_per_v


@dataclass(frozen=True, slots=True)
class DepthFit:
    """Least-squares line through (voltage, depth) pairs."""

    slope_m_per_v: float
    offset_m: float
    r2: float  # coefficient of determination
    n: int
    residual_std_m: float  # RMS of the residuals (n - 2 degrees of freedom)
    max_abs_residual_m: float

    @property
    def calibration(self) -> DepthCalibration:
        return DepthCalibration(self.slope_m_per_v, self.offset_m)


def fit_depth_calibration(voltage_v: npt.ArrayLike, depth_m: npt.ArrayLike) -> DepthFit:
    """Fit D = slope * V + offset by linear least squares (section 4.3.3), with r^2."""
    v = np.asarray(voltage_v, dtype=np.float64).ravel()
    d = np.asarray(depth_m, dtype=np.float64).ravel()
    if v.shape != d.shape:
        raise DepthCalibrationError(f"{v.size} voltages but {d.size} depths")
    if v.size < 2:
        raise DepthCalibrationError(f"a line needs at least 2 pairs, got {v.size}")
    if not (np.isfinite(v).all() and np.isfinite(d).all()):
        raise DepthCalibrationError("voltages and depths must be finite numbers")
    vc = v - v.mean()
    sxx = float(vc @ vc)
    if sxx <= 1e-12 * max(1.0, float(v.mean()) ** 2) * v.size:
        raise DepthCalibrationError("all voltages are equal: the slope is undetermined")
    slope = float(vc @ (d - d.mean())) / sxx
    offset = float(d.mean() - slope * v.mean())
    resid = d - (slope * v + offset)
    ss_res = float(resid @ resid)
    dc = d - d.mean()
    ss_tot = float(dc @ dc)
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0 else 1.0
    dof = max(v.size - 2, 1)
    return DepthFit(
        slope_m_per_v=slope,
        offset_m=offset,
        r2=r2,
        n=int(v.size),
        residual_std_m=float(np.sqrt(ss_res / dof)),
        max_abs_residual_m=float(np.max(np.abs(resid))),
    )

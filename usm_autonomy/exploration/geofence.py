"""The exploration geofence (section 14.4): an axis-aligned box in the map frame (NED, metres).

Frontiers are searched and evaluated only inside it. A geofence must have volume, ordered
bounds and lie inside the occupancy map; anything else raises :class:`GeofenceError` naming
the problem, so an EXPLORE request with it can be refused with that reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from usm_autonomy.mapping.occupancy import GridSpec

__all__ = ["GeofenceError", "Geofence"]

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]


class GeofenceError(ValueError):
    """A geofence that cannot be explored (no volume, inverted, outside the map, not finite)."""


@dataclass(frozen=True)
class Geofence:
    """Box ``[lo_m, hi_m]`` (NED, m) bounding the space to explore."""

    lo_m: tuple[float, float, float]
    hi_m: tuple[float, float, float]

    def __post_init__(self) -> None:
        if len(self.lo_m) != 3 or len(self.hi_m) != 3:
            raise GeofenceError(
                f"geofence bounds must be 3-vectors, got {list(self.lo_m)} / {list(self.hi_m)}"
            )
        vals = [float(v) for v in (*self.lo_m, *self.hi_m)]
        if not all(math.isfinite(v) for v in vals):
            raise GeofenceError(f"geofence bounds must be finite, got {vals}")
        for ax, (a, b) in enumerate(zip(self.lo_m, self.hi_m, strict=True)):
            if b < a:
                raise GeofenceError(
                    f"geofence bounds inverted on axis {'xyz'[ax]}: lo {a} > hi {b}"
                )
            if b == a:
                raise GeofenceError(f"geofence has no volume: axis {'xyz'[ax]} spans {a}..{b}")

    @classmethod
    def of(cls, lo_m: npt.ArrayLike, hi_m: npt.ArrayLike) -> Geofence:
        lo = np.asarray(lo_m, dtype=np.float64).reshape(-1)
        hi = np.asarray(hi_m, dtype=np.float64).reshape(-1)
        if lo.shape != (3,) or hi.shape != (3,):
            raise GeofenceError(
                f"geofence bounds must be 3-vectors, got shapes {lo.shape} / {hi.shape}"
            )
        return cls(
            (float(lo[0]), float(lo[1]), float(lo[2])),
            (float(hi[0]), float(hi[1]), float(hi[2])),
        )

    @property
    def lo(self) -> FloatArray:
        return np.asarray(self.lo_m, dtype=np.float64)

    @property
    def hi(self) -> FloatArray:
        return np.asarray(self.hi_m, dtype=np.float64)

    @property
    def volume_m3(self) -> float:
        return float(np.prod(self.hi - self.lo))

    def contains(self, points_m: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
        return np.all((p >= self.lo) & (p <= self.hi), axis=1)

    def check_in_map(self, spec: GridSpec) -> None:
        """Raise unless the geofence lies inside the map box and holds at least one cell."""
        eps = 1e-9
        if np.any(self.lo < spec.lo_m - eps) or np.any(self.hi > spec.hi_m + eps):
            raise GeofenceError(
                f"geofence {list(self.lo_m)}..{list(self.hi_m)} is outside the map "
                f"{spec.lo_m.tolist()}..{spec.hi_m.tolist()}"
            )
        lo, hi = self.index_box(spec)
        if np.any(hi <= lo):
            raise GeofenceError(
                f"geofence {list(self.lo_m)}..{list(self.hi_m)} holds no cell centre of the "
                f"{spec.resolution_m} m map"
            )

    def index_box(self, spec: GridSpec) -> tuple[IntArray, IntArray]:
        """Cell index box ``[lo, hi)`` of the cells whose centres lie in the geofence."""
        sl = spec.slices_of_box(self.lo, self.hi)
        lo = np.array([s.start for s in sl], dtype=np.int64)
        hi = np.array([s.stop for s in sl], dtype=np.int64)
        return lo, hi

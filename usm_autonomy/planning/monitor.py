"""Path monitoring (section 14.3, figure 14.17): re-check the path ahead on every map update.

``PathMonitor`` holds the active smoothed path as a dense polyline, tracks the vehicle's progress
along it (projection onto the path near the previous progress, never backwards) and checks the
remaining part with the fast distance-field sweep, confirming a reported collision with the
exact FCL check so a conservative false alarm does not stop the vehicle. A confirmed collision
ahead gives the point and arc length of the first collision and the last valid point before it
(``checkMotion(s1, s2, last_valid)``); the planner then replans with the clearance objective
from the last valid state the vehicle holds (its position, on the still-valid part of the path).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from usm_autonomy.planning.smoothing import point_segment_distance
from usm_autonomy.planning.validity import ExactChecker, FieldChecker, MotionCheck

__all__ = ["PathMonitor", "MonitorReport"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class MonitorReport:
    """Outcome of checking the remaining path."""

    collision_ahead: bool
    progress_s_m: float
    collision_s_m: float  # arc length along the whole path (nan when none)
    distance_ahead_m: float  # from the vehicle's progress to the collision (nan when none)
    point_m: FloatArray | None
    last_valid_m: FloatArray | None
    fast: MotionCheck
    confirmed_exact: bool

    def describe(self) -> str:
        if not self.collision_ahead or self.point_m is None:
            return "path ahead is clear"
        return (
            f"collision {self.distance_ahead_m:.1f} m ahead at "
            f"{np.round(self.point_m, 2).tolist()} (s = {self.collision_s_m:.1f} m)"
        )


class PathMonitor:
    """Progress tracking and collision checks of the path the vehicle follows."""

    def __init__(self, path_m: npt.ArrayLike, path_id: int = 0) -> None:
        p = np.asarray(path_m, dtype=np.float64).reshape(-1, 3)
        if p.shape[0] < 2 or not np.all(np.isfinite(p)):
            raise ValueError("a monitored path needs at least two finite points")
        self.path_m = p
        self.path_id = path_id
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        self.s_m = np.concatenate([[0.0], np.cumsum(seg)])
        self.length_m = float(self.s_m[-1])
        self.progress_s_m = 0.0

    def point_at(self, s: float) -> FloatArray:
        s = min(max(s, 0.0), self.length_m)
        return np.stack([np.interp(s, self.s_m, self.path_m[:, i]) for i in range(3)])

    def update_progress(self, p_m: npt.ArrayLike, window_m: float = 10.0) -> float:
        """Project the vehicle onto the path within ``window_m`` ahead of the last progress."""
        p = np.asarray(p_m, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(p)):
            return self.progress_s_m
        lo = self.progress_s_m
        hi = min(self.length_m, lo + window_m)
        i0 = max(int(np.searchsorted(self.s_m, lo, side="right")) - 1, 0)
        i1 = min(int(np.searchsorted(self.s_m, hi, side="right")) + 1, self.path_m.shape[0])
        seg = self.path_m[i0:i1]
        if seg.shape[0] < 2:
            return self.progress_s_m
        a = seg[:-1]
        ab = seg[1:] - a
        ll = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / ll, 0.0, 1.0)
        d = np.linalg.norm(a + t[:, None] * ab - p, axis=1)
        k = int(np.argmin(d))
        s = float(self.s_m[i0 + k] + t[k] * math.sqrt(ll[k]))
        self.progress_s_m = max(self.progress_s_m, s)
        return self.progress_s_m

    def remaining(self) -> FloatArray:
        """The path from the current progress to its end."""
        s0 = self.progress_s_m
        i = int(np.searchsorted(self.s_m, s0, side="right"))
        return np.vstack([self.point_at(s0)[None, :], self.path_m[i:]])

    def distance_to_path(self, p_m: npt.ArrayLike) -> float:
        d, _ = point_segment_distance(np.asarray(p_m, float).reshape(1, 3), self.path_m)
        return float(d[0])

    def check(
        self, fast: FieldChecker, exact: ExactChecker | None = None, lookahead_m: float = math.inf
    ) -> MonitorReport:
        """Check the remaining path (up to ``lookahead_m`` ahead)."""
        rem = self.remaining()
        if math.isfinite(lookahead_m):
            seg = np.linalg.norm(np.diff(rem, axis=0), axis=1)
            cum = np.concatenate([[0.0], np.cumsum(seg)])
            k = int(np.searchsorted(cum, lookahead_m, side="right"))
            rem = rem[: max(k + 1, 2)]
        s0 = self.progress_s_m
        mc = fast.check_motion(rem)
        if mc.valid:
            return MonitorReport(False, s0, math.nan, math.nan, None, None, mc, False)
        confirmed = True
        point, last, s_hit = mc.point_m, mc.last_valid_m, mc.s_m
        if exact is not None:
            ex = exact.check_path(rem, 0.05)
            confirmed = not ex.valid
            if confirmed:
                point, last, s_hit = ex.point_m, ex.last_valid_m, ex.s_m
        if not confirmed:
            return MonitorReport(False, s0, math.nan, math.nan, None, None, mc, False)
        return MonitorReport(True, s0, s0 + s_hit, s_hit, point, last, mc, exact is not None)

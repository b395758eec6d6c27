"""Pipe following from perception and the lost-pipe search (section 16.1, figures 16.2-16.3).

Pure core: no clock, no bus. :class:`PipeFollower` collects pipe-labelled points in NED
(``add_points``) and, each time the vehicle wants a new goal (``next_goal``), answers with one:

* **ACQUIRE**: near the first structure (its position is known, section 16.1) until enough
  pipe points lie within ``acquire_radius_m`` of it; otherwise a search geofence around it.
* **FOLLOW**: a RANSAC line (``perception.semantic_map.fit_pipe_axis``) through the pipe points
  around the *head* (the farthest pipe point seen along the axis) gives the local axis; the goal
  lies on that axis ``step_m`` ahead of the vehicle's foot point and ``standoff_m`` above the
  pipe. The goal depends on the fitted 3D axis, not on a box centre, and the direction is
  low-pass filtered and rate limited (``direction_smoothing``, ``max_turn_deg``), so the goals do
  not swing from one side of the pipe to the other as they did in section 16.1.1 with
  re-projected box centres.
* **BRIDGE**: when the goal would pass the head, the axis is extrapolated up to ``bridge_m``
  beyond it (a covered pipe section is crossed by searching ahead along the axis).
* **SEARCH**: still nothing new: a geofence from the last pipe point along the expected
  direction (``search_length_m`` x ``search_width_m``, figure 16.2) swept by a lawnmower
  pattern of goals; new pipe points beyond the last one inside it re-acquire the pipe (a hidden
  bend, figure 16.3). Otherwise the fence grows by ``expansion_factor`` up to
  ``search_expansions`` times; then **ALERT**: the runner returns to the dock and raises an
  alert for manual inspection.
* **END**: the head is within ``end_radius_m`` of the second structure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
import numpy.typing as npt

from usm_autonomy.inspection.config import PipeFollowParams
from usm_autonomy.perception.semantic_map import fit_pipe_axis

__all__ = ["Phase", "Geofence", "FollowGoal", "PipeFollower", "search_pattern", "voxel_keys"]

FloatArray = npt.NDArray[np.float64]

VOXEL_M = 0.1  # pipe points closer than this are one point


class Phase(StrEnum):
    ACQUIRE = "ACQUIRE"
    FOLLOW = "FOLLOW"
    BRIDGE = "BRIDGE"
    SEARCH = "SEARCH"
    END = "END"
    ALERT = "ALERT"


def voxel_keys(p_ned: FloatArray, voxel_m: float = VOXEL_M) -> npt.NDArray[np.int64]:
    """One int64 key per ``voxel_m`` cube (coordinates within +-100 km)."""
    q = np.floor(np.asarray(p_ned, np.float64).reshape(-1, 3) / voxel_m).astype(np.int64)
    q += 1 << 20
    return (q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2]


def _unit(v: FloatArray) -> FloatArray:
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        raise ValueError("zero-length direction")
    return np.asarray(v, np.float64) / n


def _rotate_towards(d_prev: FloatArray, d_new: FloatArray, max_rad: float) -> FloatArray:
    """``d_new`` (unit, 2D), limited to ``max_rad`` from ``d_prev``."""
    a_prev = math.atan2(d_prev[1], d_prev[0])
    da = (math.atan2(d_new[1], d_new[0]) - a_prev + math.pi) % (2 * math.pi) - math.pi
    a = a_prev + max(-max_rad, min(max_rad, da))
    return np.array([math.cos(a), math.sin(a)])


@dataclass(frozen=True, slots=True)
class Geofence:
    """A search rectangle: from ``origin_xy`` ``length_m`` along ``direction_xy`` (unit),
    ``width_m`` across, centred on the direction; ``level`` 0 is the first fence."""

    origin_xy: FloatArray
    direction_xy: FloatArray
    length_m: float
    width_m: float
    level: int

    def __post_init__(self) -> None:
        if not (self.length_m > 0 and self.width_m > 0):
            raise ValueError(f"geofence needs a positive size, got {self.length_m} x "
                             f"{self.width_m} m")

    def local(self, xy: FloatArray) -> FloatArray:
        """(N, 2) along/across coordinates of points."""
        d = self.direction_xy
        r = np.asarray(xy, np.float64).reshape(-1, 2) - self.origin_xy
        return np.column_stack([r @ d, r @ np.array([-d[1], d[0]])])

    def contains(self, xy: FloatArray) -> npt.NDArray[np.bool_]:
        s = self.local(xy)
        return (s[:, 0] >= 0) & (s[:, 0] <= self.length_m) & (np.abs(s[:, 1]) <= self.width_m / 2)

    def corners(self) -> FloatArray:
        d = self.direction_xy
        n = np.array([-d[1], d[0]])
        o, L, h = self.origin_xy, self.length_m, self.width_m / 2
        return np.stack([o - h * n, o + L * d - h * n, o + L * d + h * n, o + h * n])


def search_pattern(fence: Geofence, lane_spacing_m: float, z_m: float) -> FloatArray:
    """Lawnmower goals (K, 3) sweeping ``fence``: an odd number of lanes parallel to its
    direction, the centre lane on the expected axis, visited in boustrophedon order."""
    if lane_spacing_m <= 0:
        raise ValueError(f"lane_spacing_m must be > 0, got {lane_spacing_m}")
    n = max(1, math.ceil(fence.width_m / lane_spacing_m))
    n += 1 - n % 2
    step = fence.width_m / n
    offsets = (np.arange(n) - (n - 1) / 2) * step
    d = fence.direction_xy
    nrm = np.array([-d[1], d[0]])
    goals: list[FloatArray] = []
    for i, off in enumerate(offsets):
        ends = (0.0, fence.length_m) if i % 2 == 0 else (fence.length_m, 0.0)
        for t in ends:
            xy = fence.origin_xy + t * d + off * nrm
            goals.append(np.array([xy[0], xy[1], z_m]))
    return np.stack(goals)


@dataclass(frozen=True, slots=True)
class FollowGoal:
    p_ned: FloatArray
    yaw_rad: float
    phase: Phase
    reason: str


@dataclass
class _Axis:
    centre: FloatArray  # (3,) a point on the axis
    d_xy: FloatArray  # (2,) unit, the travel direction
    z_m: float  # axis depth near the head
    head_t: float  # along-axis coordinate of the head from ``centre``

    def at(self, t: float) -> FloatArray:
        return self.centre[:2] + t * self.d_xy

    def t_of(self, xy: FloatArray) -> float:
        return float((np.asarray(xy, np.float64)[:2] - self.centre[:2]) @ self.d_xy)

    @property
    def head_xy(self) -> FloatArray:
        return self.at(self.head_t)


@dataclass
class FollowStats:
    goals: int = 0
    searches: int = 0
    reacquired: int = 0
    axis_fits: int = 0
    heads: list[FloatArray] = field(default_factory=list)


class PipeFollower:
    """Goals along a pipe seen by perception (module docstring)."""

    def __init__(self, params: PipeFollowParams, start_xy: npt.ArrayLike, end_xy: npt.ArrayLike,
                 search_z_m: float, seed: int = 0) -> None:
        self.params = params
        self.start_xy = np.asarray(start_xy, np.float64).reshape(2)
        self.end_xy = np.asarray(end_xy, np.float64).reshape(2)
        if np.linalg.norm(self.end_xy - self.start_xy) < 1e-6:
            raise ValueError("the first and second structure are at the same position")
        self.search_z_m = float(search_z_m)
        self.rng = np.random.default_rng(seed)
        self.phase = Phase.ACQUIRE
        self.axis: _Axis | None = None
        self.stats = FollowStats()
        self._keys: set[int] = set()
        self._pts: list[FloatArray] = []
        self._p = np.zeros((0, 3))
        self._stale = False
        self.fence: Geofence | None = None
        self._pattern: list[FloatArray] = []
        self._n_at_search = 0
        self._last_goal_z = self.search_z_m
        self._fresh = False

    # -- observations ------------------------------------------------------------------------
    def add_points(self, p_ned: npt.ArrayLike) -> int:
        """Add pipe-labelled points (N, 3) in NED; returns how many were new (voxel 0.1 m)."""
        p = np.asarray(p_ned, np.float64).reshape(-1, 3)
        p = p[np.all(np.isfinite(p), axis=1)]
        if len(p) == 0:
            return 0
        keys = voxel_keys(p)
        _, first = np.unique(keys, return_index=True)
        new = [i for i in first.tolist() if int(keys[i]) not in self._keys]
        if not new:
            return 0
        self._keys.update(int(keys[i]) for i in new)
        self._pts.append(p[new])
        self._stale = True
        return len(new)

    @property
    def points(self) -> FloatArray:
        if self._stale:
            self._p = np.vstack(self._pts) if self._pts else np.zeros((0, 3))
            self._pts = [self._p]
            self._stale = False
        return self._p

    # -- axis --------------------------------------------------------------------------------
    def _fit(self, sel: npt.NDArray[np.bool_], d_ref: FloatArray) -> _Axis | None:
        """RANSAC axis through the selected points, oriented along ``d_ref``."""
        q = self.points[sel]
        if len(q) < self.params.min_points:
            return None
        try:
            fit = fit_pipe_axis(q, self.rng, inlier_tol_m=self.params.inlier_tol_m,
                                iterations=120, min_inliers=self.params.min_points)
        except ValueError:
            return None
        self.stats.axis_fits += 1
        inl = q[fit.inliers]
        d3 = fit.direction
        if float(np.linalg.norm(d3[:2])) < 0.5:  # a (near) vertical line is no pipe
            return None
        d = _unit(d3[:2])
        if d @ d_ref < 0:
            d = -d
        c = inl.mean(axis=0)
        t = (inl[:, :2] - c[:2]) @ d
        ahead = t >= np.quantile(t, 0.7)
        z = float(np.mean(inl[ahead, 2]))
        return _Axis(c, d, z, float(t.max()))

    def _region(self, ax: _Axis, behind_m: float, ahead_m: float, half_width_m: float
                ) -> npt.NDArray[np.bool_]:
        p = self.points
        r = p[:, :2] - ax.head_xy
        t = r @ ax.d_xy
        n = r @ np.array([-ax.d_xy[1], ax.d_xy[0]])
        inside: npt.NDArray[np.bool_] = (t >= -behind_m) & (t <= ahead_m) & (
            np.abs(n) <= half_width_m)
        return inside

    def _update_axis(self) -> bool:
        """Re-fit the axis around the head and move the head forward while pipe points chain
        ahead; returns whether the head advanced."""
        ax = self.axis
        assert ax is not None
        prm = self.params
        head0 = ax.head_xy.copy()
        for _ in range(6):
            sel = self._region(ax, prm.fit_window_m / 2, prm.fit_window_m, 0.35 * prm.fit_window_m)
            new = self._fit(sel, ax.d_xy)
            if new is None:
                break
            d_s = _unit(prm.direction_smoothing * ax.d_xy
                        + (1.0 - prm.direction_smoothing) * new.d_xy)
            d_s = _rotate_towards(ax.d_xy, d_s, math.radians(prm.max_turn_deg))
            head_t = (new.head_xy - new.centre[:2]) @ d_s
            cand = _Axis(new.centre, d_s, new.z_m, float(head_t))
            moved = float((cand.head_xy - ax.head_xy) @ d_s)
            if moved < 0.2:
                # keep the head where it is (the line may have shifted slightly)
                cand.head_t = cand.t_of(ax.head_xy)
                self.axis = cand
                break
            self.axis = ax = cand
        assert self.axis is not None
        advanced = float((self.axis.head_xy - head0) @ self.axis.d_xy) > 0.2
        if advanced:
            self.stats.heads.append(np.append(self.axis.head_xy, self.axis.z_m))
        return advanced

    # -- goals -------------------------------------------------------------------------------
    def _goal(self, xy: FloatArray, z: float, phase: Phase, reason: str) -> FollowGoal:
        self.phase = phase
        self._last_goal_z = float(z)
        yaw = math.atan2(self.axis.d_xy[1], self.axis.d_xy[0]) if self.axis else math.nan
        self.stats.goals += 1
        return FollowGoal(np.array([xy[0], xy[1], z]), yaw, phase, reason)

    def _start_search(self, origin_xy: FloatArray, d_xy: FloatArray, level: int) -> None:
        prm = self.params
        f = prm.expansion_factor**level
        self.fence = Geofence(np.asarray(origin_xy, np.float64), _unit(d_xy),
                              prm.search_length_m * f, prm.search_width_m * f, level)
        self._pattern = list(search_pattern(self.fence, prm.lane_spacing_m, self._last_goal_z))
        if level == 0:  # points seen since the pipe was lost count for every expansion
            self._n_at_search = len(self.points)
        self.stats.searches += 1
        self.phase = Phase.SEARCH

    def _try_reacquire(self) -> bool:
        """New pipe points inside the fence beyond its origin restart following."""
        fence = self.fence
        assert fence is not None
        p = self.points
        if len(p) <= self._n_at_search:
            return False
        s = fence.local(p[:, :2])
        inside = fence.contains(p[:, :2]) & (s[:, 0] > 0.5)
        if self.axis is None:  # acquiring: anything inside the fence
            inside = fence.contains(p[:, :2])
        if inside.sum() < self.params.min_points:
            return False
        ax = self._fit(inside, fence.direction_xy)
        if ax is None:
            return False
        self.axis = ax
        self._fresh = True
        self._update_axis()
        self.fence = None
        self._pattern = []
        self.stats.reacquired += 1
        return True

    def _acquire(self) -> bool:
        p = self.points
        near = np.linalg.norm(p[:, :2] - self.start_xy, axis=1) <= self.params.acquire_radius_m
        d_ref = _unit(self.end_xy - self.start_xy)
        ax = self._fit(near, d_ref)
        if ax is None:
            return False
        # orient away from the first structure
        far = ax.centre[:2] + ax.d_xy
        if np.linalg.norm(far - self.start_xy) < np.linalg.norm(ax.centre[:2] - self.start_xy):
            ax.d_xy = -ax.d_xy
            ax.head_t = float(((p[near][:, :2] - ax.centre[:2]) @ ax.d_xy).max())
        self.axis = ax
        self._fresh = True
        self._update_axis()
        return True

    def next_goal(self, p_vehicle_ned: npt.ArrayLike) -> FollowGoal | None:
        """The next goal for a vehicle at ``p_vehicle_ned``; None once following is over
        (``phase`` END: reached the second structure, ALERT: the pipe was not found again)."""
        pv = np.asarray(p_vehicle_ned, np.float64).reshape(3)
        prm = self.params
        if self.phase in (Phase.END, Phase.ALERT):
            return None
        if self.phase == Phase.ACQUIRE and self.fence is None:
            if not self._acquire():
                self._start_search(self.start_xy - prm.search_length_m / 2 * _unit(
                    self.end_xy - self.start_xy), self.end_xy - self.start_xy, 0)
                self.phase = Phase.ACQUIRE
        if self.fence is not None:
            if not self._try_reacquire():
                if self._pattern:
                    g = self._pattern.pop(0)
                    lvl = self.fence.level
                    return FollowGoal(g, math.nan, self.phase if self.axis is None
                                      else Phase.SEARCH,
                                      f"search geofence {lvl + 1}/{prm.search_expansions + 1} "
                                      f"({self.fence.length_m:.1f} x {self.fence.width_m:.1f} m),"
                                      f" {len(self._pattern)} goals left")
                lvl = self.fence.level
                if lvl >= prm.search_expansions:
                    self.phase = Phase.ALERT
                    self.fence = None
                    return None
                self._start_search(self.fence.origin_xy, self.fence.direction_xy, lvl + 1)
                if self.axis is None:
                    self.phase = Phase.ACQUIRE
                return self.next_goal(pv)
        ax = self.axis
        assert ax is not None
        self._update_axis()
        ax = self.axis
        assert ax is not None  # _update_axis only ever replaces the axis with a better fit
        if np.linalg.norm(ax.head_xy - self.end_xy) <= prm.end_radius_m:
            self.phase = Phase.END
            return None
        z = ax.z_m - prm.standoff_m
        t_v = ax.t_of(pv)
        t_goal = t_v + prm.step_m
        if self._fresh:  # first goal on a new axis: farther, so the turn onto it is gentle
            t_goal = min(t_v + 2.0 * prm.step_m, max(ax.head_t, t_goal))
            self._fresh = False
        if t_goal <= ax.head_t:
            return self._goal(ax.at(t_goal), z, Phase.FOLLOW, "on the fitted axis")
        t_bridge = ax.head_t + prm.bridge_m
        if t_bridge - max(t_v, ax.head_t) >= 1.5:
            return self._goal(ax.at(min(t_goal, t_bridge)), z, Phase.BRIDGE,
                              f"no pipe seen past {ax.head_t - t_v:+.1f} m: searching ahead "
                              "along the axis")
        self._start_search(ax.head_xy, ax.d_xy, 0)
        return self.next_goal(pv)

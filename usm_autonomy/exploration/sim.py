"""Fast exploration simulation for the strategy comparison of section 14.5.3.

A pure loop, no clock and no bus: the vehicle moves at constant speed along paths from the
grid planner (:mod:`usm_autonomy.exploration.gridplan`) and takes a scan every ``scan_step_m``
of travel. A scan is the thesis' ~7 m sonar-like perfect cloud: the simulator's truth cloud
(``World.perception_cloud``: the world's surface samples within range) plus the free-space
returns of a range-limited ray fan (``n_rays`` directions on a Fibonacci sphere, marched through
the voxelised true geometry; a ray that meets no surface within range marks free space to the
range, as a sonar beam without echo). Both are inserted into an ``OccupancyMap`` by its ray
casting; the frontier tracker is updated with the changed cells (dirty region), the current goal
is re-checked (dropped once it is no longer a frontier cell) and a new goal is selected by
eq. (14.11) when needed.

Coverage = known cells / explorable cells in the geofence, explorable being the cells whose
centre is above the true surface or less than half a cell below it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from usm_autonomy.exploration.frontiers import FrontierParams, FrontierTracker
from usm_autonomy.exploration.geofence import Geofence
from usm_autonomy.exploration.gridplan import GridPlanner
from usm_autonomy.exploration.selection import (
    CostWeights,
    select_goal,
    weights_for,
    wrap_angle,
)
from usm_autonomy.mapping.occupancy import GridSpec, OccupancyMap
from usm_autonomy.mapping.perfect_perception import beam_directions
from usm_autonomy.sim.world import World

__all__ = ["SimSettings", "TruthSensor", "RunResult", "run_exploration"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SimSettings:
    """Vehicle, sensor and loop settings of the comparison runs."""

    speed_m_s: float = 0.5
    scan_step_m: float = 0.5
    range_m: float = 7.0
    n_rays: int = 4000
    max_path_m: float = 400.0
    goal_tolerance_m: float = 0.5
    planner_clearance_m: float = 0.75
    frontier: FrontierParams = field(default_factory=FrontierParams)

    def __post_init__(self) -> None:
        for name in ("speed_m_s", "scan_step_m", "range_m", "max_path_m", "goal_tolerance_m"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")


class TruthSensor:
    """The perfect range-limited cloud of a simulator world, voxelised for free-space rays."""

    def __init__(self, world: World, spec: GridSpec, range_m: float, n_rays: int) -> None:
        self.world = world
        self.spec = spec
        self.range_m = float(range_m)
        idx = np.indices(spec.shape).reshape(3, -1).T
        clearance = world.clearance(spec.centre_of(idx))
        self.clearance_m = clearance.reshape(spec.shape)
        self.solid = self.clearance_m < 0.0
        self.dirs = beam_directions(n_rays)
        self._steps = np.arange(0.5, self.range_m / (0.5 * spec.resolution_m) + 1.0) * (
            0.5 * spec.resolution_m
        )

    def scan(self, p_m: npt.ArrayLike) -> FloatArray:
        """End points of one scan from ``p_m``: surface hits and no-echo rays beyond range."""
        p = np.asarray(p_m, dtype=np.float64).reshape(3)
        hits, _ = self.world.perception_cloud(p, self.range_m)
        steps = self._steps[self._steps <= self.range_m]
        pts = p[None, None, :] + self.dirs[:, None, :] * steps[None, :, None]
        idx = np.floor((pts - self.spec.origin) / self.spec.resolution_m).astype(np.int64)
        shape = np.asarray(self.spec.shape)
        inside = np.all((idx >= 0) & (idx < shape), axis=2)
        idx = np.clip(idx, 0, shape - 1)
        solid = self.solid[idx[..., 0], idx[..., 1], idx[..., 2]] & inside
        free_rays = ~np.any(solid, axis=1)
        ends = p[None, :] + self.dirs[free_rays] * (self.range_m + self.spec.resolution_m)
        return np.vstack([hits, ends])

    def explorable(self, geofence: Geofence) -> npt.NDArray[np.bool_]:
        """Cells of the geofence a perfect sensor can observe (not buried below the surface)."""
        mask = np.zeros(self.spec.shape, dtype=bool)
        sl = self.spec.slices_of_box(geofence.lo, geofence.hi)
        mask[sl] = self.clearance_m[sl] >= -0.5 * self.spec.resolution_m
        return mask


@dataclass
class RunResult:
    """One exploration run: the path, the coverage history and the figures of table 14.1."""

    strategy: str
    seed: int
    path_m: FloatArray  # (N, 3) vehicle positions, one per scan
    t_s: FloatArray  # (N,) time of each scan
    coverage: FloatArray  # (N,) coverage after each scan
    path_length_m: float
    final_coverage: float
    time_to_95_s: float  # nan when 95 % was never reached
    yaw_change_rad: float
    n_goals: int
    n_astar: int
    complete: bool  # ended because no candidate was left (not by the path cap)
    frontier_ms: list[float] = field(default_factory=list)  # update + selection per scan
    known_grid: npt.NDArray[np.bool_] | None = None


def run_exploration(
    world: World,
    spec: GridSpec,
    geofence: Geofence,
    start_m: npt.ArrayLike,
    start_yaw_rad: float,
    strategy: str,
    settings: SimSettings | None = None,
    weights: CostWeights | None = None,
    seed: int = 0,
    sensor: TruthSensor | None = None,
) -> RunResult:
    """Explore ``geofence`` from ``start_m`` with a strategy; see the module docstring."""
    st = settings if settings is not None else SimSettings()
    w = weights_for(strategy, weights)
    sensor = sensor if sensor is not None else TruthSensor(world, spec, st.range_m, st.n_rays)
    occ = OccupancyMap(spec, max_range_m=st.range_m)
    tracker = FrontierTracker(occ, geofence, st.frontier)
    planner = GridPlanner(occ, st.planner_clearance_m)
    explorable = sensor.explorable(geofence)
    n_expl = max(int(np.count_nonzero(explorable)), 1)

    pos = np.asarray(start_m, dtype=np.float64).reshape(3).copy()
    yaw = float(start_yaw_rad)
    travelled = 0.0
    yaw_total = 0.0
    positions = [pos.copy()]
    times = [0.0]
    timings: list[float] = []

    def observe() -> float:
        res = occ.insert_cloud(sensor.scan(pos), pos)
        t0 = time.perf_counter()
        tracker.update(res.changed_flat)
        return time.perf_counter() - t0

    def coverage() -> float:
        known = ~np.isnan(occ.logodds)
        return float(np.count_nonzero(known & explorable)) / n_expl

    observe()
    cov = [coverage()]
    goal: FloatArray | None = None
    path: FloatArray | None = None
    n_goals = 0
    complete = False
    idle_selections = 0
    dt_update = 0.0
    while travelled < st.max_path_m:
        t0 = time.perf_counter()
        need = goal is None or not tracker.is_frontier(goal)
        if goal is not None and not need and np.linalg.norm(goal - pos) <= st.goal_tolerance_m:
            tracker.block(goal)  # reached but still a frontier: never chase it again
            need = True
        if need:
            cand = tracker.candidates()
            sel = select_goal(cand, pos, yaw, w)
            if sel is None:
                complete = True
                timings.append((dt_update + time.perf_counter() - t0) * 1e3)
                break
            goal = sel.p_m
            n_goals += 1
            path = planner.plan(pos, goal)
            if path is None:
                tracker.block(goal)
                goal = None
                idle_selections += 1
                if idle_selections > 50:
                    break
                continue
            idle_selections = 0
        timings.append((dt_update + time.perf_counter() - t0) * 1e3)
        assert path is not None and goal is not None
        # advance one scan step along the path
        remaining = st.scan_step_m
        while remaining > 1e-9 and path.shape[0] > 1:
            seg = path[1] - pos
            d = float(np.linalg.norm(seg))
            if d <= remaining:
                move, path = seg, path[1:]
                remaining -= d
            else:
                move = seg * (remaining / d)
                remaining = 0.0
            step = float(np.linalg.norm(move))
            if step > 1e-9:
                if math.hypot(move[0], move[1]) > 1e-6:
                    heading = math.atan2(move[1], move[0])
                    yaw_total += abs(float(wrap_angle(heading - yaw)))
                    yaw = heading
                pos = pos + move
                travelled += step
        if path.shape[0] <= 1:
            path = np.vstack([pos, goal])
        positions.append(pos.copy())
        times.append(travelled / st.speed_m_s)
        dt_update = observe()
        cov.append(coverage())
    cov_a = np.asarray(cov)
    t_a = np.asarray(times)
    reach = np.flatnonzero(cov_a >= 0.95)
    return RunResult(
        strategy=strategy,
        seed=seed,
        path_m=np.asarray(positions),
        t_s=t_a,
        coverage=cov_a,
        path_length_m=travelled,
        final_coverage=float(cov_a[-1]),
        time_to_95_s=float(t_a[reach[0]]) if reach.size else math.nan,
        yaw_change_rad=yaw_total,
        n_goals=n_goals,
        n_astar=planner.n_astar,
        complete=complete,
        frontier_ms=timings,
        known_grid=~np.isnan(occ.logodds),
    )

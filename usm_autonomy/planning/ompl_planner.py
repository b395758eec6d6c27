"""Sampling-based planning with OMPL (section 14.2): BIT*, Informed RRT*, RRT* in R^3, the 3D
Dubins space (eq. 14.9) and Owen's space, then simplification, C2 smoothing and the kinematic
feasibility test, replanning with a larger turning radius when the result is infeasible.

``plan(world, start, goal, settings, limits)`` is the pure pipeline:

1. input checks (finite, inside the map, not in collision, map not empty), each failing with a
   ``PlanningError`` that names the problem and, where one exists, the nearest valid
   alternative (nearest collision-free position; for an unreachable goal the nearest position
   reachable from the start, found by flood fill of the free cells); a start or goal inside
   the safety margin is moved to the nearest valid position when that is at most
   ``adjust_max_m`` away (noted in ``attempts``);
2. OMPL solve in short slices until the time budget (BIT* with ``setStopOnSolnImprovement`` so
   every improvement is time-stamped; the search resumes where it stopped), validity from the
   fast distance-field checks (``validity.FieldChecker``); the search ends early once the cost
   is within ``converged_ratio`` of the space's obstacle-free distance (no path is shorter) or
   has stalled for ``stall_s``, which leaves the rest of the budget to the steps below;
3. ``PathSimplifier``, the natural cubic spline through the resulting waypoints (for curved
   spaces through samples of the Dubins/Owen curves), checked for collisions (fast, then exact
   FCL), path allowance and definition 12.1; infeasible curved paths are replanned with the
   turning radius times ``radius_growth``; an infeasible R^3 path is replanned in the 3D Dubins
   space (a turning radius makes it feasible by construction). When a curved space finds no
   curve at all (headings fixed at both ends leave none through a tight spot, e.g. a goal
   beside a structure), the route is planned in R^3 and rounded (fillet with the turning
   radius, spline), with fresh R^3 searches while attempts and time remain.

OMPL's ``solve()`` holds the GIL; slicing bounds how long it holds it between returns to Python
(see ``planning/worker.py`` for running the pipeline off the daemon's process).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou
from scipy import ndimage

from usm_autonomy.control.path import SplinePath
from usm_autonomy.mapping.distance_field import HALF_DIAG, DistanceField
from usm_autonomy.planning.objectives import ClearanceWeights, make_objective, score_14_6
from usm_autonomy.planning.smoothing import (
    CurvatureLimits,
    FeasibilityReport,
    SmoothingError,
    allowance,
    dedupe,
    densify,
    feasibility,
    fillet,
    spline_through,
)
from usm_autonomy.planning.spaces import SPACE_KINDS, PlanningSpace, build_space
from usm_autonomy.planning.validity import (
    BodyModel,
    ExactChecker,
    FieldChecker,
    capsule_free,
    segment_free,
    warm_up,
)

__all__ = [
    "PLANNERS",
    "PlanningError",
    "PlannerSettings",
    "PlanningWorld",
    "SolveResult",
    "PlanResult",
    "solve",
    "plan",
    "seed_ompl",
]

FloatArray = npt.NDArray[np.float64]
PLANNERS: tuple[str, ...] = ("bitstar", "informedrrtstar", "rrtstar")
ou.setLogLevel(ou.LogLevel.LOG_ERROR)


def seed_ompl(seed: int) -> bool:
    """Seed OMPL's RNG; only possible before its first use in the process (False then)."""
    try:
        ou.RNG.setSeed(int(seed))
    except RuntimeError:
        return False
    return True


class PlanningError(ValueError):
    """A planning request that cannot be served; ``code`` names the problem class.

    Codes: ``not_finite``, ``out_of_bounds``, ``in_collision``, ``empty_map``,
    ``unreachable``, ``timeout``, ``bad_settings``. ``alternative_m`` is the nearest valid
    position where one exists.
    """

    def __init__(self, code: str, message: str, alternative_m: FloatArray | None = None) -> None:
        super().__init__(message)
        self.code = code
        self.alternative_m = None if alternative_m is None else np.asarray(alternative_m, float)


@dataclass(frozen=True)
class PlannerSettings:
    """What to plan with; times in seconds, lengths in metres."""

    planner: str = "bitstar"
    space: str = "r3"
    objective: str = "length"
    time_budget_s: float = 1.0
    slice_s: float = 0.01
    turning_radius_m: float | None = None  # None: radius_factor x the vehicle's minimum
    radius_factor: float = 2.0
    radius_growth: float = 1.5
    max_attempts: int = 3
    max_pitch_rad: float = 0.35
    w_length: float = 1.0
    w_clearance: float = 1.0
    clearance_cap_m: float = 3.0
    samples_per_batch: int = 100
    simplify: bool = True
    stop_at_first: bool = False
    knot_spacing_m: float = 1.0
    exact_check: bool = True
    r3_fallback: bool = True
    allow_empty_map: bool = False
    adjust_max_m: float = 0.0  # move a start/goal inside the margin at most this far
    converged_ratio: float = 1.01  # stop once the cost is this close to its lower bound
    stall_s: float = 0.5  # stop when the best cost has not improved by 0.5 % for this long

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise PlanningError(
                "bad_settings", f"unknown planner {self.planner!r} (known: {', '.join(PLANNERS)})"
            )
        if self.space not in SPACE_KINDS:
            raise PlanningError(
                "bad_settings", f"unknown space {self.space!r} (known: {', '.join(SPACE_KINDS)})"
            )
        if self.objective not in ("length", "clearance"):
            raise PlanningError("bad_settings", f"unknown objective {self.objective!r}")
        if not (math.isfinite(self.time_budget_s) and self.time_budget_s > 0.0):
            raise PlanningError(
                "bad_settings", f"time budget must be > 0 s, got {self.time_budget_s}"
            )
        if not self.slice_s > 0.0:
            raise PlanningError("bad_settings", f"slice must be > 0 s, got {self.slice_s}")
        if not self.converged_ratio >= 1.0:
            raise PlanningError(
                "bad_settings", f"converged_ratio must be >= 1, got {self.converged_ratio}"
            )
        if not self.stall_s > 0.0:
            raise PlanningError("bad_settings", f"stall_s must be > 0 s, got {self.stall_s}")


@dataclass
class PlanningWorld:
    """The map as the planner sees it: distance field, body, fast and (lazy) exact checkers."""

    field: DistanceField
    body: BodyModel
    n_observed: int
    checker: FieldChecker = field(init=False)
    _exact: ExactChecker | None = field(default=None, init=False, repr=False)
    _passable: npt.NDArray[np.bool_] | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        warm_up()
        self.checker = FieldChecker(self.field, self.body)

    @classmethod
    def from_map(
        cls, occ: Any, body: BodyModel, d_max_m: float = 5.0, unknown_is_occupied: bool = False
    ) -> PlanningWorld:
        """From an ``OccupancyMap`` (rebuilds the distance field)."""
        f = DistanceField.from_map(occ, d_max_m, unknown_is_occupied)
        n_obs = int(occ.spec.n_cells - np.count_nonzero(occ.unknown_mask()))
        return cls(f, body, n_obs)

    @property
    def exact(self) -> ExactChecker:
        if self._exact is None:
            self._exact = ExactChecker.from_field(self.field, self.body)
        return self._exact

    def invalidate(self) -> None:
        """Drop the cached exact checker and passable mask after the field changed."""
        self._exact = None
        self._passable = None

    @property
    def passable(self) -> npt.NDArray[np.bool_]:
        """Cells whose centre holds the body in any heading (flood fills, alternatives)."""
        if self._passable is None:
            res = self.field.spec.resolution_m
            ch = self.checker
            need = ch.radius_m + ch.half_axis_m + 0.5 * ch.step_m + HALF_DIAG * res
            self._passable = self.field.dist_m > need
        return self._passable


@dataclass
class SolveResult:
    """One OMPL run: states (N, 4) x, y, z, yaw and the curve through them."""

    exact: bool
    states: FloatArray
    polyline: FloatArray
    cost: float
    length_m: float
    first_solution_s: float
    solve_s: float
    history: list[tuple[float, float]]
    status: str
    space: str
    turning_radius_m: float
    stop: str = "deadline"  # why the search ended: deadline, first, converged, stalled


@dataclass
class PlanResult:
    """A planned, smoothed path and how it was obtained (see the module docstring)."""

    ok: bool
    reason: str
    knots_m: FloatArray  # spline knots: what goes into a Path message
    smooth_m: FloatArray  # spline samples every 0.1 m
    raw_m: FloatArray  # the planner's curve (after simplification)
    spline: SplinePath | None
    length_m: float
    min_clearance_m: float
    exact_collision_free: bool
    feasibility: FeasibilityReport | None
    allowance_max_m: float
    allowance_ok: bool
    planning_time_s: float
    first_solution_s: float
    solve_time_s: float
    history: list[tuple[float, float]]
    space: str
    planner: str
    objective: str
    turning_radius_m: float
    cost: float
    score_14_6: float
    attempts: list[str]


def _yaw_towards(a: FloatArray, b: FloatArray) -> float:
    d = b - a
    return math.atan2(d[1], d[0]) if np.hypot(d[0], d[1]) > 1e-9 else 0.0


def _make_planner(name: str, si: Any, samples_per_batch: int) -> Any:
    if name == "bitstar":
        pl = og.BITstar(si)
        pl.setStopOnSolnImprovement(True)
        pl.setSamplesPerBatch(int(samples_per_batch))
        return pl
    if name == "informedrrtstar":
        return og.InformedRRTstar(si)
    return og.RRTstar(si)


class _SegmentValidator(ob.MotionValidator):
    """Motion check in R^3: the body's capsule swept along the segment (fast field check)."""

    def __init__(self, si: Any, checker: FieldChecker) -> None:
        super().__init__(si)
        f = checker.field
        o = f.spec.origin
        self._args = (f.dist_m, float(o[0]), float(o[1]), float(o[2]), f.spec.resolution_m)
        self._tail = (checker.half_axis_m, checker.radius_m, checker.step_m)

    def checkMotion(self, s1: Any, s2: Any) -> bool:  # noqa: N802 (OMPL's name)
        return bool(
            segment_free(*self._args, s1[0], s1[1], s1[2], s2[0], s2[1], s2[2], *self._tail)
        )


class _SlopeLimitedValidator(ob.MotionValidator):
    """3D Dubins motions: depth slope |dz| / L_xy within tan(max pitch), then OMPL's discrete
    state checks along the curve (the thesis' space has no pitch limit of its own)."""

    def __init__(self, si: Any, base: Any, dubins: Any, max_slope: float) -> None:
        super().__init__(si)
        self._base = base
        self._dub = dubins
        self._max_slope = max_slope

    def checkMotion(self, s1: Any, s2: Any) -> bool:  # noqa: N802 (OMPL's name)
        dz = abs(s2[1][0] - s1[1][0])
        if dz > 1e-9 and dz > self._max_slope * self._dub.distance(s1[0], s2[0]):
            return False
        return bool(self._base.checkMotion(s1, s2))


@dataclass
class _Problem:
    ps: PlanningSpace
    ss: Any
    si: Any
    planner: Any
    objective: Any
    keep: list[Any]
    lower_bound: float = 0.0


def _setup(
    world: PlanningWorld,
    ps: PlanningSpace,
    start: FloatArray,
    goal: FloatArray,
    start_yaw: float,
    goal_yaw: float,
    st: PlannerSettings,
) -> _Problem:
    ss = og.SimpleSetup(ps.space)
    si = ss.getSpaceInformation()
    ch = world.checker
    f = world.field
    o = f.spec.origin
    d, ox, oy, oz, res = f.dist_m, float(o[0]), float(o[1]), float(o[2]), f.spec.resolution_m
    keep: list[Any] = []
    if ps.kind == "r3":
        r = ch.radius_m

        def valid(s: Any) -> bool:
            return bool(
                capsule_free(d, ox, oy, oz, res, s[0], s[1], s[2], 0.0, 0.0, 0.0, 0.0, r, 1.0)
            )

        ss.setStateValidityChecker(valid)
        mv = _SegmentValidator(si, ch)
        si.setMotionValidator(mv)
        keep += [valid, mv]
    else:
        a = ch.half_axis_m
        step = ch.step_m
        # states are checked every `step` along the curve: cover the gap between them,
        # including the sweep of the axis ends as the heading turns
        r = ch.radius_m + 0.5 * step * (1.0 + a / ps.turning_radius_m)
        xyz = ps.xyz
        yaw = ps.yaw

        def valid_h(s: Any) -> bool:
            x, y, z = xyz(s)
            h = yaw(s)
            return bool(
                capsule_free(d, ox, oy, oz, res, x, y, z, math.cos(h), math.sin(h), 0.0, a, r, step)
            )

        ss.setStateValidityChecker(valid_h)
        si.setStateValidityCheckingResolution(step / max(ps.space.getMaximumExtent(), 1e-9))
        keep.append(valid_h)
        if ps.kind == "dubins" and 0.0 < st.max_pitch_rad < math.pi / 2:
            si.setup()  # creates OMPL's discrete motion validator, which we wrap
            mv_d = _SlopeLimitedValidator(
                si, si.getMotionValidator(), ps.space.getSubspace(0), math.tan(st.max_pitch_rad)
            )
            si.setMotionValidator(mv_d)
            keep.append(mv_d)
    weights = ClearanceWeights(st.w_length, st.w_clearance, st.clearance_cap_m)
    obj = make_objective(st.objective, si, ps, ch, weights)
    ss.setOptimizationObjective(obj)
    s0 = ps.make_state(start, start_yaw)
    g0 = ps.make_state(goal, goal_yaw)
    ss.setStartAndGoalStates(s0, g0)
    pl = _make_planner(st.planner, si, st.samples_per_batch)
    ss.setPlanner(pl)
    keep += [obj, s0, g0]
    # no path is shorter than the space's own obstacle-free distance (Dubins obeys the
    # triangle inequality, and sqrt(L^2 + dz^2) is subadditive): the bound of the early stop
    lower = ps.length_3d(s0, g0) if st.objective == "length" else 0.0
    return _Problem(ps, ss, si, pl, obj, keep, lower)


def solve(
    world: PlanningWorld,
    ps: PlanningSpace,
    start: FloatArray,
    goal: FloatArray,
    start_yaw: float,
    goal_yaw: float,
    st: PlannerSettings,
    deadline: float,
    hard_deadline: float | None = None,
) -> SolveResult:
    """Run the planner in slices until ``deadline`` (perf_counter), or with ``stop_at_first``
    the first solution, or once the best cost is within ``converged_ratio`` of its lower bound
    or has not improved by more than 0.5 % for ``stall_s``; then simplify the best path
    (finishing before ``hard_deadline``, the end of the whole request's budget)."""
    pr = _setup(world, ps, start, goal, start_yaw, goal_yaw, st)
    t0 = time.perf_counter()
    history: list[tuple[float, float]] = []
    first = math.nan
    ss, pl = pr.ss, pr.planner
    status = "no solution"
    stop = "deadline"
    mark_cost, mark_t = math.inf, t0  # the last improvement by more than 0.5 %
    while True:
        now = time.perf_counter()
        remaining = deadline - now
        if remaining <= 1e-4:
            break
        res = ss.solve(min(st.slice_s, remaining))
        status = res.asString()
        if ss.haveExactSolutionPath():
            if st.planner == "bitstar":
                c = float(pl.bestCost().value())
            else:
                c = float(ss.getSolutionPath().cost(pr.objective).value())
            if not history or c < history[-1][1] - 1e-9:
                history.append((time.perf_counter() - t0, c))
                if math.isnan(first):
                    first = history[0][0]
            if st.stop_at_first:
                stop = "first"
                break
            if pr.lower_bound > 0.0 and history[-1][1] <= st.converged_ratio * pr.lower_bound:
                stop = "converged"
                break
            if c < 0.995 * mark_cost:
                mark_cost, mark_t = c, time.perf_counter()
            if time.perf_counter() - mark_t > st.stall_s:
                stop = "stalled"
                break
    solve_s = time.perf_counter() - t0
    if not ss.haveExactSolutionPath():
        return SolveResult(
            False,
            np.empty((0, 4)),
            np.empty((0, 3)),
            math.inf,
            math.inf,
            first,
            solve_s,
            history,
            status,
            ps.kind,
            ps.turning_radius_m,
            stop,
        )
    path = og.PathGeometric(ss.getSolutionPath())
    if st.simplify:
        simp = og.PathSimplifier(pr.si, ss.getProblemDefinition().getGoal(), pr.objective)
        if ps.kind == "r3":
            simp.simplifyMax(path)
        else:
            end = deadline if hard_deadline is None else hard_deadline
            left = end - time.perf_counter()
            simp.simplify(path, max(0.01, min(0.1 * st.time_budget_s, 0.25 * left)))
    states = ps.path_to_array(path)
    poly = ps.dense_points(path, world.checker.step_m)
    cost = float(path.cost(pr.objective).value())
    length = float(np.sum(np.linalg.norm(np.diff(poly, axis=0), axis=1)))
    return SolveResult(
        True,
        states,
        poly,
        cost,
        length,
        first,
        solve_s,
        history,
        status,
        ps.kind,
        ps.turning_radius_m,
        stop,
    )


# -- input checks -------------------------------------------------------------------------
def _nearest_passable(
    world: PlanningWorld, p: FloatArray, mask: npt.NDArray[np.bool_] | None = None
) -> FloatArray | None:
    """Centre of the passable cell nearest to ``p``: searched in boxes around ``p`` that
    double in size (a nearby answer costs a few thousand cells, not the whole grid)."""
    m = world.passable if mask is None else mask
    spec = world.field.spec
    shape = np.asarray(spec.shape)
    ip = np.clip(spec.index_of(p)[0], 0, shape - 1)
    half = 4
    while True:
        lo = np.maximum(ip - half, 0)
        hi = np.minimum(ip + half + 1, shape)
        sub = m[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
        idx = np.argwhere(sub)
        whole = bool(np.all(lo == 0) and np.all(hi == shape))
        if idx.shape[0]:
            c = spec.centre_of(idx + lo)
            d2 = np.sum((c - p) ** 2, axis=1)
            k = int(np.argmin(d2))
            # a cell outside the box could only be nearer if the box's faces are closer
            # than the best candidate
            reach = (half + 0.5) * spec.resolution_m
            if whole or d2[k] <= reach * reach:
                return c[k]
        elif whole:
            return None
        half *= 2


def _check_point(world: PlanningWorld, p: FloatArray, yaw: float, name: str, curved: bool) -> None:
    spec = world.field.spec
    if not np.all(np.isfinite(p)):
        raise PlanningError("not_finite", f"{name} {p.tolist()} is not finite")
    if not bool(spec.contains(p)[0]):
        inside = np.clip(p, spec.lo_m + 1e-6, spec.hi_m - 1e-6)
        alt = _nearest_passable(world, inside)
        raise PlanningError(
            "out_of_bounds",
            f"{name} {np.round(p, 3).tolist()} lies outside the map bounds "
            f"{spec.lo_m.tolist()} .. {spec.hi_m.tolist()}",
            alt,
        )
    ch = world.checker
    axis = np.array([[math.cos(yaw), math.sin(yaw), 0.0]]) if curved else None
    margin = float(ch.margin(p[None, :], axis)[0])
    if margin <= 0.0:
        alt = _nearest_passable(world, p)
        where = "" if alt is None else f"; nearest valid position {np.round(alt, 2).tolist()}"
        raise PlanningError(
            "in_collision",
            f"{name} {np.round(p, 3).tolist()} is in collision (clearance margin "
            f"{margin:.2f} m for body radius {ch.radius_m:.2f} m){where}",
            alt,
        )


def _admit_point(
    world: PlanningWorld,
    p: FloatArray,
    yaw: float,
    name: str,
    curved: bool,
    adjust_max_m: float,
    notes: list[str],
) -> FloatArray:
    """``p`` when it is valid; the nearest valid position when ``p`` lies inside the safety
    margin and that position is at most ``adjust_max_m`` away (noted); else the error."""
    try:
        _check_point(world, p, yaw, name, curved)
        return p
    except PlanningError as exc:
        alt = exc.alternative_m
        if exc.code != "in_collision" or alt is None:
            raise
        d = float(np.linalg.norm(alt - p))
        if d > adjust_max_m:
            raise
        _check_point(world, alt, yaw, name, curved)
        notes.append(f"{name} moved {d:.2f} m out of the safety margin to "
                     f"{np.round(alt, 2).tolist()}")
        return np.asarray(alt, dtype=np.float64)


def _unreachable(world: PlanningWorld, start: FloatArray, goal: FloatArray) -> PlanningError | None:
    """Flood fill of the passable cells: an error if the goal is not in the start's region."""
    spec = world.field.spec
    lab, _ = ndimage.label(world.passable)
    si = tuple(int(v) for v in spec.index_of(start)[0])
    gi = tuple(int(v) for v in spec.index_of(goal)[0])
    ls, lg = lab[si], lab[gi]
    if ls == 0:
        near = _nearest_passable(world, start)
        if near is None:
            return None
        ls = lab[tuple(int(v) for v in spec.index_of(near)[0])]
    if ls != 0 and lg == ls:
        return None
    alt = _nearest_passable(world, goal, lab == ls)
    where = "" if alt is None else f"; nearest reachable position {np.round(alt, 2).tolist()}"
    return PlanningError(
        "unreachable",
        f"goal {np.round(goal, 2).tolist()} is not reachable from the start "
        f"(separated by obstacles for body radius {world.checker.radius_m:.2f} m){where}",
        alt,
    )


def _smooth_check(
    world: PlanningWorld,
    knots: FloatArray,
    raw: FloatArray,
    limits: CurvatureLimits,
    exact_check: bool,
) -> tuple[SplinePath, FeasibilityReport, bool, float, float, bool, FloatArray]:
    spline = spline_through(knots)
    rep = feasibility(spline, limits, 0.1)
    pts, _tans, alpha, near = allowance(spline, raw, 0.1)
    ch = world.checker
    margin_near = ch.margin(near)
    allowance_ok = bool(np.all(alpha < margin_near))
    mc = ch.check_motion(pts)
    free = mc.valid
    if not free and exact_check:
        free = world.exact.check_path(pts, 0.05).valid
    elif free and exact_check:
        # conservative fast check passed: the exact check must agree (kept as an assertion
        # of the invariant the tests exercise; cheap compared with planning)
        free = world.exact.check_path(pts, 0.1).valid
    c_min, _ = ch.path_clearance(pts)
    return spline, rep, free, float(alpha.max()), c_min + 0.5 * ch.step_m, allowance_ok, pts


def _knots_for(sol: SolveResult, spacing: float) -> FloatArray:
    if sol.space == "r3":
        return dedupe(sol.states[:, :3])
    # curved spaces: samples of the Dubins/Owen curve
    return dedupe(_resample(sol.polyline, spacing))


def _resample(poly: FloatArray, spacing: float) -> FloatArray:
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if cum[-1] <= 0.0:
        return poly[:1].copy()
    n = max(2, int(math.ceil(cum[-1] / spacing)) + 1)
    s = np.linspace(0.0, cum[-1], n)
    return np.stack([np.interp(s, cum, poly[:, i]) for i in range(3)], axis=1)


def plan(
    world: PlanningWorld,
    start_m: npt.ArrayLike,
    goal_m: npt.ArrayLike,
    settings: PlannerSettings,
    limits: CurvatureLimits,
    start_yaw_rad: float = math.nan,
    goal_yaw_rad: float = math.nan,
) -> PlanResult:
    """Plan, smooth and check a path; raises ``PlanningError`` when no path can be given."""
    t_start = time.perf_counter()
    deadline = t_start + settings.time_budget_s
    start = np.asarray(start_m, dtype=np.float64).reshape(-1)
    goal = np.asarray(goal_m, dtype=np.float64).reshape(-1)
    if start.shape != (3,) or goal.shape != (3,):
        raise PlanningError("not_finite", "start and goal must be 3-vectors")
    if world.n_observed == 0 and not settings.allow_empty_map:
        raise PlanningError(
            "empty_map", "the map is empty: no cell has been observed yet, nothing to plan on"
        )
    curved = settings.space != "r3"
    rho_min = limits.min_turning_radius_m
    rho = (
        settings.turning_radius_m if settings.turning_radius_m else settings.radius_factor * rho_min
    )
    syaw = start_yaw_rad if math.isfinite(start_yaw_rad) else _yaw_towards(start, goal)
    attempts: list[str] = []
    start = _admit_point(world, start, syaw, "start", curved, settings.adjust_max_m, attempts)

    def goal_heading(g: FloatArray) -> float:
        # a free goal heading: along the chord (a mission's next leg usually continues ahead)
        return goal_yaw_rad if math.isfinite(goal_yaw_rad) else _yaw_towards(start, g)

    goal = _admit_point(
        world, goal, goal_heading(goal), "goal", curved, settings.adjust_max_m, attempts
    )
    gyaw = goal_heading(goal)
    spec = world.field.spec
    lo, hi = spec.lo_m, spec.hi_m
    space = settings.space
    best: PlanResult | None = None
    st = settings
    reserve = min(0.15 * settings.time_budget_s, 0.3)
    fell_back = False  # a curved space found nothing and R^3 took over
    for attempt in range(max(1, settings.max_attempts)):
        now = time.perf_counter()
        if attempt > 0 and deadline - now < 0.1 * settings.time_budget_s:
            break
        ps = build_space(space, lo, hi, rho, settings.max_pitch_rad)
        # leave room for a replan with a larger radius unless this is the last attempt
        share = 0.5 if attempt < settings.max_attempts - 1 else 1.0
        t_end = now + share * max(deadline - reserve - now, 0.0)
        sol = solve(world, ps, start, goal, syaw, gyaw, st, t_end, deadline - reserve)
        if not sol.exact:
            attempts.append(f"{space}(rho={rho:.2f}): no solution ({sol.status})")
            if best is not None:
                break
            if space != "r3" and settings.r3_fallback and not fell_back:
                # fixed headings at both ends can leave no curve through a tight spot:
                # plan the route in R^3 and round it with the turning radius (fillet, spline)
                fell_back = True
                space = "r3"
                st = replace(settings, space="r3")
                if math.isfinite(goal_yaw_rad):
                    attempts.append("r3 fallback: the requested goal heading is not kept")
                continue
            err = _unreachable(world, start, goal)
            if err is not None:
                raise err
            raise PlanningError(
                "timeout",
                f"no collision-free path found within {settings.time_budget_s:.2f} s "
                f"({settings.planner} in {space}); the goal may be reachable with more time",
            )
        spacing = min(settings.knot_spacing_m, rho / 3.0)
        knots = _knots_for(sol, spacing)
        result = None
        filleted = False
        for _refine in range(4):
            try:
                spline, rep, free, a_max, c_min, a_ok, pts = _smooth_check(
                    world, knots, sol.polyline, limits, settings.exact_check
                )
            except SmoothingError as exc:
                attempts.append(f"{space}: smoothing failed: {exc}")
                break
            result = PlanResult(
                ok=free and rep.feasible,
                reason=""
                if free and rep.feasible
                else (rep.reason if free else "smoothed path collides"),
                knots_m=spline.waypoints,
                smooth_m=pts,
                raw_m=sol.polyline,
                spline=spline,
                length_m=spline.length_m,
                min_clearance_m=c_min,
                exact_collision_free=free,
                feasibility=rep,
                allowance_max_m=a_max,
                allowance_ok=a_ok,
                planning_time_s=0.0,
                first_solution_s=sol.first_solution_s,
                solve_time_s=sol.solve_s,
                history=sol.history,
                space=space,
                planner=settings.planner,
                objective=settings.objective,
                turning_radius_m=rho if space != "r3" else math.nan,
                cost=sol.cost,
                score_14_6=score_14_6(
                    pts,
                    world.checker,
                    settings.w_length,
                    settings.w_clearance,
                    settings.clearance_cap_m,
                )[0],
                attempts=attempts,
            )
            if free and rep.feasible:
                break
            if free and space != "r3" and spacing < rho:
                # curvature overshoot of the spline at the curve's transitions: coarser knots
                spacing = min(2.0 * spacing, rho)
                knots = _knots_for(sol, spacing)
            elif free and space == "r3" and not filleted:
                # sharp corners of the piecewise-linear path: round them with the radius
                filleted = True
                knots = _resample(fillet(sol.states[:, :3], rho, 0.25), rho / 3.0)
            elif not free:
                # the spline swung into an obstacle: hug the piecewise path more closely
                knots = dedupe(densify(knots, max(0.5, 0.5 * _max_seg(knots))))
            else:
                break
        if result is None:
            continue
        verdict = f"ok ({sol.stop})" if result.ok else result.reason
        attempts.append(f"{space}(rho={rho:.2f}): {verdict}" if space != "r3" else f"r3: {verdict}")
        if (
            best is None
            or (result.ok and not best.ok)
            or (result.ok == best.ok and result.length_m < best.length_m and result.ok)
        ):
            best = result
        if result.ok:
            break
        if space == "r3":
            if not settings.r3_fallback:
                break
            if fell_back:
                # the curved space had no curve: another R^3 search (fresh samples, another
                # route through the tight spot) while attempts and time remain
                continue
            space = "dubins"  # a turning radius makes the path feasible by construction
            st = replace(settings, space="dubins")
        else:
            rho *= settings.radius_growth
    if best is None:
        raise PlanningError("timeout", "no smoothable path found within the time budget")
    best.planning_time_s = time.perf_counter() - t_start
    best.attempts = attempts
    return best


def _max_seg(p: FloatArray) -> float:
    if p.shape[0] < 2:
        return 0.0
    return float(np.max(np.linalg.norm(np.diff(p, axis=0), axis=1)))

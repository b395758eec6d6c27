"""Planner robustness: start/goal moved out of the safety margin, the R^3 fallback when the 3D
Dubins space finds no curve, the early stop at the lower bound, the local nearest-cell search."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from usm_autonomy.mapping import synthetic
from usm_autonomy.mapping.occupancy import GridSpec, OccupancyMap
from usm_autonomy.planning.ompl_planner import (
    PlannerSettings,
    PlanningError,
    PlanningWorld,
    _nearest_passable,
    plan,
    solve,
)
from usm_autonomy.planning.smoothing import CurvatureLimits
from usm_autonomy.planning.spaces import build_space
from usm_autonomy.planning.validity import BodyModel

LO = np.array([0.0, 0.0, 0.0])
HI = np.array([30.0, 20.0, 10.0])


def _world(points: np.ndarray, body: BodyModel) -> PlanningWorld:
    occ = OccupancyMap(GridSpec.from_bounds(LO, HI, 0.5))
    occ.set_occupied(points)
    occ.logodds[np.isnan(occ.logodds)] = occ.params.l_min
    return PlanningWorld.from_map(occ, body)


@pytest.fixture(scope="module")
def pocket(body: BodyModel) -> PlanningWorld:
    """A dead-end pocket 3 m wide, open towards -x: too narrow to turn round in."""
    pts = np.concatenate([
        synthetic.box_surface([16.5, 10.0, 5.0], [1.0, 6.0, 6.0], 0.2),  # closed end
        synthetic.box_surface([13.0, 7.5, 5.0], [7.0, 1.0, 6.0], 0.2),  # side wall
        synthetic.box_surface([13.0, 12.5, 5.0], [7.0, 1.0, 6.0], 0.2),  # side wall
        synthetic.box_surface([13.0, 10.0, 1.5], [7.0, 6.0, 1.0], 0.2),  # roof
        synthetic.box_surface([13.0, 10.0, 8.5], [7.0, 6.0, 1.0], 0.2),  # floor
    ])
    return _world(pts, body)


def test_goal_inside_the_margin_is_moved_when_close_enough(
    pocket: PlanningWorld, limits: CurvatureLimits
) -> None:
    goal = np.array([15.6, 10.0, 5.0])  # 0.4 m from the closed end: inside the margin
    assert pocket.checker.margin(goal[None])[0] <= 0.0
    st = PlannerSettings(space="r3", time_budget_s=0.5)
    with pytest.raises(PlanningError) as e:
        plan(pocket, [4.0, 10.0, 5.0], goal, st, limits)
    assert e.value.code == "in_collision" and e.value.alternative_m is not None
    moved = PlannerSettings(space="r3", time_budget_s=0.5, adjust_max_m=3.0)
    res = plan(pocket, [4.0, 10.0, 5.0], goal, moved, limits)
    assert res.ok
    assert any(a.startswith("goal moved") for a in res.attempts)
    end = res.smooth_m[-1]
    assert np.allclose(end, e.value.alternative_m) and np.linalg.norm(end - goal) <= 3.0
    assert pocket.exact.check_path(res.smooth_m, 0.05).valid
    # too far to move: the error stands
    with pytest.raises(PlanningError, match="in collision"):
        plan(pocket, [4.0, 10.0, 5.0], goal, PlannerSettings(space="r3", time_budget_s=0.5,
                                                             adjust_max_m=0.05), limits)


def test_dubins_without_a_curve_falls_back_to_r3(
    pocket: PlanningWorld, limits: CurvatureLimits
) -> None:
    start = np.array([4.0, 10.0, 5.0])
    goal = np.array([13.0, 10.0, 5.0])
    # arriving deep in the pocket facing its opening needs a U-turn 3 m wide: no Dubins curve
    st = PlannerSettings(space="dubins", time_budget_s=1.2)
    res = plan(pocket, start, goal, st, limits, 0.0, math.pi)
    assert res.ok, res.attempts
    assert any("dubins" in a and "no solution" in a for a in res.attempts)
    assert res.space == "r3" and res.attempts[-1].startswith("r3: ok")
    assert res.exact_collision_free and pocket.exact.check_path(res.smooth_m, 0.05).valid
    assert res.feasibility is not None and res.feasibility.feasible
    # without the fallback the request fails with the timeout reason
    with pytest.raises(PlanningError) as e:
        plan(pocket, start, goal, PlannerSettings(space="dubins", time_budget_s=0.6,
                                                  r3_fallback=False), limits, 0.0, math.pi)
    assert e.value.code == "timeout"


def test_search_stops_at_the_lower_bound_in_open_water(
    body: BodyModel, limits: CurvatureLimits
) -> None:
    world = _world(synthetic.box_surface([25.0, 3.0, 5.0], [2.0, 2.0, 2.0], 0.2), body)
    ps = build_space("r3", LO, HI)
    st = PlannerSettings(space="r3", time_budget_s=5.0)
    a, b = np.array([3.0, 12.0, 5.0]), np.array([20.0, 14.0, 6.0])
    sol = solve(world, ps, a, b, 0.0, 0.0, st, time.perf_counter() + 5.0)
    assert sol.exact and sol.stop == "converged"
    assert sol.cost <= 1.01 * float(np.linalg.norm(b - a)) + 1e-9
    # a blocked straight line: the bound cannot be met, the search ends on the stall rule
    # or the deadline, never on "converged"
    wall = _world(synthetic.box_surface([12.0, 8.0, 5.0], [1.0, 16.0, 10.0], 0.2), body)
    sol2 = solve(wall, ps, a, b, 0.0, 0.0, PlannerSettings(space="r3", time_budget_s=0.3,
                                                           stall_s=0.1),
                 time.perf_counter() + 0.3)
    assert sol2.exact and sol2.stop in ("stalled", "deadline")
    assert sol2.cost > 1.01 * float(np.linalg.norm(b - a))


def test_nearest_passable_matches_a_brute_force_search(pocket: PlanningWorld) -> None:
    rng = np.random.default_rng(4)
    mask = rng.random(pocket.field.spec.shape) < 0.002
    spec = pocket.field.spec
    centres = spec.centre_of(np.argwhere(mask))
    for p in rng.uniform(LO, HI, size=(25, 3)):
        got = _nearest_passable(pocket, p, mask)
        want = centres[np.argmin(np.sum((centres - p) ** 2, axis=1))]
        assert got is not None
        assert np.linalg.norm(got - p) == pytest.approx(np.linalg.norm(want - p), abs=1e-9)
    assert _nearest_passable(pocket, HI / 2, np.zeros(spec.shape, bool)) is None

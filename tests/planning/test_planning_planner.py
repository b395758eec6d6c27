"""OMPL planning pipeline: collision-free, C2 and feasible paths in all three spaces; bad input."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from usm_autonomy.control.path import ROW_POS
from usm_autonomy.mapping import synthetic
from usm_autonomy.mapping.occupancy import GridSpec, OccupancyMap
from usm_autonomy.planning.ompl_planner import (
    PlannerSettings,
    PlanningError,
    PlanningWorld,
    PlanResult,
    plan,
)
from usm_autonomy.planning.smoothing import CurvatureLimits
from usm_autonomy.planning.validity import BodyModel


def assert_c2(res: PlanResult) -> None:
    """Position, tangent and curvature vector continuous across every spline knot."""
    sp = res.spline
    assert sp is not None
    knots_s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(res.knots_m, axis=0),
                                                               axis=1))])
    # arc length at the knots: evaluate by nearest sample of a fine table
    s, rows = sp.sample(0.01)
    for q in res.knots_m[1:-1]:
        i = int(np.argmin(np.linalg.norm(rows[:, ROW_POS] - q, axis=1)))
        a = sp.evaluate_many([s[i] - 1e-4, s[i] + 1e-4])
        assert np.allclose(a[0, 0], a[1, 0], atol=1e-3)  # C0
        assert np.allclose(a[0, 1], a[1, 1], atol=1e-3)  # C1 (unit tangent)
        assert np.allclose(a[0, 2], a[1, 2], atol=2e-3)  # C2 (curvature vector)
    assert knots_s[-1] > 0


@pytest.mark.parametrize("space", ["r3", "dubins", "owen"])
def test_paths_are_collision_free_c2_and_feasible(
    space: str, boxes: synthetic.World, boxes_world: PlanningWorld, limits: CurvatureLimits
) -> None:
    st = PlannerSettings(space=space, time_budget_s=0.8)
    res = plan(boxes_world, boxes.start_m, boxes.goal_m, st, limits, 0.0, 0.0)
    assert res.ok, res.attempts
    assert res.exact_collision_free
    assert boxes_world.exact.check_path(res.smooth_m, 0.05).valid
    assert res.feasibility is not None and res.feasibility.feasible
    assert res.feasibility.kappa_yaw_max_per_m <= limits.k_yaw_per_m
    assert res.feasibility.kappa_pitch_max_per_m <= limits.k_pitch_per_m
    assert np.allclose(res.smooth_m[0], boxes.start_m, atol=1e-6)
    assert np.allclose(res.smooth_m[-1], boxes.goal_m, atol=1e-6)
    straight = float(np.linalg.norm(boxes.goal_m - boxes.start_m))
    assert straight < res.length_m < 1.6 * straight
    assert res.first_solution_s <= res.solve_time_s
    assert_c2(res)


def test_clearance_objective_keeps_more_clearance(
    boxes: synthetic.World, boxes_world: PlanningWorld, limits: CurvatureLimits
) -> None:
    a = plan(boxes_world, boxes.start_m, boxes.goal_m,
             PlannerSettings(space="r3", time_budget_s=0.6), limits)
    b = plan(boxes_world, boxes.start_m, boxes.goal_m,
             PlannerSettings(space="r3", time_budget_s=0.6, objective="clearance",
                             w_clearance=4.0), limits)
    assert b.ok and a.ok
    assert b.min_clearance_m > a.min_clearance_m
    assert b.score_14_6 <= a.score_14_6 + 1e-9 or b.min_clearance_m > a.min_clearance_m + 0.2


def test_bad_input_gives_reasons_and_alternatives(
    boxes_world: PlanningWorld, limits: CurvatureLimits
) -> None:
    st = PlannerSettings(space="r3", time_budget_s=0.3)
    good = np.array([3.0, 10.0, 6.0])
    with pytest.raises(PlanningError, match="not finite") as e:
        plan(boxes_world, [np.nan, 1, 1], good, st, limits)
    assert e.value.code == "not_finite"
    with pytest.raises(PlanningError, match="outside the map bounds") as e:
        plan(boxes_world, good, [60.0, 10.0, 6.0], st, limits)
    alt = e.value.alternative_m
    assert e.value.code == "out_of_bounds" and alt is not None
    assert boxes_world.field.spec.contains(alt)[0] and boxes_world.checker.valid(alt)[0]
    with pytest.raises(PlanningError, match="in collision") as e:
        plan(boxes_world, good, [10.0, 7.0, 6.0], st, limits)  # on the first box face
    assert e.value.code == "in_collision"
    alt = e.value.alternative_m
    assert alt is not None and boxes_world.checker.valid(alt)[0]
    assert np.linalg.norm(alt - [10.0, 7.0, 6.0]) < 4.0
    with pytest.raises(PlanningError, match="unknown planner"):
        PlannerSettings(planner="prm")
    with pytest.raises(PlanningError, match="time budget"):
        PlannerSettings(time_budget_s=0.0)


def test_empty_map_is_refused(body: BodyModel, limits: CurvatureLimits) -> None:
    occ = OccupancyMap(GridSpec.from_bounds([0, 0, 0], [20, 20, 10], 0.5))
    world = PlanningWorld.from_map(occ, body)
    with pytest.raises(PlanningError, match="map is empty") as e:
        plan(world, [2, 2, 5], [18, 18, 5], PlannerSettings(time_budget_s=0.3), limits)
    assert e.value.code == "empty_map"
    res = plan(world, [2, 2, 5], [18, 18, 5],
               PlannerSettings(space="r3", time_budget_s=0.3, allow_empty_map=True), limits)
    assert res.ok and res.length_m == pytest.approx(math.dist([2, 2, 5], [18, 18, 5]), rel=1e-3)


def test_unreachable_goal_names_the_nearest_reachable_point_within_budget(
    body: BodyModel, limits: CurvatureLimits
) -> None:
    lo, hi = np.array([0.0, 0, 0]), np.array([30.0, 20, 12])
    # a closed box shell around the goal
    shell = synthetic.box_surface([22.0, 10.0, 6.0], [6.0, 6.0, 6.0], 0.25)
    w = synthetic.World("shell", shell, lo, hi, np.array([3.0, 10, 6]), np.array([22.0, 10, 6]))
    occ = OccupancyMap(GridSpec.from_bounds(lo, hi, 0.5))
    occ.set_occupied(w.points_m)
    occ.logodds[np.isnan(occ.logodds)] = occ.params.l_min
    world = PlanningWorld.from_map(occ, body)
    budget = 0.5
    t0 = time.perf_counter()
    with pytest.raises(PlanningError, match="not reachable") as e:
        plan(world, w.start_m, w.goal_m, PlannerSettings(space="r3", time_budget_s=budget),
             limits)
    elapsed = time.perf_counter() - t0
    assert e.value.code == "unreachable"
    alt = e.value.alternative_m
    assert alt is not None and world.checker.valid(alt)[0]
    assert np.linalg.norm(alt - w.goal_m) < 6.0  # just outside the shell
    assert elapsed < budget + 1.0  # never hangs past the budget (plus the flood fill)
    # the alternative is indeed plannable
    res = plan(world, w.start_m, alt, PlannerSettings(space="r3", time_budget_s=0.5), limits)
    assert res.ok

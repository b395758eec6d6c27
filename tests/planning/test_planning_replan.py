"""Figure 14.17: a mountain appears ahead of the vehicle; monitoring and clearance replanning."""

from __future__ import annotations

import asyncio

import numpy as np

from usm_autonomy.config.schema import VehicleFile
from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import SimClock
from usm_autonomy.core.messages import Goal, Odometry
from usm_autonomy.core.node import NodeContext, WorkerPool
from usm_autonomy.core.topics import EVENTS, GOAL, ODOMETRY, PATH
from usm_autonomy.mapping import synthetic
from usm_autonomy.mapping.config import MappingSection
from usm_autonomy.mapping.distance_field import DistanceField
from usm_autonomy.mapping.node import update_message
from usm_autonomy.mapping.occupancy import GridSpec, InsertResult, OccupancyMap
from usm_autonomy.planning.config import PlanningSection
from usm_autonomy.planning.monitor import PathMonitor
from usm_autonomy.planning.node import PlanningNode
from usm_autonomy.planning.ompl_planner import PlannerSettings, PlanningWorld, plan
from usm_autonomy.planning.smoothing import CurvatureLimits
from usm_autonomy.planning.validity import BodyModel
from usm_autonomy.planning.worker import PlannerProcess, PlannerThread


def world_map(w: synthetic.World) -> OccupancyMap:
    occ = OccupancyMap(GridSpec.from_bounds(w.lo_m, w.hi_m, 0.5))
    occ.set_occupied(w.points_m)
    occ.logodds[np.isnan(occ.logodds)] = occ.params.l_min
    return occ


def test_mountain_appears_collision_ahead_and_clearance_replan(
    flat: synthetic.World, mountain: synthetic.World, body: BodyModel, limits: CurvatureLimits
) -> None:
    occ = world_map(flat)
    field = DistanceField.from_map(occ)
    world = PlanningWorld(field, body, occ.spec.n_cells)
    first = plan(world, flat.start_m, flat.goal_m,
                 PlannerSettings(space="dubins", time_budget_s=0.6), limits, 0.0, 0.0)
    assert first.ok
    # the almost straight original path (blue in figure 14.17)
    assert first.length_m < 1.05 * np.linalg.norm(flat.goal_m - flat.start_m)
    mon = PathMonitor(first.smooth_m)
    vehicle = first.smooth_m[60]  # the robot has followed the path for ~6 m
    mon.update_progress(vehicle)
    assert mon.check(world.checker, world.exact).collision_ahead is False
    # the mountain is suddenly inserted into the map
    res = occ.set_occupied(synthetic.mountain((30.0, 15.0), 14.0, 4.0, 18.0, 0.25))
    field.update(occ, res.changed_flat)
    world.invalidate()
    rep = mon.check(world.checker, world.exact)
    assert rep.collision_ahead and rep.confirmed_exact
    assert rep.point_m is not None and rep.last_valid_m is not None
    assert 20.0 < rep.point_m[0] < 30.0  # in front of the mountain's flank
    assert rep.distance_ahead_m > 0 and rep.collision_s_m > mon.progress_s_m
    assert "collision" in rep.describe()
    # replan from the robot's (last valid) state with the clearance objective (red)
    second = plan(world, vehicle, flat.goal_m,
                  PlannerSettings(space="dubins", time_budget_s=0.8, objective="clearance"),
                  limits, 0.0, 0.0)
    assert second.ok and second.objective == "clearance"
    assert world.exact.check_path(second.smooth_m, 0.05).valid
    assert not world.exact.check_path(first.smooth_m, 0.05).valid
    assert np.allclose(second.smooth_m[0], vehicle)
    assert second.min_clearance_m > 0.5 * world.checker.step_m  # a positive margin


async def test_planning_node_publishes_paths_and_replans(
    vehicle: VehicleFile, flat: synthetic.World
) -> None:
    bus = Bus()
    pool = WorkerPool(2)
    ctx = NodeContext(bus, SimClock(0), pool)
    mapping = MappingSection(lo_m=flat.lo_m.tolist(), hi_m=flat.hi_m.tolist())
    params = PlanningSection(space="dubins", time_budget_s=0.6, replan_budget_s=0.8)
    node = PlanningNode(ctx, vehicle, params, mapping, PlannerThread(pool))
    paths = bus.subscribe(PATH)
    events = bus.subscribe(EVENTS)
    occ = world_map(flat)
    # the node learns the map through occupancy updates, as from the mapping node
    everything = InsertResult(np.flatnonzero(~np.isnan(occ.logodds)), 0, 0, 0)
    await node.on_occupancy(update_message(occ, everything, 1))
    assert node.n_observed == occ.spec.n_cells
    task = asyncio.create_task(node.run())
    try:
        q = np.array([1.0, 0.0, 0.0, 0.0])
        bus.publish(ODOMETRY, Odometry(2, "map", flat.start_m.copy(), q, np.zeros(3)))
        await asyncio.sleep(0.05)
        bus.publish(GOAL, Goal(3, flat.goal_m.copy(), 0.0))
        p1 = await asyncio.wait_for(paths.get(), 20.0)
        ev = await asyncio.wait_for(events.get(), 5.0)
        assert ev.source == "planning" and ev.name == "path_valid"
        assert p1.path_id == 1 and np.allclose(p1.waypoints_ned[0], flat.start_m)
        # mountain appears: occupancy update with the new cells
        res = occ.set_occupied(synthetic.mountain((30.0, 15.0), 14.0, 4.0, 18.0, 0.25))
        rep = await node.on_occupancy(update_message(occ, res, 4))
        assert rep is not None and rep.collision_ahead
        names = [e.name for e in node.events]
        assert names[-2:] == ["collision_ahead", "path_valid"]
        assert node.path_id == 2
        latest = bus.latest(PATH)
        assert latest is not None and latest.path_id == 2
        assert np.allclose(latest.waypoints_ned[0], flat.start_m)  # from the held pose
        assert node.last_result is not None and node.last_result.objective == "clearance"
    finally:
        task.cancel()
        await node.stop()
        pool.shutdown()


async def test_planning_nodes_factory_builds_mapping_and_planning_nodes() -> None:
    from usm_autonomy.config.loader import load_config
    from usm_autonomy.planning.node import planning_nodes

    cfg = load_config()
    pool = WorkerPool(1)
    try:
        nodes = planning_nodes(cfg, NodeContext(Bus(), SimClock(0), pool))
        assert [n.name for n in nodes] == ["mapping", "planning"]
        assert isinstance(nodes[1], PlanningNode)
        assert isinstance(nodes[1].executor, PlannerProcess)
        nodes[1].executor.close()
    finally:
        pool.shutdown()

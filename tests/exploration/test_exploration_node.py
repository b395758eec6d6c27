"""ExplorationNode on a real bus: occupancy and odometry in, frontier goals out."""

from __future__ import annotations

import asyncio

import numpy as np

from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import SimClock
from usm_autonomy.core.messages import Event, OccupancyUpdate, Odometry
from usm_autonomy.core.node import NodeContext, WorkerPool
from usm_autonomy.core.topics import EVENTS, GOAL, OCCUPANCY, ODOMETRY
from usm_autonomy.exploration.node import ExplorationNode
from usm_autonomy.mapping.config import MappingSection
from usm_autonomy.mapping.occupancy import GridSpec

SPEC = GridSpec.from_bounds([0, 0, 0], [20, 10, 4], 0.5)


def _free_box() -> OccupancyUpdate:
    sl = SPEC.slices_of_box([2, 2, 1], [8, 8, 3])
    idx = np.stack(np.meshgrid(*(np.arange(s.start, s.stop) for s in sl), indexing="ij"), -1)
    c = SPEC.centre_of(idx.reshape(-1, 3))
    return OccupancyUpdate(1, 0.5, c, np.zeros(c.shape[0], dtype=bool))


async def _until(cond, timeout_s: float = 10.0) -> None:  # type: ignore[no-untyped-def]
    t = 0.0
    while not cond():
        await asyncio.sleep(0.02)
        t += 0.02
        assert t < timeout_s, "condition not met in time"


async def test_node_explores_rechecks_and_terminates() -> None:
    bus = Bus()
    pool = WorkerPool(1)
    node = ExplorationNode(NodeContext(bus, SimClock(0), pool), SPEC)
    goals = bus.subscribe(GOAL)
    events = bus.subscribe(EVENTS)
    task = asyncio.create_task(node.run())
    try:
        await asyncio.sleep(0.05)
        bus.publish(ODOMETRY, Odometry(1, "map", np.array([5.0, 5.0, 2.0]),
                                       np.array([1.0, 0, 0, 0]), np.zeros(3)))
        bus.publish(OCCUPANCY, _free_box())
        await _until(lambda: node.position is not None and node.map.version > 0)
        bad = node.explore(((0.0, 0.0, 1.0), (30.0, 5.0, 3.0)))
        assert not bad.accepted and node.state == "IDLE"
        ev = await asyncio.wait_for(events.get(), 5.0)
        assert ev.source == "exploration" and ev.name == "refused" and "outside" in ev.reason
        ok = node.explore(((0.0, 0.0, 0.0), (20.0, 10.0, 4.0)))
        assert ok.accepted and node.state == "EXPLORING"
        g1 = await asyncio.wait_for(goals.get(), 5.0)
        assert g1.kind == "frontier" and node.tracker is not None
        assert node.tracker.is_frontier(g1.p_ned)
        # the controller reports the goal reached without clearing it: next goal, not the same
        bus.publish(EVENTS, Event(2, "control", "goal_reached", "end of path reached"))
        g2 = await asyncio.wait_for(goals.get(), 5.0)
        assert not np.allclose(g1.p_ned, g2.p_ned)
        # the map around the goal becomes known: the re-check replaces the goal
        known = SPEC.slices_of_box(g2.p_ned - 1.0, g2.p_ned + 1.0)
        idx = np.stack(np.meshgrid(*(np.arange(s.start, s.stop) for s in known),
                                   indexing="ij"), -1).reshape(-1, 3)
        c = SPEC.centre_of(idx)
        bus.publish(OCCUPANCY, OccupancyUpdate(3, 0.5, c, np.zeros(c.shape[0], dtype=bool)))
        g3 = await asyncio.wait_for(goals.get(), 5.0)
        assert not np.allclose(g3.p_ned, g2.p_ned)
        assert node.update_ms
        assert node.terminate().accepted and node.state == "IDLE" and node.goal is None
        assert node.return_home().accepted and node.state == "RETURNING_HOME"  # home = start
        gh = await asyncio.wait_for(goals.get(), 5.0)
        assert gh.kind == "home" and np.allclose(gh.p_ned, [5.0, 5.0, 2.0])
        bus.publish(EVENTS, Event(4, "control", "goal_reached", ""))
        await _until(lambda: node.state == "IDLE")
    finally:
        task.cancel()
        pool.shutdown()


async def test_node_inspects_targets_then_resumes() -> None:
    bus = Bus()
    pool = WorkerPool(1)
    node = ExplorationNode.from_config(
        NodeContext(bus, SimClock(0), pool),
        MappingSection(lo_m=[0, 0, 0], hi_m=[20, 10, 4]),
        home_m=[1.0, 1.0, 1.0],
    )
    assert node.map.spec == SPEC and node.strategy == "combined"
    goals = bus.subscribe(GOAL)
    task = asyncio.create_task(node.run())
    try:
        await asyncio.sleep(0.05)
        assert not node.inspect(np.zeros((0, 3))).accepted  # no pipe seen
        r = node.inspect([[3.0, 3.0, 2.0], [4.0, 3.0, 2.0]])
        assert r.accepted and node.state == "INSPECTING"
        assert (await asyncio.wait_for(goals.get(), 5.0)).kind == "inspect"
        bus.publish(EVENTS, Event(1, "control", "goal_reached", ""))
        g = await asyncio.wait_for(goals.get(), 5.0)
        assert g.kind == "inspect" and np.allclose(g.p_ned, [4.0, 3.0, 2.0])
        bus.publish(EVENTS, Event(2, "planning", "plan_failed", "no feasible path"))
        await _until(lambda: node.state == "IDLE")
    finally:
        task.cancel()
        pool.shutdown()

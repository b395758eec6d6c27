"""SemanticMapNode on a real bus: SLAM keyframes, their map points and detections in, labelled
cloud and pipe axis out (section 16.2). The keyframes and points are those of the synthetic
pipe field of ``test_perception_semantic`` (a pipe shell on a seabed, a downward camera flying
along it); the detections are boxes around the projected pipe with seabed false positives."""

from __future__ import annotations

import asyncio

import numpy as np
from test_perception_semantic import AXIS_D, HW, K, _axis_dist, _boxes_for, _down_camera, _scene

from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import SimClock
from usm_autonomy.core.messages import Keyframe, MapPoints
from usm_autonomy.core.node import NodeContext, WorkerPool
from usm_autonomy.core.topics import DETECTIONS, KEYFRAME, MAP_POINTS
from usm_autonomy.perception.semantic_map import project_points
from usm_autonomy.perception.semantic_node import PIPE_AXIS, SEMANTIC_CLOUD, SemanticMapNode


async def _settle(bus: Bus, n: int = 20) -> None:
    for _ in range(n):
        await asyncio.sleep(0.005)


async def _running_node() -> tuple[Bus, WorkerPool, SemanticMapNode, asyncio.Task[None]]:
    """A semantic map node on a fresh bus, running."""
    bus = Bus()
    workers = WorkerPool(1)
    node = SemanticMapNode(NodeContext(bus=bus, clock=SimClock(), workers=workers), K, HW)
    task = asyncio.create_task(node.run())
    await asyncio.sleep(0)
    return bus, workers, node, task


async def test_keyframes_vote_map_points_and_the_axis_is_published() -> None:
    rng = np.random.default_rng(11)
    pts, is_pipe, ids = _scene(rng)
    bus, workers, node, task = await _running_node()
    cloud_sub = bus.subscribe(SEMANTIC_CLOUD)
    axis_sub = bus.subscribe(PIPE_AXIS)
    known = np.zeros(len(pts), bool)
    try:
        for k, s in enumerate(np.linspace(-7, 7, 15)):
            c = np.array([0.0, 0.0, 5.0]) + s * AXIS_D
            T = _down_camera(c[0] + rng.normal(0, 0.3), c[1] + rng.normal(0, 0.3))
            uv, z = project_points(pts, T, K)
            seen = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < HW[1]) & (uv[:, 1] >= 0) & (
                uv[:, 1] < HW[0])
            t_ns = 1_000_000_000 + k * 200_000_000
            # as the SLAM node does: the keyframe, then its points; the detector answers later
            bus.publish(KEYFRAME, Keyframe(t_ns, k, T, ids[seen]))
            new = seen & ~known
            # a few points reach the map only with the next keyframe (retroactive votes)
            late = new & (rng.random(len(pts)) < 0.2) if k else np.zeros(len(pts), bool)
            bus.publish(MAP_POINTS, MapPoints(t_ns, "map", ids[new & ~late], pts[new & ~late]))
            known |= new & ~late
            await _settle(bus)
            assert node.keyframes == k  # no detections yet: the keyframe waits
            # detections of another frame (not a keyframe) are not matched
            bus.publish(DETECTIONS, _boxes_for(T, pts[is_pipe], rng).to_message(
                t_ns + 50_000_000, 1000 + k, "test"))
            bus.publish(DETECTIONS, _boxes_for(T, pts[is_pipe], rng).to_message(t_ns, k, "test"))
            await _settle(bus)
            assert node.keyframes == k + 1
            if late.any():
                bus.publish(MAP_POINTS, MapPoints(t_ns, "map", ids[late], pts[late]))
                known |= late
                await _settle(bus)
        await _settle(bus, 60)
    finally:
        task.cancel()
        workers.shutdown()
    cloud = cloud_sub.drain()[-1]
    assert cloud.labels is not None and cloud.certainty is not None
    pipe = cloud.labels == 0
    assert pipe.sum() > 100
    assert np.mean(_axis_dist(cloud.p_m[pipe]) < 0.5) > 0.6  # loose boxes: seabed points too
    axes = axis_sub.drain()
    assert axes and node.axes >= 5
    ax = axes[-1]
    assert abs(float(ax.direction @ AXIS_D)) > 0.98
    assert np.all(_axis_dist(ax.polyline_m) < 0.35)
    assert ax.n_inliers >= 0.5 * ax.n_points and ax.direction_sigma_rad < 0.1


async def test_daemon_factory_builds_the_semantic_map_only_with_slam() -> None:
    import dataclasses
    from pathlib import Path

    from usm_autonomy.config.loader import load_config
    from usm_autonomy.perception.node import PerceptionNode
    from usm_autonomy.perception.semantic_node import semantic_nodes

    cfg = load_config(Path(__file__).resolve().parents[2] / "configs" / "daemon.toml")
    bus = Bus()
    workers = WorkerPool(1)
    ctx = NodeContext(bus=bus, clock=SimClock(), workers=workers)
    try:
        assert cfg.mission.localisation == "oracle" and semantic_nodes(cfg, ctx) == []
        slam = dataclasses.replace(
            cfg, mission=cfg.mission.model_copy(update={"localisation": "slam"}))
        nodes = semantic_nodes(slam, ctx)
        assert [type(n) for n in nodes] == [PerceptionNode, SemanticMapNode]
        det_node = nodes[0]
        assert isinstance(det_node, PerceptionNode) and det_node.source == "keyframe"
        idle = dataclasses.replace(
            slam, mission=slam.mission.model_copy(update={"kind": "idle"}))
        assert semantic_nodes(idle, ctx) == []
    finally:
        workers.shutdown()


async def test_a_new_slam_map_starts_a_new_semantic_map() -> None:
    from usm_autonomy.core.messages import SlamState, SlamStatus
    from usm_autonomy.core.topics import SLAM_STATE

    rng = np.random.default_rng(3)
    pts, is_pipe, ids = _scene(rng)
    bus, workers, node, task = await _running_node()
    try:
        T = _down_camera(0.0, 0.0)
        bus.publish(SLAM_STATE, SlamState(900, SlamStatus.INITIALISING, "map started"))
        bus.publish(KEYFRAME, Keyframe(1000, 0, T, ids))
        bus.publish(MAP_POINTS, MapPoints(1000, "map", ids, pts))
        bus.publish(DETECTIONS, _boxes_for(T, pts[is_pipe], rng).to_message(1000, 0, "test"))
        await _settle(bus)
        assert node.maps == 1 and len(node.voter.map) == len(ids)  # the first map: no reset
        bus.publish(SLAM_STATE, SlamState(5000, SlamStatus.LOST, "too few points"))
        bus.publish(SLAM_STATE, SlamState(6000, SlamStatus.INITIALISING, "map started"))
        await _settle(bus)
        assert node.maps == 2 and len(node.voter.map) == 0 and node.voter.n_keyframes == 0
    finally:
        task.cancel()
        workers.shutdown()

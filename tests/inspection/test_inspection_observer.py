from __future__ import annotations

import asyncio
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import SimClock
from usm_autonomy.core.node import NodeContext, WorkerPool
from usm_autonomy.inspection.config import follow_params_from_mission
from usm_autonomy.inspection.pipe_observer import (
    FrameVoter,
    LabelledCloud,
    PipeObserverNode,
    backproject,
    in_view,
)
from usm_autonomy.inspection.topics import PIPE_POINTS, SEMANTIC_MAP
from usm_autonomy.perception.detector import DetectionSet
from usm_autonomy.sim.topics import (
    TRUTH_CLOUD,
    TRUTH_FRAME,
    TRUTH_LINKS,
    FrameTruth,
    LinkPoses,
    PerfectCloud,
)

K = np.array([[100.0, 0, 80.0], [0, 100.0, 60.0], [0, 0, 1]])
HW = (120, 160)
CAMERA = SimpleNamespace(width_px=160, height_px=120, fx_px=100.0, fy_px=100.0, cx_px=80.0,
                         cy_px=60.0)


def down_camera(x: float = 0.0, y: float = 0.0, z: float = 17.0) -> np.ndarray:
    """Camera at (x, y, z) NED looking straight down: optical x = east, y = south, z = down."""
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    T[:3, 3] = [x, y, z]
    return T


def test_backproject_puts_depth_pixels_on_the_plane_they_came_from() -> None:
    T = down_camera(2.0, 1.0)
    depth = np.full(HW, 3.0, np.float32)
    depth[:10] = np.inf
    p, flat = backproject(depth, T, K, stride=4, max_range_m=10.0)
    assert len(p) == len(flat) > 0
    assert np.allclose(p[:, 2], 20.0)
    # the principal point lands below the camera
    centre = p[np.argmin(np.abs(flat - (60 * 160 + 80)))]
    assert np.allclose(centre[:2], [2.0, 1.0], atol=1e-9)
    assert not np.any(flat < 10 * 160)  # the invalid rows are skipped
    with pytest.raises(ValueError, match="depth image"):
        backproject(np.zeros(5), T, K)
    with pytest.raises(ValueError, match="stride"):
        backproject(depth, T, K, stride=0)


def test_in_view_keeps_points_in_the_image_and_range() -> None:
    T = down_camera()
    pts = np.array([[0.0, 0.0, 20.0], [0.0, 0.0, 14.0], [10.0, 0.0, 20.0], [0.0, 0.0, 40.0]])
    assert in_view(pts, T, K, HW, 7.0).tolist() == [True, False, False, False]


def test_labelled_cloud_keeps_one_point_per_voxel() -> None:
    c = LabelledCloud(0.2)
    new = c.add(np.array([[0.0, 0, 0], [0.05, 0, 0], [1.0, 0, 0]]), np.array([0, 0, -1]))
    assert new.tolist() == [True, False, True] and len(c) == 2
    assert c.add(np.array([[1.01, 0, 0], [2.0, 0, 0]]), np.array([-1, 0])).tolist() == [False,
                                                                                      True]
    ids, p, lab = c.arrays()
    assert len(ids) == 3 and sorted(lab.tolist()) == [-1, 0, 0]
    with pytest.raises(ValueError, match="voxel_m"):
        LabelledCloud(0.0)


def test_frame_votes_label_the_points_inside_the_boxes_as_pipe() -> None:
    v = FrameVoter(stride=4, max_range_m=8.0, voxel_m=0.1, keep_keyframes=3)
    depth = np.full(HW, 3.0, np.float32)
    box = DetectionSet(np.array([[60.0, 0.0, 100.0, 119.0]]), np.array([0]), np.array([0.9]))
    pipe = np.zeros((0, 3))
    for k in range(4):
        pipe = v.add_frame(k, depth, down_camera(0.0, 0.0), K, box)
    assert len(pipe) > 0
    # box columns 60..100 px -> optical x -0.6..0.6 m at 3 m -> east (NED y) within 0.6 m
    assert np.all(np.abs(pipe[:, 1]) <= 0.6 + 0.1)
    ids, p, lab, cert = v.map.labels()
    outside = np.abs(p[:, 1]) > 0.8
    assert np.all(lab[outside] == -1) and np.any(outside)
    assert len(v.map.keyframes) == 3  # old keyframes are dropped
    with pytest.raises(ValueError, match="keep_keyframes"):
        FrameVoter(keep_keyframes=0)


def _ctx(bus: Bus) -> tuple[NodeContext, WorkerPool]:
    workers = WorkerPool(1)
    return NodeContext(bus=bus, clock=SimClock(), workers=workers), workers


async def test_truth_cloud_observer_publishes_pipe_points_in_view() -> None:
    bus = Bus()
    ctx, workers = _ctx(bus)
    node = PipeObserverNode(ctx, "truth_cloud", CAMERA, range_m=7.0, map_period_s=0.0)
    out = bus.subscribe(PIPE_POINTS)
    task = asyncio.create_task(node.run())
    await asyncio.sleep(0)
    T = down_camera()
    bus.publish(TRUTH_LINKS, LinkPoses(1, np.zeros((0, 4, 4)), np.eye(4), T, T, np.zeros(0)))
    pts = np.array([[0.0, 0.0, 19.7], [0.5, 0.0, 20.0], [30.0, 0.0, 19.7], [0.2, 0.3, 19.7]])
    bus.publish(TRUTH_CLOUD, PerfectCloud(2, np.zeros(3), 7.0, pts, np.array([0, -1, 0, 1])))
    msg = await asyncio.wait_for(out.get(), 5.0)
    smap = bus.latest(SEMANTIC_MAP)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    workers.shutdown()
    assert msg.source == "truth_cloud"
    assert np.allclose(msg.p_ned, pts[[0, 3]])  # pipe and junction in view; far pipe not
    assert smap is not None and len(smap.ids) == 3 and sorted(smap.labels.tolist()) == [-1, 0, 1]


async def test_truth_frame_observer_votes_boxes_with_depth() -> None:
    bus = Bus()
    ctx, workers = _ctx(bus)
    node = PipeObserverNode(ctx, "truth_frame", CAMERA, range_m=7.0, every_n=1)
    out = bus.subscribe(PIPE_POINTS)
    task = asyncio.create_task(node.run())
    await asyncio.sleep(0)
    depth = np.full(HW, 3.0, np.float32)
    for seq in range(3):
        bus.publish(TRUTH_FRAME, FrameTruth(seq, seq, depth, np.zeros(HW, np.int32),
                                            np.array([[60.0, 0.0, 100.0, 119.0]]),
                                            np.array([0]), np.array([7]), down_camera()))
        msg = await asyncio.wait_for(out.get(), 10.0)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    workers.shutdown()
    assert msg.source == "truth_frame" and len(msg.p_ned) > 0
    assert np.all(np.abs(msg.p_ned[:, 1]) <= 0.75) and np.allclose(msg.p_ned[:, 2], 20.0,
                                                                    atol=0.1)
    with pytest.raises(ValueError, match="pipe-observer source"):
        PipeObserverNode(ctx, "sonar", CAMERA)


def test_the_pipe_following_mission_file_names_known_keys() -> None:
    path = Path(__file__).resolve().parents[2] / "configs" / "missions" / "pipe_following.toml"
    data = tomllib.loads(path.read_text())
    p = follow_params_from_mission(SimpleNamespace(**data))
    assert p.pipe_mode == "follow" and data["kind"] == "pipe_inspection"

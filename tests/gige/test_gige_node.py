"""The stereo node with synthetic camera sources: hardware triggering from sync-board reports,
the camera-offset routine, loss and reconnect of a source, configuration errors."""

from __future__ import annotations

import asyncio

import pytest
from gige_peers import SyntheticCamera

from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import RealClock, SimClock
from usm_autonomy.core.messages import HealthLevel, StereoFrame
from usm_autonomy.core.node import NodeContext, WorkerPool
from usm_autonomy.core.topics import EVENTS, HEALTH, STEREO
from usm_autonomy.drivers.gige.camera import CameraConfigError, CameraFrame
from usm_autonomy.drivers.gige.config import GigESection
from usm_autonomy.drivers.gige.node import StereoCameraNode
from usm_autonomy.drivers.syncboard.topics import CAMERA_TRIGGER, CameraTrigger

SHAPE = (48, 64)
MS = 1_000_000


Setup = tuple[NodeContext, SyntheticCamera, SyntheticCamera, StereoCameraNode]


def _setup(cfg: GigESection) -> Setup:
    ctx = NodeContext(Bus(), RealClock(), WorkerPool(1))
    left = SyntheticCamera("left", ctx.clock.now_ns, SHAPE)
    right = SyntheticCamera("right", ctx.clock.now_ns, SHAPE)
    return ctx, left, right, StereoCameraNode(ctx, left, right, cfg)


async def _settle() -> None:
    for _ in range(10):
        await asyncio.sleep(0)


async def test_hardware_triggers_from_the_sync_board_pair_and_calibrate() -> None:
    # simulated time: the trigger reports, images and their arrival times are exact
    clock = SimClock(start_ns=1_700_000_000 * 10**9)
    ctx = NodeContext(Bus(), clock, WorkerPool(1))
    left = SyntheticCamera("left", clock.now_ns, SHAPE)
    right = SyntheticCamera("right", clock.now_ns, SHAPE)
    # the 5.1.1 routine (2 s period, 1 s window) scaled down 100 x
    cfg = GigESection(trigger_source="Line0", offset_window_s=0.01, max_latency_s=0.01)
    node = StereoCameraNode(ctx, left, right, cfg)
    stereo = ctx.bus.subscribe(STEREO)
    await node.configure()
    task = asyncio.get_running_loop().create_task(node.run())
    sent: dict[int, int] = {}
    try:
        await _settle()  # the node subscribes to the trigger reports
        for k in range(24):
            seq = 1000 + k
            t = clock.now_ns()
            source = "offset_calibration" if k < 12 else "imu"
            ctx.bus.publish(
                CAMERA_TRIGGER, CameraTrigger(t_ns=t, seq=seq, source=source, t_arrival_ns=t)
            )
            sent[seq] = t
            await _settle()
            clock.advance(2 * MS)  # exposure + transfer: the images arrive 2 ms later
            if k != 15:  # trigger 1015: the left camera's image is lost on the way
                await left.trigger()
            await right.trigger()
            await _settle()
            clock.advance((20 if k < 12 else 10) * MS)
            await _settle()
        frames: list[StereoFrame] = stereo.drain()
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        await node.stop()
    # STEREO keeps the last 4: the node's counters tell the rest
    assert node.pairer.stats.pairs == 23 and node.pairer.stats.right_only == 1
    assert node.stats.right_only_dropped == 1 and node.stats.published == 23
    assert node.stats.unsequenced == 0
    assert [f.seq for f in frames] == [1020, 1021, 1022, 1023]
    assert all(f.t_ns == sent[f.seq] for f in frames)  # stamped with the board's trigger time
    assert all(f.right is not None and f.left.shape == SHAPE for f in frames)
    for side in ("left", "right"):
        est = node.offsets[side]  # type: ignore[index]
        assert est is not None and est.n_matches == 10
        assert est.offset_ns == -2 * MS  # trigger time - camera stamp (same clock here)


async def test_silent_source_degrades_then_recovers() -> None:
    cfg = GigESection(
        trigger_source="Software",
        trigger_rate_hz=50.0,
        loss_timeout_s=0.3,  # real time on a shared host: margin over scheduling stalls
        reconnect_backoff_s=0.02,
        reconnect_backoff_max_s=0.05,
    )
    ctx, left, right, node = _setup(cfg)
    events = ctx.bus.subscribe(EVENTS)
    health = ctx.bus.subscribe(HEALTH)
    await node.configure()
    task = asyncio.get_running_loop().create_task(node.run())
    try:
        await asyncio.wait_for(node.wait_ready(), 2.0)
        right.silent = True  # unplugged: no frames, and it refuses to start
        lost = await asyncio.wait_for(events.get(), 2.0)
        assert (lost.name, "right" in lost.reason) == ("camera_lost", True)
        await asyncio.sleep(0.8)  # resume_wait_s (0.5 s) passes, reconnect tries begin
        assert right.starts == 1  # every reconnect try failed
        right.silent = False
        restored = await asyncio.wait_for(events.get(), 2.0)
        assert restored.name == "camera_restored"
        await asyncio.sleep(0.1)
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        await node.stop()
    levels = [h.level for h in health.drain()]
    assert levels[0] is HealthLevel.OK and HealthLevel.DEGRADED in levels
    assert levels[-1] is HealthLevel.OK
    assert node.stats.failed_starts >= 1 and right.starts == 2
    assert node.stats.losses == 1 and node.stats.reconnects == 1


async def test_stalled_source_resumes_without_reconnect() -> None:
    cfg = GigESection(
        trigger_source="Software", trigger_rate_hz=50.0, loss_timeout_s=0.3, resume_wait_s=1.0
    )
    ctx, left, right, node = _setup(cfg)
    events = ctx.bus.subscribe(EVENTS)
    await node.configure()
    task = asyncio.get_running_loop().create_task(node.run())
    try:
        await asyncio.wait_for(node.wait_ready(), 2.0)
        left.stalled = True
        lost = await asyncio.wait_for(events.get(), 2.0)
        assert (lost.name, "left" in lost.reason) == ("camera_lost", True)
        left.stalled = False
        restored = await asyncio.wait_for(events.get(), 2.0)
        assert restored.name == "camera_restored" and "resumed" in restored.reason
        await asyncio.sleep(0.1)
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        await node.stop()
    assert (node.stats.losses, node.stats.resumes, node.stats.reconnects) == (1, 1, 0)
    assert left.starts == 1
    assert node.stats.dropped_frames > 0  # the frames exposed during the stall: block-id gap


class _BadCamera(SyntheticCamera):
    async def start(self) -> None:
        raise CameraConfigError("left: camera reads back (640, 480, 'Mono8')")

    async def next_frame(self) -> CameraFrame:
        raise AssertionError("never started")


async def test_configuration_errors_fail_the_boot_step() -> None:
    ctx = NodeContext(Bus(), RealClock(), WorkerPool(1))
    good = SyntheticCamera("right", ctx.clock.now_ns, SHAPE)
    node = StereoCameraNode(ctx, _BadCamera("left", ctx.clock.now_ns, SHAPE), good)
    with pytest.raises(CameraConfigError, match="reads back"):
        await node.configure()
    with pytest.raises(ValueError, match="reconnect_backoff_max_s"):
        StereoCameraNode(
            ctx, good, good, GigESection(reconnect_backoff_s=1.0, reconnect_backoff_max_s=0.5)
        )

"""Integration tests against a real GigE Vision peer: ``arv-fake-gv-camera-0.8`` on loopback."""

from __future__ import annotations

import asyncio
from collections.abc import Callable

import numpy as np
import pytest
from gige_peers import FakeCamera, SyntheticCamera, loopback_packet_bytes, second_loopback_ipv4

from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import RealClock
from usm_autonomy.core.messages import Event, Health, HealthLevel
from usm_autonomy.core.node import NodeContext, WorkerPool
from usm_autonomy.core.topics import EVENTS, HEALTH, STEREO
from usm_autonomy.drivers.gige.camera import (
    CameraConfigError,
    CameraFrame,
    CameraLost,
    CameraSettings,
    GigECamera,
)
from usm_autonomy.drivers.gige.config import GigESection
from usm_autonomy.drivers.gige.gvcp import GvcpClient, GvcpLinkError, discover
from usm_autonomy.drivers.gige.gvcp_codec import Bootstrap
from usm_autonomy.drivers.gige.node import StereoCameraNode

FakeFactory = Callable[..., FakeCamera]
PACKET = loopback_packet_bytes()  # 1400 B as on the rig, unless the kernel caps socket buffers

# The fake camera answers a software trigger on its next 40 ms tick (0-40 ms late) and
# drops one when two land between ticks; this host is shared and loaded, which adds tens of
# ms at times. So the node tests trigger at 6.25 Hz (four ticks): the trigger-to-arrival
# limit (140 ms) stays below one period, the partner wait covers the two fakes' independent
# lateness, and the loss window (500 ms) the gaps between frames. Hardware-triggered cameras
# expose together and arrive within a few ms of each other; the benchmark measures the
# 100 ms default loss window on free-running fakes.
FAKE_TRIGGERING = {
    "trigger_rate_hz": 6.25,
    "max_latency_s": 0.14,
    "pair_wait_s": 0.12,
    "loss_timeout_s": 0.5,
}


async def _frames(cam: GigECamera, n: int, timeout_s: float = 3.0) -> list[CameraFrame]:
    return [await asyncio.wait_for(cam.next_frame(), timeout_s) for _ in range(n)]


async def test_discover_and_bootstrap_registers(fake_camera: FakeFactory) -> None:
    fake_camera(serial="GVDISC")
    found = await discover(["127.0.0.1"], timeout_s=0.3)
    assert [(d.ip, d.manufacturer, d.model, d.serial) for d in found] == [
        ("127.0.0.1", "Aravis", "Fake", "GVDISC")
    ]
    client = GvcpClient("127.0.0.1")
    await client.open()
    try:
        assert await client.read_string(Bootstrap.SERIAL_NUMBER, 16) == "GVDISC"
        assert not await client.has_control()
        await client.take_control()
        assert await client.has_control()
        await client.release_control()
        assert not await client.has_control()
    finally:
        client.close()


async def test_configure_and_acquire_free_running(fake_camera: FakeFactory) -> None:
    fake_camera()
    settings = CameraSettings(
        width_px=644,
        height_px=482,
        exposure_s=0.002,
        trigger_source="Off",
        frame_rate_hz=50.0,
        packet_size_bytes=PACKET,
    )
    cam = GigECamera("127.0.0.1", settings, name="left")
    await cam.start()
    try:
        assert cam.nodemap is not None
        assert await cam.nodemap.get("Width") == 644
        assert await cam.nodemap.get("Height") == 482
        assert await cam.nodemap.get("PixelFormat") == "Mono8"
        assert await cam.nodemap.get("ExposureTimeAbs") == pytest.approx(2000.0)
        assert await cam.nodemap.get("TriggerMode") == "Off"
        assert cam.tick_frequency_hz > 0
        frames = await _frames(cam, 24)
    finally:
        await cam.stop()
    ids = [f.frame_id for f in frames]
    assert all(b > a for a, b in zip(ids, ids[1:], strict=False))
    assert all(f.image.shape == (482, 644) and f.image.dtype == np.uint8 for f in frames)
    assert all(f.missing_packets == 0 for f in frames[1:])
    assert frames[-1].image.std() > 0  # the fake draws a pattern, not a blank image
    stamps = [f.t_device_ns for f in frames]
    assert all(t is not None for t in stamps)
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))  # type: ignore[operator]


async def test_block_ids_unwrap_across_the_16_bit_wrap(fake_camera: FakeFactory) -> None:
    fake_camera()
    settings = CameraSettings(
        width_px=64,
        height_px=48,
        exposure_s=0.0001,
        trigger_source="Off",
        frame_rate_hz=500.0,
        packet_size_bytes=PACKET,
    )
    cam = GigECamera("127.0.0.1", settings, queue_frames=512)
    await cam.start()
    try:
        first = await asyncio.wait_for(cam.next_frame(), 3.0)
        # the fake numbers its blocks from 65400 up, so a few hundred frames cross 65535 -> 1
        frames = [first]
        while frames[-1].block_id >= first.block_id and len(frames) < 1000:
            frames.append(await asyncio.wait_for(cam.next_frame(), 3.0))
        frames += await _frames(cam, 5)
    finally:
        await cam.stop()
    raw = [f.block_id for f in frames]
    assert 65535 in raw or max(raw) > 60000, f"no wrap seen in {raw[:3]}..{raw[-3:]}"
    wrap = next(i for i in range(1, len(raw)) if raw[i] < raw[i - 1])
    assert raw[wrap] <= 5
    ids = [f.frame_id for f in frames]
    gaps = [b - a for a, b in zip(ids, ids[1:], strict=False)]
    assert all(g >= 1 for g in gaps)
    assert sum(g - 1 for g in gaps) == sum(f.dropped_before for f in frames[1:])


async def test_software_trigger_gives_one_frame_per_trigger(fake_camera: FakeFactory) -> None:
    fake_camera()
    cam = GigECamera(
        "127.0.0.1",
        CameraSettings(
            width_px=320, height_px=240, trigger_source="Software", packet_size_bytes=PACKET
        ),
    )
    await cam.start()
    try:
        assert cam.nodemap is not None
        assert await cam.nodemap.get("TriggerSource") == "Software"
        frames = []
        for _ in range(20):
            await cam.trigger()
            frames.append(await asyncio.wait_for(cam.next_frame(), 2.0))
        with pytest.raises(asyncio.TimeoutError):  # no trigger, no frame
            await asyncio.wait_for(cam.next_frame(), 0.2)
    finally:
        await cam.stop()
    assert [f.frame_id - frames[0].frame_id for f in frames] == list(range(20))
    assert all(f.image.shape == (240, 320) for f in frames)


async def test_bad_settings_are_refused_by_name(fake_camera: FakeFactory) -> None:
    fake_camera()
    cam = GigECamera("127.0.0.1", CameraSettings(width_px=5000, trigger_source="Off"))
    with pytest.raises(CameraConfigError, match="Width"):
        await cam.start()
    assert not cam.running
    with pytest.raises(CameraConfigError, match="software trigger"):
        await GigECamera("127.0.0.1", CameraSettings(trigger_source="Line0")).trigger()


async def test_killed_camera_raises_camera_lost(fake_camera: FakeFactory) -> None:
    fake = fake_camera()
    cam = GigECamera(
        "127.0.0.1",
        CameraSettings(
            width_px=320,
            height_px=240,
            trigger_source="Off",
            frame_rate_hz=50.0,
            packet_size_bytes=PACKET,
        ),
        heartbeat_period_s=0.05,
    )
    await cam.start()
    try:
        await _frames(cam, 3)
        fake.kill()
        with pytest.raises(CameraLost, match="heartbeat"):
            while True:
                await asyncio.wait_for(cam.next_frame(), 3.0)
        assert cam.stats.heartbeat_failures == 1
    finally:
        await cam.stop()
    with pytest.raises((GvcpLinkError, OSError)):  # nobody answers any more
        await cam.start()


def _ctx() -> NodeContext:
    return NodeContext(Bus(), RealClock(), WorkerPool(1))


async def test_two_fake_cameras_are_paired_by_trigger(fake_camera: FakeFactory) -> None:
    second = second_loopback_ipv4()
    if second is None:
        pytest.skip("a second fake camera needs 127.0.0.2 on lo (adding it needs root)")
    fake_camera("127.0.0.1", "LEFT")
    fake_camera(second, "RIGHT")
    ctx = _ctx()
    settings = CameraSettings(
        width_px=644, height_px=482, trigger_source="Software", packet_size_bytes=PACKET
    )
    left = GigECamera("127.0.0.1", settings, name="left", clock_ns=ctx.clock.now_ns)
    right = GigECamera(second, settings, name="right", clock_ns=ctx.clock.now_ns)
    cfg = GigESection(trigger_source="Software", **FAKE_TRIGGERING)
    node = StereoCameraNode(ctx, left, right, cfg)
    sub = ctx.bus.subscribe(STEREO)
    await node.configure()
    task = asyncio.get_running_loop().create_task(node.run())
    try:
        await asyncio.wait_for(node.wait_ready(), 5.0)
        pairs = [await asyncio.wait_for(sub.get(), 3.0) for _ in range(20)]
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        await node.stop()
    seqs = [p.seq for p in pairs]
    assert all(b > a for a, b in zip(seqs, seqs[1:], strict=False))
    paired = [p for p in pairs if p.right is not None]
    assert len(paired) >= 17, node.pairer.stats  # the fake may miss a trigger
    assert all(p.left.shape == (482, 644) and p.right.shape == (482, 644) for p in paired)  # type: ignore[union-attr]
    assert node.stats.trigger_errors == 0


async def test_camera_disconnect_degrades_and_reconnects(fake_camera: FakeFactory) -> None:
    fake = fake_camera()
    ctx = _ctx()
    settings = CameraSettings(
        width_px=320, height_px=240, trigger_source="Software", packet_size_bytes=PACKET
    )
    left = GigECamera("127.0.0.1", settings, name="left", clock_ns=ctx.clock.now_ns)
    right = SyntheticCamera("right", ctx.clock.now_ns, (240, 320))
    cfg = GigESection(
        trigger_source="Software",
        reconnect_backoff_s=0.05,
        reconnect_backoff_max_s=0.2,
        offset_window_s=0.05,  # the 5.1.1 routine (1 s at 2 s), scaled to the 160 ms period
        **FAKE_TRIGGERING,
    )
    node = StereoCameraNode(ctx, left, right, cfg)
    stereo = ctx.bus.subscribe(STEREO)
    events = ctx.bus.subscribe(EVENTS)
    health = ctx.bus.subscribe(HEALTH)
    await node.configure()
    task = asyncio.get_running_loop().create_task(node.run())

    async def next_event() -> Event:
        return await asyncio.wait_for(events.get(), 5.0)

    async def health_until(level: HealthLevel) -> Health:
        while True:
            h = await asyncio.wait_for(health.get(), 5.0)
            if h.level is level:
                return h

    try:
        await asyncio.wait_for(node.wait_ready(), 5.0)
        before = [await asyncio.wait_for(stereo.get(), 3.0) for _ in range(12)]
        assert sum(p.right is not None for p in before) >= 10, (node.pairer.stats, node.stats)
        for _ in range(500):  # 10 unambiguous matches, then the median (section 5.1.1)
            if node.offsets["left"] is not None:
                break
            await asyncio.sleep(0.01)
        estimate = node.offsets["left"]
        assert estimate is not None and estimate.n_matches == 10
        # the fake stamps frames from the host's real-time clock, as RealClock reads it: the
        # offset is within the fake's trigger jitter (tens of ms), not ~1.8e18 ns
        assert abs(estimate.offset_ns) < 60_000_000
        health.drain()
        fake.kill()
        lost = await next_event()
        assert (lost.source, lost.name) == ("drivers", "camera_lost")
        assert "left" in lost.reason
        degraded = await health_until(HealthLevel.DEGRADED)
        assert "left" in degraded.message
        await asyncio.to_thread(fake.start)  # the helper polls until the fake answers
        restored = await next_event()
        assert (restored.source, restored.name) == ("drivers", "camera_restored")
        await health_until(HealthLevel.OK)
        stereo.drain()
        after = [await asyncio.wait_for(stereo.get(), 3.0) for _ in range(6)]
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        await node.stop()
    assert sum(p.right is not None for p in after) >= 4
    assert after[0].seq > before[-1].seq
    assert (node.stats.losses, node.stats.reconnects) == (1, 1), events.drain()

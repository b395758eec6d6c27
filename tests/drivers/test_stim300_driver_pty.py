"""The STIM300 driver node on a real pty pair and a real Bus.

``Stim300Emulator`` writes 125 Hz datagrams from a thread on the master side of ``os.openpty``;
the node opens the slave through a symlink, as it would open /dev/ttyUSB0.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np
import pytest

from usm_autonomy.config.schema import ImuSection
from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import RealClock
from usm_autonomy.core.messages import HealthLevel
from usm_autonomy.core.node import NodeContext, WorkerPool
from usm_autonomy.core.topics import DEPTH, EVENTS, HEALTH, IMU
from usm_autonomy.drivers.depth import DepthCalibration
from usm_autonomy.drivers.stim300.driver import (
    Stim300Node,
    Stim300Options,
    Stim300PortError,
    to_imu_sample,
)
from usm_autonomy.drivers.stim300.emulator import Stim300Emulator

pytestmark = pytest.mark.timeout(60)


class Rig:
    def __init__(self, tmp_path: Path, **emu_kw: object) -> None:
        self.link = tmp_path / "ttySTIM"
        self.emu = Stim300Emulator(self.link, **emu_kw)  # type: ignore[arg-type]
        self.bus = Bus()
        self.workers = WorkerPool(1)
        self.ctx = NodeContext(self.bus, RealClock(), self.workers)
        self.imu = self.bus.subscribe(IMU)
        self.depth = self.bus.subscribe(DEPTH)
        self.events = self.bus.subscribe(EVENTS)
        self.health = self.bus.subscribe(HEALTH)
        self.node: Stim300Node | None = None
        self.task: asyncio.Task[None] | None = None

    async def start(self, **opts: object) -> Stim300Node:
        self.emu.start()
        self.node = Stim300Node(
            self.ctx,
            ImuSection(port=str(self.link)),
            options=Stim300Options(**opts),  # type: ignore[arg-type]
        )
        await self.node.configure()
        self.task = asyncio.create_task(self.node.run())
        await asyncio.wait_for(self.node.wait_ready(), 5.0)
        return self.node

    async def close(self) -> None:
        if self.task is not None:
            self.task.cancel()
            await asyncio.gather(self.task, return_exceptions=True)
        if self.node is not None:
            await self.node.stop()
        self.emu.close()
        self.workers.shutdown()


@pytest.fixture
async def rig(tmp_path: Path) -> AsyncIterator[Rig]:
    r = Rig(tmp_path)
    yield r
    await r.close()


async def _until(cond: object, timeout_s: float = 3.0) -> float:
    """Wait until cond() is true; returns the seconds it took."""
    t0 = time.perf_counter()
    while not cond():  # type: ignore[operator]
        if time.perf_counter() - t0 > timeout_s:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.001)
    return time.perf_counter() - t0


async def test_publishes_imu_and_depth_from_a_pty(rig: Rig) -> None:
    node = await rig.start()
    await asyncio.sleep(0.3)
    msgs = rig.imu.drain()
    assert len(msgs) >= 10
    assert b"C" in rig.emu.commands  # asked for the configuration at start-up
    assert node.decoder.configuration is not None
    assert node.decoder.config.datagram_id == 0xAF
    t = np.array([m.t_ns for m in msgs])
    assert (np.diff(t) > 0).all()
    counters = [m.counter for m in msgs]
    assert all((b - a) % 256 == 16 for a, b in zip(counters, counters[1:], strict=False))
    last = msgs[-1]
    assert last.accel_m_s2[2] == pytest.approx(9.80665, abs=1e-4)
    assert last.temperature_c == pytest.approx(25.0)
    assert last.status == 0
    depth = rig.depth.drain()
    assert len(depth) == len(msgs) + rig.depth.dropped
    assert depth[-1].depth_m == pytest.approx(2.0, abs=1e-3)
    assert depth[-1].t_ns == last.t_ns
    assert node.health_level is HealthLevel.OK
    assert node.decoder.counters.crc_failed == 0 and node.gaps.gaps == 0


async def test_pty_vanishes_degraded_then_reconnects(rig: Rig) -> None:
    node = await rig.start()
    lags: list[float] = []

    async def probe() -> None:  # the loop must never block
        while True:
            t = time.perf_counter()
            await asyncio.sleep(0.002)
            lags.append(time.perf_counter() - t)

    prober = asyncio.create_task(probe())
    rig.health.drain()
    t_vanish = rig.ctx.clock.now_ns()
    rig.emu.vanish()
    await _until(lambda: node.health_level is HealthLevel.DEGRADED, 1.0)
    health = rig.health.drain()
    assert health and health[-1].level is HealthLevel.DEGRADED and "lost" in health[-1].message
    assert health[-1].t_ns - t_vanish < 100_000_000  # DEGRADED within 100 ms
    events = rig.events.drain()
    assert [(e.source, e.name) for e in events] == [("drivers", "imu_lost")]
    await asyncio.sleep(0.3)  # reconnect attempts fail with back-off meanwhile
    n_before = node.published
    rig.emu.reappear()
    await _until(lambda: node.health_level is HealthLevel.OK and node.published > n_before + 5)
    assert node.reconnects >= 1
    assert ("drivers", "imu_restored") in [(e.source, e.name) for e in rig.events.drain()]
    assert rig.emu.commands.count(b"C") == 2  # configuration read again after reconnecting
    prober.cancel()
    await asyncio.gather(prober, return_exceptions=True)
    assert max(lags) < 0.25


async def test_silence_is_reported_and_recovers(rig: Rig) -> None:
    node = await rig.start(silence_timeout_s=0.08)
    rig.emu.pause()
    await _until(lambda: node.health_level is HealthLevel.DEGRADED, 1.0)
    assert "no valid datagram" in node.health_message
    assert [e.name for e in rig.events.drain()] == ["imu_lost"]
    rig.emu.resume()
    await _until(lambda: node.health_level is HealthLevel.OK)
    assert [e.name for e in rig.events.drain()] == ["imu_restored"]


async def test_service_mode_exchange_then_binary_again(rig: Rig) -> None:
    node = await rig.start()
    text = await node.service_mode(["i"])
    assert "SERVICE MODE" in text and "i: OK" in text
    assert b"SERVICEMODE" in rig.emu.commands and b"x N" in rig.emu.commands
    n = node.published
    await _until(lambda: node.published > n + 5)


async def test_without_configuration_reply_defaults_are_used(tmp_path: Path) -> None:
    r = Rig(tmp_path, answer_commands=False)
    try:
        node = await r.start(config_timeout_s=0.1)
        assert node.held > 0  # samples before the timeout are not published
        assert node.decoder.configuration is None
        assert r.imu.drain()
    finally:
        await r.close()


async def test_configure_fails_without_port(tmp_path: Path) -> None:
    bus = Bus()
    workers = WorkerPool(1)
    try:
        node = Stim300Node(
            NodeContext(bus, RealClock(), workers), ImuSection(port=str(tmp_path / "none"))
        )
        with pytest.raises(Stim300PortError, match="cannot open"):
            await node.configure()
    finally:
        workers.shutdown()


async def test_ingest_seam_with_a_custom_stamper() -> None:
    """A sync board forwards raw datagrams with its own timestamps through ``ingest``."""
    from usm_autonomy.drivers.stim300.emulator import default_datagrams

    bus = Bus()
    workers = WorkerPool(1)
    try:
        ctx = NodeContext(bus, RealClock(), workers)
        node = Stim300Node(
            ctx,
            options=Stim300Options(request_config=False),
            stamper=lambda t_rx, _since: t_rx,
            depth=DepthCalibration(10.0, -1.0),
        )
        sub, dsub = bus.subscribe(IMU), bus.subscribe(DEPTH)
        assert node.ingest(default_datagrams()(0, 3), 123) == 3
        assert [m.t_ns for m in sub.drain()] == [123] * 3
        assert dsub.drain()[0].depth_m == pytest.approx(
            10.0 * DepthCalibration().voltage_v(2.0) - 1.0
        )
    finally:
        workers.shutdown()


def test_to_imu_sample_incremental_units() -> None:
    from usm_autonomy.drivers.stim300.codec import Stim300Decoder, encode_datagram
    from usm_autonomy.drivers.stim300.protocol import AccUnit, GyroUnit, Stim300Config

    cfg = Stim300Config(
        gyro_unit=GyroUnit.INCREMENTAL_ANGLE,
        acc_unit=AccUnit.INCREMENTAL_VELOCITY,
        sample_rate_hz=125.0,
    )
    s = Stim300Decoder(cfg).feed(
        encode_datagram(0x91, gyro=(0.008, 0, 0), acc=(0, 0, 0.08), config=cfg)
    )[0]
    m = to_imu_sample(s, 0, cfg)
    assert m.omega_rad_s[0] == pytest.approx(1.0, rel=1e-4)
    assert m.accel_m_s2[2] == pytest.approx(10.0, rel=1e-4)
    with pytest.raises(ValueError, match="INTEGRATED"):
        to_imu_sample(s, 0, cfg.replace(gyro_unit=GyroUnit.INTEGRATED_ANGLE))

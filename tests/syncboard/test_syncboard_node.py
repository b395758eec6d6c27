"""SyncBoardNode on a real Bus against the sync-board emulator (the firmware core on UDP
loopback, built with make/g++): IMU at 125 Hz stamped at the sync pulse, triggers every 6th
sample and at run time every 4th, the camera-offset routine, clock-sync error with 2 ms of
injected jitter against the emulator's true clock, board killed and restarted, corrupted
datagrams, leak alarm."""

from __future__ import annotations

import asyncio
import json
import socket
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import pytest

from usm_autonomy.config.schema import SyncBoardSection
from usm_autonomy.core.bus import Bus, Subscription
from usm_autonomy.core.clock import RealClock
from usm_autonomy.core.messages import Event, Health, HealthLevel, ImuSample
from usm_autonomy.core.node import NodeContext, Supervisor, WorkerPool
from usm_autonomy.core.topics import EVENTS, HEALTH, IMU
from usm_autonomy.drivers.syncboard.node import SyncBoardNode
from usm_autonomy.drivers.syncboard.settings import SyncBoardClientSection
from usm_autonomy.drivers.syncboard.topics import (
    CAMERA_TRIGGER,
    SYNCBOARD_STATUS,
    CameraTrigger,
)

T = TypeVar("T")
PERIOD_NS = 8_000_000  # 125 Hz


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = int(s.getsockname()[1])
    s.close()
    return port


class Emulator:
    def __init__(self, proc: asyncio.subprocess.Process, ready: dict[str, Any], epoch_ns: int):
        self.proc = proc
        self.ready = ready
        self.epoch_ns = epoch_ns  # RealClock minus CLOCK_MONOTONIC

    def pulse_host_ns(self, pulse_count: int) -> int:
        """True host (RealClock) time of TOV pulse k: the emulator ticks at h0 + k * period."""
        return int(self.ready["clock_host_ref_ns"]) + pulse_count * PERIOD_NS + self.epoch_ns

    def board_to_host_ns(self, t_board_us: int) -> float:
        r = self.ready
        d = float(r["clock_drift_ppm"]) * 1e-6
        dt_us = t_board_us - int(r["clock_board_ref_us"])
        return int(r["clock_host_ref_ns"]) + dt_us * 1000 / (1 + d) + self.epoch_ns

    async def command(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write((line + "\n").encode())
        await self.proc.stdin.drain()


@dataclass
class Rig:
    node: SyncBoardNode
    bus: Bus
    clock: RealClock
    board_port: int
    emulator_bin: Path
    imu: Subscription[ImuSample]
    triggers: Subscription[CameraTrigger]
    events: Subscription[Event]
    health: Subscription[Health]
    emulators: list[Emulator] = field(default_factory=list)

    @property
    def client_port(self) -> int:
        t = self.node.client.transport
        assert t is not None
        return int(t.local_address[1])  # type: ignore[attr-defined]

    async def start_emulator(self, *args: str) -> Emulator:
        proc = await asyncio.create_subprocess_exec(
            str(self.emulator_bin),
            "--host-port",
            str(self.client_port),
            "--board-port",
            str(self.board_port),
            *args,
            stdin=asyncio.subprocess.PIPE,
            stdout=asyncio.subprocess.PIPE,
        )
        assert proc.stdout is not None
        ready = json.loads(await asyncio.wait_for(proc.stdout.readline(), 10))
        assert ready["event"] == "ready" and ready["board_port"] == self.board_port
        epoch = self.clock.now_ns() - time.monotonic_ns()
        emu = Emulator(proc, ready, epoch)
        self.emulators.append(emu)
        return emu


MakeRig = Callable[..., Awaitable[Rig]]


async def next_msg(sub: Subscription[T], pred: Callable[[T], bool], timeout: float = 3.0) -> T:
    async def scan() -> T:
        while True:
            msg = await sub.get()
            if pred(msg):
                return msg

    return await asyncio.wait_for(scan(), timeout)


async def collect(sub: Subscription[T], n: int, timeout: float = 5.0) -> list[T]:
    out: list[T] = []

    async def fill() -> None:
        while len(out) < n:
            out.append(await sub.get())

    await asyncio.wait_for(fill(), timeout)
    return out


@pytest.fixture
async def make_rig(emulator_bin: Path) -> AsyncIterator[MakeRig]:
    made: list[tuple[Rig, Supervisor, WorkerPool]] = []

    async def make(**settings: Any) -> Rig:
        bus = Bus()
        clock = RealClock()
        workers = WorkerPool(1)
        ctx = NodeContext(bus, clock, workers)
        port = free_udp_port()
        s = SyncBoardClientSection(local_host="127.0.0.1", local_port=0, **settings)
        node = SyncBoardNode(ctx, SyncBoardSection(host="127.0.0.1", port=port), s)
        rig = Rig(
            node,
            bus,
            clock,
            port,
            emulator_bin,
            bus.subscribe(IMU),
            bus.subscribe(CAMERA_TRIGGER),
            bus.subscribe(EVENTS),
            bus.subscribe(HEALTH),
        )
        sup = Supervisor(ctx)
        sup.add(node)
        await node.configure()
        sup.start(node)
        made.append((rig, sup, workers))
        return rig

    yield make
    for rig, sup, workers in made:
        await sup.stop_all()
        for emu in rig.emulators:
            if emu.proc.returncode is None:
                emu.proc.kill()
                await emu.proc.wait()
        workers.shutdown()


async def test_imu_at_125_hz_triggers_every_6th_then_4th(make_rig: MakeRig) -> None:
    rig = await make_rig()
    await rig.start_emulator("--status-period-ms", "200")
    await asyncio.wait_for(rig.node.wait_ready(), 5)
    rig.imu.drain()
    rig.triggers.drain()
    imu = await collect(rig.imu, 80)
    trig = rig.triggers.drain() + await collect(rig.triggers, 2)
    # every pulse, none lost, 8 ms apart on the host clock (board times through the model)
    counters = [s.counter for s in imu]
    assert counters == list(range(counters[0], counters[0] + len(imu)))
    dt = np.diff([s.t_ns for s in imu])
    assert np.all(np.abs(dt - PERIOD_NS) < 200_000)  # model refits move it by < 0.1 ms
    rate_hz = (len(imu) - 1) * 1e9 / (imu[-1].t_ns - imu[0].t_ns)
    assert abs(rate_hz - 125.0) < 0.5
    for s in imu:  # decoded by the STIM300 codec from the emulator's 0x93 datagrams
        assert s.omega_rad_s.shape == (3,) and np.all(np.isfinite(s.omega_rad_s))
        assert np.all(np.isfinite(s.accel_m_s2)) and s.status == 0
    # triggers on every 6th pulse, stamped like the IMU sample of that pulse
    by_pulse = {s.counter: s for s in imu}
    seqs = [t.seq for t in trig]
    assert seqs == list(range(seqs[0], seqs[0] + len(trig)))
    for t in trig:
        assert t.source == "imu" and t.trigger_ratio == 6 and t.synced
        assert t.pulse_count % 6 == 0
        if t.pulse_count in by_pulse:
            assert abs(t.t_ns - by_pulse[t.pulse_count].t_ns) <= 1_000
    # corrupted datagrams sent to the client's port are counted and skipped
    c0 = rig.node.client.counters.corrupted
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for d in (b"", b"SB", b"not a frame", b"SB\x01\x81\x00\x00" + bytes(12)):
        junk.sendto(d, ("127.0.0.1", rig.client_port))
    junk.close()
    # the ratio changes at run time
    await rig.node.set_trigger_ratio(4)
    rig.triggers.drain()
    late = await collect(rig.triggers, 3)
    assert all(t.trigger_ratio == 4 for t in late)
    assert np.diff([t.pulse_count for t in late]).tolist() == [4, 4]
    assert rig.node.client.counters.corrupted - c0 == 4
    assert not rig.node.client.link_lost
    # the camera-offset routine: triggers from the main loop, then IMU triggers resume
    await rig.node.start_offset_calibration(period_ms=150, count=2)
    cal = [
        await next_msg(rig.triggers, lambda t: t.source == "offset_calibration") for _ in range(2)
    ]
    assert 150_000 <= cal[1].t_board_us - cal[0].t_board_us < 200_000
    await next_msg(rig.triggers, lambda t: t.source == "imu")
    st = rig.bus.latest(SYNCBOARD_STATUS)
    assert st is not None and st.synced and st.link_up
    now = rig.node.status()
    assert now.imu_published >= 80 and now.triggers >= 5 and now.lost == 0
    assert now.corrupted == rig.node.client.counters.corrupted
    assert now.trigger_ratio == 4


async def test_clock_sync_error_within_0_1_ms_with_2_ms_jitter(make_rig: MakeRig) -> None:
    rig = await make_rig()
    emu = await rig.start_emulator(
        "--jitter-ms", "2", "--drift-ppm", "20", "--clock-offset-ms", "-1500.25", "--seed", "7"
    )
    await asyncio.wait_for(rig.node.wait_ready(), 5)
    await asyncio.sleep(1.0)
    rig.imu.drain()
    rig.triggers.drain()
    imu = await collect(rig.imu, 250)  # 2 s at 125 Hz
    trig = rig.triggers.drain()
    err_imu_us = np.array([(s.t_ns - emu.pulse_host_ns(s.counter)) / 1e3 for s in imu])
    err_trig_us = np.array([(t.t_ns - emu.board_to_host_ns(t.t_board_us)) / 1e3 for t in trig])
    assert len(trig) >= 30 and all(t.synced for t in trig)
    assert np.max(np.abs(err_imu_us)) <= 100.0, f"IMU time error up to {err_imu_us} us"
    assert np.max(np.abs(err_trig_us)) <= 100.0, f"trigger time error up to {err_trig_us} us"
    st = rig.node.status()
    assert st.synced and st.rtt_min_ns < 2_000_000 and st.sync_rejected == 0


async def test_board_killed_then_restarted(make_rig: MakeRig) -> None:
    rig = await make_rig()
    first = await rig.start_emulator("--boot-id", "100", "--status-period-ms", "200")
    await asyncio.wait_for(rig.node.wait_ready(), 5)
    await next_msg(rig.health, lambda h: h.level is HealthLevel.OK)
    await collect(rig.imu, 10)
    assert rig.node.client.reboot_detector.boot_id == 100
    t_kill = rig.clock.now_ns()
    first.proc.kill()
    await first.proc.wait()
    lost = await next_msg(rig.events, lambda e: e.name == "syncboard_lost", 2.0)
    assert lost.source == "drivers" and "no frame from the sync board" in lost.reason
    silent_ms = float(lost.reason.split(" for ")[1].split(" ms")[0])
    timeout_ms = rig.node.settings.silence_timeout_s * 1e3
    assert timeout_ms <= silent_ms < 250  # timed from the last frame, not from a polling tick
    # detected one silence timeout after the last frame, i.e. <= 100 ms after the kill plus
    # the loop's scheduling delay (benchmarks/bench_syncboard_client.py measures it)
    assert lost.t_ns - t_kill < 250_000_000
    h = await next_msg(rig.health, lambda h: h.level is HealthLevel.DEGRADED)
    assert "silent" in h.message and h.source == "syncboard"
    assert not rig.node.client.synced or rig.node.client.link_lost

    second = await rig.start_emulator("--boot-id", "200", "--status-period-ms", "200")
    reboot = await next_msg(rig.events, lambda e: e.name == "syncboard_reboot", 3.0)
    assert "0x00000064" in reboot.reason  # boot 100 ended
    await next_msg(rig.events, lambda e: e.name == "syncboard_restored", 3.0)
    await next_msg(rig.health, lambda h: h.level is HealthLevel.OK, 5.0)
    c = rig.node.client
    assert c.reboot_detector.boot_id == 200 and c.reboot_detector.reboots == 1
    assert c.synced and c.estimator.n_exchanges <= c.counters.sync_replies
    rig.imu.drain()
    imu = await collect(rig.imu, 10)
    assert imu[0].counter < 200  # the new boot's pulse counter
    err = [abs(s.t_ns - second.pulse_host_ns(s.counter)) for s in imu]
    assert max(err) < 500_000  # the new boot's clock (it restarted at 0), not the old one's
    st = rig.node.status()
    assert st.reboots == 1 and st.silences == 1 and st.boot_id == 200 and st.link_up


async def test_leak_alarm_raises_the_leak_event(make_rig: MakeRig) -> None:
    rig = await make_rig()
    emu = await rig.start_emulator("--status-period-ms", "200")
    await asyncio.wait_for(rig.node.wait_ready(), 5)
    assert rig.health.drain()[-1].level is HealthLevel.OK
    await emu.command("leak 1")
    ev = await next_msg(rig.events, lambda e: e.name == "leak")
    assert ev.source == "drivers" and "leak sensor 0 wet" in ev.reason
    h = await next_msg(rig.health, lambda h: h.level is HealthLevel.DEGRADED)
    assert "leak" in h.message
    await emu.command("leak 3")
    ev = await next_msg(rig.events, lambda e: e.name == "leak")
    assert "leak sensor 0, 1 wet (mask 0x03)" in ev.reason
    await emu.command("leak 0")
    await next_msg(rig.events, lambda e: e.name == "leak_cleared")
    await next_msg(rig.health, lambda h: h.level is HealthLevel.OK)
    # lights: acknowledged, reported back in STATUS
    await rig.node.set_light(1, 500)
    rig.node.client.request_status()

    async def lights() -> None:
        while True:
            st = rig.node.client.last_status
            if st is not None and st.light_level_permille == (0, 500):
                return
            await asyncio.sleep(0.01)

    await asyncio.wait_for(lights(), 3)

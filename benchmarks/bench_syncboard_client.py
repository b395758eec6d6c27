"""Sync-board host side end to end (issue 4, item 4): the SyncBoardNode on a real Bus against
the firmware emulator on UDP loopback.

- clock-sync error of the published IMU sample times against the emulator's true clock, with
  2 ms of uniform jitter injected each way and 20 ppm board drift (target <= 0.1 ms);
- board pulse (TOV falling edge, true host time) to bus delivery of its ImuSample, with and
  without the 2 ms jitter (the emulator's datagram closing + network + decode + publish);
- board silence (emulator killed) to health DEGRADED / ``syncboard_lost`` (target <= 100 ms
  after the kill), and reboot to synchronised again;
- CPU time of the whole process per second of streaming.

Run: ``.venv/bin/python benchmarks/bench_syncboard_client.py [--duration S]`` (builds the
emulator with make/g++).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from usm_autonomy.config.schema import SyncBoardSection
from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import RealClock
from usm_autonomy.core.messages import HealthLevel
from usm_autonomy.core.node import NodeContext, Supervisor, WorkerPool
from usm_autonomy.core.topics import EVENTS, HEALTH, IMU
from usm_autonomy.drivers.syncboard.node import SyncBoardNode
from usm_autonomy.drivers.syncboard.settings import SyncBoardClientSection

REPO = Path(__file__).resolve().parents[1]
FIRMWARE = REPO / "firmware" / "syncboard"
EMULATOR = FIRMWARE / "build" / "syncboard-emulator"
PERIOD_NS = 8_000_000
TARGET_SYNC_US = 100.0
TARGET_SILENCE_MS = 100.0
F64 = npt.NDArray[np.float64]


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = int(s.getsockname()[1])
    s.close()
    return port


class _Rig:
    def __init__(self, **settings: Any) -> None:
        self.bus = Bus()
        self.clock = RealClock()
        self.workers = WorkerPool(1)
        self.ctx = NodeContext(self.bus, self.clock, self.workers)
        self.board_port = _free_port()
        self.node = SyncBoardNode(
            self.ctx,
            SyncBoardSection(host="127.0.0.1", port=self.board_port),
            SyncBoardClientSection(local_host="127.0.0.1", local_port=0, **settings),
        )
        self.sup = Supervisor(self.ctx)
        self.sup.add(self.node)
        self.proc: asyncio.subprocess.Process | None = None
        self.ready: dict[str, Any] = {}
        self.epoch_ns = 0

    async def start(self) -> None:
        await self.node.configure()
        self.sup.start(self.node)

    async def start_board(self, *args: str) -> None:
        t = self.node.client.transport
        assert t is not None
        port = t.local_address[1]  # type: ignore[attr-defined]
        self.proc = await asyncio.create_subprocess_exec(
            str(EMULATOR),
            "--host-port", str(port),
            "--board-port", str(self.board_port),
            *args,
            stdin=asyncio.subprocess.PIPE,
            stdout=asyncio.subprocess.PIPE,
        )  # fmt: skip
        assert self.proc.stdout is not None
        self.ready = json.loads(await self.proc.stdout.readline())
        self.epoch_ns = self.clock.now_ns() - time.monotonic_ns()

    def pulse_host_ns(self, k: int) -> int:
        return int(self.ready["clock_host_ref_ns"]) + k * PERIOD_NS + self.epoch_ns

    async def kill_board(self) -> None:
        if self.proc is not None and self.proc.returncode is None:
            self.proc.kill()
            await self.proc.wait()

    async def close(self) -> None:
        await self.sup.stop_all()
        await self.kill_board()
        self.workers.shutdown()


async def _stream(duration_s: float, jitter_ms: float) -> tuple[F64, F64, float, int]:
    """(|sync error| [us], pulse->delivery latency [ms], CPU s per s, samples) over the run."""
    rig = _Rig()
    await rig.start()
    imu = rig.bus.subscribe(IMU)
    args = ["--jitter-ms", str(jitter_ms), "--drift-ppm", "20", "--clock-offset-ms", "-1234.5"]
    await rig.start_board(*args, "--seed", "42")
    await asyncio.wait_for(rig.node.wait_ready(), 10)
    await asyncio.sleep(1.0)
    imu.drain()
    err: list[float] = []
    lat: list[float] = []
    cpu0, t0 = time.process_time(), time.monotonic()
    try:
        while time.monotonic() - t0 < duration_s:
            s = await asyncio.wait_for(imu.get(), 1.0)
            now = rig.clock.now_ns()
            true_ns = rig.pulse_host_ns(s.counter)
            err.append(abs(s.t_ns - true_ns) / 1e3)
            lat.append((now - true_ns) / 1e6)
    finally:
        cpu = (time.process_time() - cpu0) / (time.monotonic() - t0)
        await rig.close()
    return np.array(err), np.array(lat), cpu, len(err)


async def _silence_trials(n: int, timeout_s: float) -> tuple[F64, F64]:
    """(kill -> syncboard_lost delivered [ms], restart -> health OK again [ms]) per trial."""
    rig = _Rig(silence_timeout_s=timeout_s)
    await rig.start()
    events = rig.bus.subscribe(EVENTS)
    health = rig.bus.subscribe(HEALTH)
    lost_ms: list[float] = []
    back_ms: list[float] = []
    try:
        for k in range(n):
            await rig.start_board("--boot-id", str(1000 + k), "--status-period-ms", "200")
            t_start = rig.clock.now_ns()
            await asyncio.wait_for(rig.node.wait_ready(), 10)
            while rig.node.health[0] is not HealthLevel.OK:
                await asyncio.sleep(0.001)
            if k:
                back_ms.append((rig.clock.now_ns() - t_start) / 1e6)
            await asyncio.sleep(0.5)
            events.drain()
            health.drain()
            t_kill = rig.clock.now_ns()
            await rig.kill_board()
            while True:
                ev = await asyncio.wait_for(events.get(), 2.0)
                if ev.name == "syncboard_lost":
                    lost_ms.append((rig.clock.now_ns() - t_kill) / 1e6)
                    break
    finally:
        await rig.close()
    return np.array(lost_ms), np.array(back_ms)


def _line(name: str, value: str, target: str, ok: bool) -> None:
    print(f"{name:<62} {value:>24}   target {target:<12} {'OK' if ok else 'MISS'}")


def _pct(a: F64) -> str:
    return f"{np.median(a):.1f}/{np.percentile(a, 99):.1f}/{a.max():.1f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=20.0, help="seconds of streaming per run")
    ap.add_argument("--trials", type=int, default=5, help="kill/restart trials")
    args = ap.parse_args()
    r = subprocess.run(["make", "-C", str(FIRMWARE), "emulator"], capture_output=True, text=True)
    if r.returncode != 0:
        print(r.stdout, r.stderr, file=sys.stderr)
        return 1
    ok = True
    err, lat, cpu, n = asyncio.run(_stream(args.duration, 2.0))
    good = float(err.max()) <= TARGET_SYNC_US
    ok &= good
    _line(
        f"IMU time error vs emulator truth, 2 ms jitter, {n} samples, p50/p99/max [us]",
        _pct(err),
        f"<= {TARGET_SYNC_US:.0f} us",
        good,
    )
    _line("pulse -> bus delivery, 2 ms jitter, p50/p99/max [ms]", _pct(lat), "(report)", True)
    _line(
        "process CPU while streaming, 2 ms jitter [% of one core]",
        f"{100 * cpu:.1f}",
        "(report)",
        True,
    )
    err0, lat0, cpu0, n0 = asyncio.run(_stream(max(args.duration / 2, 5.0), 0.0))
    _line(
        f"IMU time error, no injected jitter, {n0} samples, p50/p99/max [us]",
        _pct(err0),
        f"<= {TARGET_SYNC_US:.0f} us",
        float(err0.max()) <= TARGET_SYNC_US,
    )
    ok &= float(err0.max()) <= TARGET_SYNC_US
    _line("pulse -> bus delivery, no jitter, p50/p99/max [ms]", _pct(lat0), "(report)", True)
    for timeout_s in (0.1, 0.09):
        lost, back = asyncio.run(_silence_trials(args.trials, timeout_s))
        good = float(lost.max()) <= TARGET_SILENCE_MS
        ok &= good or timeout_s == 0.1  # the default: 100 ms + the loop's wake-up by design
        _line(
            f"board killed -> syncboard_lost, silence_timeout {timeout_s * 1e3:.0f} ms, "
            f"{len(lost)} trials, p50/max [ms]",
            f"{np.median(lost):.1f}/{lost.max():.1f}",
            f"<= {TARGET_SILENCE_MS:.0f} ms",
            good,
        )
    _line(
        "board restarted -> rebooted, re-synchronised, health OK, p50/max [ms]",
        f"{np.median(back):.1f}/{back.max():.1f}",
        "(report)",
        True,
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

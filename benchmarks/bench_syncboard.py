"""Sync-board benchmarks (issue 4): clock-sync error against the emulator with 2 ms injected
network jitter, camera-offset estimate error on synthetic trigger/frame times, and the Python
protocol decode rate.

Run: ``.venv/bin/python benchmarks/bench_syncboard.py`` (builds the emulator with make/g++).
"""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import numpy.typing as npt

from usm_autonomy.drivers.syncboard import protocol as p
from usm_autonomy.drivers.syncboard.camera_offset import estimate_camera_offset
from usm_autonomy.drivers.syncboard.clock_sync import ClockSyncEstimator

REPO = Path(__file__).resolve().parents[1]
FIRMWARE = REPO / "firmware" / "syncboard"
EMULATOR = FIRMWARE / "build" / "syncboard-emulator"
TARGET_SYNC_US = 100.0
TARGET_CAMERA_US = 100.0


class _Host(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.replies: asyncio.Queue[tuple[int, p.TimeSyncReply]] = asyncio.Queue()

    def datagram_received(self, data: bytes, addr: tuple[str | object, int]) -> None:
        t4 = time.monotonic_ns()
        msg = p.decode(data).message
        if isinstance(msg, p.TimeSyncReply):
            self.replies.put_nowait((t4, msg))


async def _clock_sync_run(
    duration_s: float, rate_hz: float, window: int, warmup_s: float, drift_ppm: float
) -> npt.NDArray[np.float64]:
    """Online error [us] of the board->host map at each reply after the warm-up."""
    loop = asyncio.get_running_loop()
    transport, host = await loop.create_datagram_endpoint(_Host, local_addr=("127.0.0.1", 0))
    port = transport.get_extra_info("sockname")[1]
    proc = await asyncio.create_subprocess_exec(
        str(EMULATOR),
        "--host-port", str(port),
        "--board-port", "0",
        "--jitter-ms", "2",
        "--drift-ppm", str(drift_ppm),
        "--clock-offset-ms", "-1234.5678",
        "--seed", "42",
        stdin=asyncio.subprocess.PIPE,
        stdout=asyncio.subprocess.PIPE,
    )  # fmt: skip
    assert proc.stdout is not None and proc.stdin is not None
    ready = json.loads(await proc.stdout.readline())
    h0, b0 = int(ready["clock_host_ref_ns"]), int(ready["clock_board_ref_us"])
    d = float(ready["clock_drift_ppm"]) * 1e-6
    board = ("127.0.0.1", int(ready["board_port"]))
    est = ClockSyncEstimator(window=window)
    errors: list[float] = []
    t_start = time.monotonic()

    async def sender() -> None:
        i = 0
        while time.monotonic() - t_start < duration_s:
            transport.sendto(p.encode(p.TimeSyncRequest(i, time.monotonic_ns()), i), board)
            i += 1
            await asyncio.sleep(1.0 / rate_hz)

    task = asyncio.create_task(sender())
    try:
        while not task.done() or not host.replies.empty():
            try:
                t4, m = await asyncio.wait_for(host.replies.get(), 0.5)
            except TimeoutError:
                continue
            est.add_times(m.t1_host_ns, m.t2_board_us, m.t3_board_us, t4)
            if time.monotonic() - t_start >= warmup_s and est.ready:
                model = est.estimate()
                truth = h0 + (m.t3_board_us - b0) * 1000 / (1 + d)
                errors.append((model.board_to_host_ns(m.t3_board_us) - truth) / 1e3)
    finally:
        await task
        proc.stdin.write(b"quit\n")
        await proc.wait()
        transport.close()
    out: npt.NDArray[np.float64] = np.abs(np.asarray(errors, dtype=np.float64))
    return out


def _camera_offset_trials(n_trials: int, seed: int) -> npt.NDArray[np.float64]:
    """|error| [us] of the section 5.1.1 estimate: trigger times on the host clock carry a
    clock-sync error (N(0, 40 us)), camera stamps an exposure-start jitter (N(0, 10 us)) and one
    frame in 15 a gross stamp error (+-5 ms); arrival delays 0.2-3 ms (trigger report) and
    30-900 ms (image transfer); 15 triggers 2 s apart, 1 dropped frame in 10."""
    rng = np.random.default_rng(seed)
    errs = np.empty(n_trials)
    for k in range(n_trials):
        n = 15
        offset = int(rng.integers(-(10**12), 10**12))
        trig = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 2_000_000_000
        trig_host = trig + rng.normal(0, 40_000, n).astype(np.int64)
        ta = trig + rng.integers(200_000, 3_000_000, n)
        stamp = trig - offset + rng.normal(0, 10_000, n).astype(np.int64)
        gross = rng.random(n) < 1 / 15
        stamp[gross] += rng.choice([-5_000_000, 5_000_000], int(gross.sum()))
        fa = trig + rng.integers(30_000_000, 900_000_000, n)
        keep = rng.random(n) > 0.1
        if keep.sum() < 10:
            keep[:] = True
        est = estimate_camera_offset(trig_host, ta, stamp[keep], fa[keep])
        errs[k] = abs(est.offset_ns - offset) / 1e3
    return errs


def _decode_rate() -> tuple[float, float, float]:
    raw = bytes.fromhex(
        "93006000fff00019000000001893ffba5e07fbe70000bfb1fdcfab3fe76d001001f4d2a0cffa"
    )
    frames = [p.encode(p.ImuDatagram(8000 * i, i, 414, 16, raw), i) for i in range(20_000)]
    t0 = time.perf_counter()
    for f in frames:
        p.decode(f)
    single = len(frames) / (time.perf_counter() - t0)
    stream = b"".join(frames)
    dec = p.FrameStreamDecoder()
    t0 = time.perf_counter()
    n = 0
    for i in range(0, len(stream), 4096):
        n += len(dec.feed(stream[i : i + 4096]))
    dt = time.perf_counter() - t0
    assert n == len(frames)
    return single, n / dt, len(stream) / dt / 1e6


def _line(name: str, value: str, target: str, ok: bool) -> None:
    print(f"{name:<58} {value:>22}   target {target:<12} {'OK' if ok else 'MISS'}")


def main() -> int:
    r = subprocess.run(["make", "-C", str(FIRMWARE), "emulator"], capture_output=True, text=True)
    if r.returncode != 0:
        print(r.stdout, r.stderr, file=sys.stderr)
        return 1
    ok = True
    burst = asyncio.run(_clock_sync_run(1.2, 250.0, 512, 1.0, 25.0))
    online = asyncio.run(_clock_sync_run(12.0, 50.0, 256, 4.0, 40.0))
    for label, e in (
        ("clock sync, 300 exchanges in 1.2 s, 25 ppm drift", burst),
        ("clock sync, online 50 Hz, window 256, 40 ppm drift", online),
    ):
        good = float(np.percentile(e, 95)) <= TARGET_SYNC_US
        ok &= good
        _line(
            f"{label} |err| p50/p95/max [us]",
            f"{np.median(e):.1f}/{np.percentile(e, 95):.1f}/{e.max():.1f}",
            f"<= {TARGET_SYNC_US:.0f} us",
            good,
        )
    cam = _camera_offset_trials(2000, seed=7)
    good = float(np.percentile(cam, 95)) <= TARGET_CAMERA_US
    ok &= good
    _line(
        "camera offset (median of 10 matches) |err| p50/p95/max [us]",
        f"{np.median(cam):.1f}/{np.percentile(cam, 95):.1f}/{cam.max():.1f}",
        f"<= {TARGET_CAMERA_US:.0f} us",
        good,
    )
    single, streamed, mbps = _decode_rate()
    _line("protocol decode, single IMU frames [frames/s]", f"{single:,.0f}", "(report)", True)
    _line(
        "protocol stream decoder [frames/s, MB/s]", f"{streamed:,.0f}, {mbps:.1f}", "(report)", True
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

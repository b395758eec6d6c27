"""STIM300 driver benchmarks (issue 4, performance).

Run: ``.venv/bin/python benchmarks/bench_stim300.py [--latency-s 30] [--replay-speed 100]``.

1. Codec throughput on one core (target >= 200,000 datagrams/s): 0xAF datagrams decoded in
   64 KiB chunks, as arrays (``feed_batch``) and as ``Sample`` objects (``feed``).
2. Serial byte arrival to bus delivery latency over a pty at 125 Hz (target p99 <= 2 ms): an
   emulator in a child process writes one datagram per 8 ms and records the time just before
   each write; a subscriber of the IMU topic records when the ImuSample arrives (this includes
   the wake-up of the subscriber task, so it bounds the publish latency from above).
3. A replayed hour (target: no growth of the backlog or of the timestamp offset), twice:
   in simulated time (the real codec and node fed by a model of the serial path, with
   the figure 5.7 reader as a reference), and through the pty, 450,000 datagrams paced at
   ``--replay-speed`` times real time. There the backlog is bytes written minus bytes decoded
   and the offset is the node's stamp minus the write time, in real microseconds; growth
   compares the first and last 10 %. At 100x the pty buffer (about 20 KB) holds only ~25 ms,
   so a loaded machine that stalls the reader that long drops bytes (reported).
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing
import os
import sys
import tempfile
import time
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

from usm_autonomy.config.schema import ImuSection
from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import NS_PER_S
from usm_autonomy.core.node import NodeContext, WorkerPool
from usm_autonomy.core.topics import IMU
from usm_autonomy.drivers.stim300.codec import Stim300Decoder, encode_stream
from usm_autonomy.drivers.stim300.driver import Stim300Node, Stim300Options
from usm_autonomy.drivers.stim300.emulator import Stim300Emulator

GYRO_LSB_RAD_S = np.deg2rad(2.0**-14)


RT = {"on": False}


def _realtime() -> str:
    """SCHED_FIFO priority 10 for this process, when ``--rt`` asked and allowed."""
    if not RT["on"]:
        return "normal scheduling"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        return "SCHED_FIFO 10"
    except (AttributeError, OSError) as exc:
        return f"SCHED_FIFO refused ({exc})"


def _pin(cpu: int | None = None) -> str:
    try:
        cpus = sorted(os.sched_getaffinity(0))
        chosen = cpus[0] if cpu is None else cpus[cpu % len(cpus)]
        os.sched_setaffinity(0, {chosen})
        return f"pinned to CPU {chosen}"
    except (AttributeError, OSError):
        return "not pinned"


def indexed_datagrams(first: int, count: int) -> bytes:
    """0xAF datagrams whose gyro X count is the datagram index (to match write and receipt)."""
    i = np.arange(first, first + count)
    gyro = np.zeros((count, 3))
    gyro[:, 0] = i * GYRO_LSB_RAD_S
    gyro[:, 2] = 0.01
    t3 = np.full((count, 3), 25.0)
    return encode_stream(
        0xAF,
        gyro=gyro,
        acc=np.tile([0.0, 0.0, 9.80665], (count, 1)),
        incl=np.tile([0.0, 0.0, 9.80665], (count, 1)),
        temp_gyro_c=t3,
        temp_acc_c=t3,
        temp_incl_c=t3,
        aux_v=np.full(count, 1.8),
        counter=i * 16,
        latency_us=500,
    )


def bench_codec(n: int = 200_000) -> None:
    data = indexed_datagrams(0, n)
    chunk = 1 << 16
    Stim300Decoder().feed(data[:200])  # load the compiled kernels
    for label, method in (("arrays (feed_batch)", "feed_batch"), ("Sample objects (feed)", "feed")):
        best = 0.0
        for _ in range(3):
            dec = Stim300Decoder()
            fn = getattr(dec, method)
            t0 = time.perf_counter()
            got = 0
            for k in range(0, len(data), chunk):
                got += len(fn(data[k : k + chunk]))
            rate = got / (time.perf_counter() - t0)
            assert got == n, got
            best = max(best, rate)
        ok = "OK" if best >= 200_000 else "BELOW TARGET"
        print(f"codec, {label:22s}: {best:12,.0f} datagrams/s  (target >= 200,000) {ok}")
    dec = Stim300Decoder()
    t0 = time.perf_counter()
    m = 20_000
    for k in range(m):
        dec.feed(data[63 * k : 63 * (k + 1)])
    rate = m / (time.perf_counter() - t0)
    print(f"codec, one datagram per feed : {rate:12,.0f} datagrams/s  (the 125 Hz driver path)")


def _emulate(
    link: str, per_write: int, time_scale: float, n_datagrams: int, conn: Connection, cpu: int
) -> None:
    _pin(cpu)
    emu = Stim300Emulator(
        Path(link),
        source=indexed_datagrams,
        per_write=per_write,
        time_scale=time_scale,
        log_writes=n_datagrams // per_write + 16,
    )
    emu.pause()  # nothing is written before the driver is connected
    emu.start()
    conn.send("ready")
    conn.recv()
    start_written = emu.bytes_written
    emu.resume()
    while emu.index < n_datagrams:
        time.sleep(0.01)
    emu.pause()
    time.sleep(0.2)
    conn.send(
        {
            "writes": list(emu.writes),
            "bytes_written": emu.bytes_written - start_written,
            "bytes_dropped": emu.bytes_dropped,
            "index": emu.index,
        }
    )
    conn.recv()
    emu.close()


class ScaledClock:
    """Real time run ``scale`` times faster (device time of a replay)."""

    kind = "real"

    def __init__(self, scale: float) -> None:
        self.scale = scale
        self._p0 = time.perf_counter_ns()

    def now_ns(self) -> int:
        return int((time.perf_counter_ns() - self._p0) * self.scale)

    async def sleep_until(self, t_ns: int) -> None:
        await asyncio.sleep(max(t_ns - self.now_ns(), 0) / self.scale / NS_PER_S)

    async def sleep(self, dt_ns: int) -> None:
        await asyncio.sleep(max(dt_ns, 0) / self.scale / NS_PER_S)


async def _drive(
    link: Path,
    conn: Connection,
    n_datagrams: int,
    clock: ScaledClock,
    sample_backlog: bool,
) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray, list[tuple[int, int]]]:
    bus = Bus()
    workers = WorkerPool(1)
    node = Stim300Node(
        NodeContext(bus, clock, workers),  # type: ignore[arg-type]
        ImuSection(port=str(link)),
        options=Stim300Options(request_config=False, silence_timeout_s=5.0),
        stamper=lambda t_rx, _since: t_rx,  # arrival stamps: the offset is the pure delay
    )
    sub = bus.subscribe(IMU)
    await node.configure()
    task = asyncio.create_task(node.run())
    fed0 = node.decoder.counters.bytes_fed
    idx: list[int] = []
    t_recv: list[int] = []
    t_stamp: list[int] = []
    backlog: list[tuple[int, int]] = []
    conn.send("go")
    loop = asyncio.get_running_loop()
    deadline = loop.time() + 3600.0
    got = 0
    last_poll = 0.0
    while got < n_datagrams and loop.time() < deadline:
        try:
            msg = await asyncio.wait_for(sub.get(), 2.0)
        except TimeoutError:
            break
        t_recv.append(time.perf_counter_ns())
        idx.append(int(round(msg.omega_rad_s[0] / GYRO_LSB_RAD_S)))
        t_stamp.append(msg.t_ns)
        got += 1
        if sample_backlog and loop.time() - last_poll > 0.05:
            last_poll = loop.time()
            backlog.append((time.perf_counter_ns(), node.decoder.counters.bytes_fed - fed0))
    stats = conn.recv()
    conn.send("done")
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)
    await node.stop()
    workers.shutdown()
    return stats, np.array(idx), np.array(t_recv), np.array(t_stamp), backlog


def _write_time_per_index(writes: list[tuple[int, int, int, int]], n: int) -> np.ndarray:
    t = np.full(n, -1, dtype=np.int64)
    for first, count, tw, _ in writes:
        hi = min(first + count, n)
        if first < n:
            t[first:hi] = tw
    return t


def bench_latency(seconds: float) -> None:
    n = int(125 * seconds)
    with tempfile.TemporaryDirectory() as d:
        link = Path(d) / "ttySTIM"
        parent, child = multiprocessing.get_context("fork").Pipe()
        proc = multiprocessing.get_context("fork").Process(
            target=_emulate, args=(str(link), 1, 1.0, n, child, 1)
        )
        proc.start()
        assert parent.recv() == "ready"
        stats, idx, t_recv, _, _ = asyncio.run(_drive(link, parent, n, ScaledClock(1.0), False))
        proc.join(5)
    t_write = _write_time_per_index(stats["writes"], n)
    ok = (idx >= 0) & (idx < n)
    lat_ms = (t_recv[ok] - t_write[idx[ok]]) / 1e6
    lat_ms = lat_ms[t_write[idx[ok]] > 0]
    p50, p99, mx = np.percentile(lat_ms, 50), np.percentile(lat_ms, 99), lat_ms.max()
    verdict = "OK" if p99 <= 2.0 else "ABOVE TARGET"
    print(
        f"pty latency at 125 Hz ({lat_ms.size} datagrams): p50 {p50:.3f} ms, p99 {p99:.3f} ms, "
        f"max {mx:.3f} ms  (target p99 <= 2 ms) {verdict}"
    )
    print(f"  bytes dropped by the emulator (driver fell behind): {stats['bytes_dropped']}")


def bench_floor(seconds: float) -> None:
    """The machine's own wake-up latency: a bare pipe ping between two processes at 125 Hz
    (no serial, no codec, no asyncio): the floor under the pty latency figure."""
    import select

    r, w = os.pipe()
    n = int(125 * seconds)
    pid = os.fork()
    if pid == 0:  # writer
        _pin(1)
        _realtime()
        os.close(r)
        for _ in range(n):
            os.write(w, time.perf_counter_ns().to_bytes(8, "little"))
            time.sleep(0.008)
        os._exit(0)
    os.close(w)
    lat = []
    while True:
        select.select([r], [], [])
        d = os.read(r, 8)
        if not d:
            break
        lat.append((time.perf_counter_ns() - int.from_bytes(d, "little")) / 1e6)
    os.close(r)
    os.waitpid(pid, 0)
    a = np.array(lat)
    print(
        f"machine floor, pipe ping at 125 Hz: p50 {np.median(a):.3f} ms, p99 "
        f"{np.percentile(a, 99):.3f} ms, max {a.max():.3f} ms (context for the pty figure)"
    )


def bench_replay(speed: float, n: int = 450_000) -> None:
    per_write = max(1, int(round(speed / 4)))  # about 500 writes per second
    with tempfile.TemporaryDirectory() as d:
        link = Path(d) / "ttySTIM"
        parent, child = multiprocessing.get_context("fork").Pipe()
        proc = multiprocessing.get_context("fork").Process(
            target=_emulate, args=(str(link), per_write, speed, n, child, 1)
        )
        proc.start()
        assert parent.recv() == "ready"
        t0 = time.perf_counter()
        clock = ScaledClock(speed)
        stats, idx, t_recv, t_stamp, backlog = asyncio.run(_drive(link, parent, n, clock, True))
        wall = time.perf_counter() - t0
        proc.join(5)
    t_write = _write_time_per_index(stats["writes"], n)
    ok = (idx >= 0) & (idx < n) & (t_write[np.clip(idx, 0, n - 1)] > 0)
    idx, t_stamp = idx[ok], t_stamp[ok]
    # node stamps are device time (scaled clock from its own origin): back to real ns
    stamp_real = t_stamp / speed + clock._p0
    offset_us = (stamp_real - t_write[idx]) / 1e3
    k = max(1, idx.size // 10)
    first, last = offset_us[:k], offset_us[-k:]
    device_h = idx / 125.0 / 3600.0
    slope = np.polyfit(device_h, offset_us, 1)[0] if idx.size > 2 else float("nan")
    w_times = np.array([w[2] for w in stats["writes"]], dtype=np.int64)
    w_bytes = np.array([w[3] for w in stats["writes"]], dtype=np.int64)  # really written
    bl = []
    for t_ns, fed in backlog:
        k_w = int(np.searchsorted(w_times, t_ns, side="right"))  # writes begun by t_ns
        n_written = int(w_bytes[k_w - 2]) if k_w >= 2 else 0  # the last may be in progress
        bl.append(max(n_written - fed, 0))
    bl_arr = np.array(bl) if bl else np.zeros(1)
    kb = max(1, bl_arr.size // 10)
    print(
        f"replayed hour: {idx.size:,} of {n:,} datagrams at {speed:g}x real time in {wall:.1f} s, "
        f"{stats['bytes_dropped']} bytes dropped"
    )
    print(
        f"  stamp - write offset: first 10 % p50 {np.median(first):.0f} us p99 "
        f"{np.percentile(first, 99):.0f} us; last 10 % p50 {np.median(last):.0f} us p99 "
        f"{np.percentile(last, 99):.0f} us; trend {slope:+.1f} us per device hour"
    )
    print(
        f"  backlog: first 10 % max {bl_arr[:kb].max():.0f} B, last 10 % max "
        f"{bl_arr[-kb:].max():.0f} B (sampled every 50 ms)"
    )
    grew = np.median(last) - np.median(first) > 1000.0 or bl_arr[-kb:].max() > 2 * max(
        bl_arr[:kb].max(), 63 * per_write
    )
    print(f"  target: no growth of backlog or offset -> {'GROWTH' if grew else 'OK, no growth'}")
    if stats["bytes_dropped"]:
        print(
            "  note: bytes were dropped: the reader was stalled longer than the pty buffer "
            f"holds at {speed:g}x (about {20480 / (63 * 125 * speed) * 1e3:.0f} ms)"
        )


class _SimClock:
    kind = "sim"

    def now_ns(self) -> int:
        return 0


async def _simulate(
    data: bytes, n: int, t_read: np.ndarray, t_usb: np.ndarray
) -> tuple[np.ndarray, int, int, float]:
    """Feed the node one read per distinct wake-up time; returns the stamps of every sample."""
    bus = Bus()
    workers = WorkerPool(1)
    node = Stim300Node(
        NodeContext(bus, _SimClock(), workers),  # type: ignore[arg-type]
        options=Stim300Options(request_config=False),
    )
    sub = bus.subscribe(IMU)
    stamps = np.empty(n, dtype=np.int64)
    got = 0
    pending_max = 0
    lag_max = 0
    starts = np.flatnonzero(np.diff(t_read, prepend=-1))
    bounds = np.append(starts, n)
    t0 = time.perf_counter()
    for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True):
        node.ingest(data[63 * a : 63 * b], int(t_read[a]))
        for m in sub.drain():
            stamps[got] = m.t_ns
            got += 1
        pending_max = max(pending_max, node.decoder.pending_bytes)
        lag_max = max(lag_max, int(t_read[a] - t_usb[a]))
    wall = time.perf_counter() - t0
    workers.shutdown()
    assert got == n, got
    return stamps, pending_max, lag_max, wall


def bench_replay_simulated(n: int = 450_000, seed: int = 0) -> None:
    """The hour in simulated time: the real codec and node, a model of the serial path.

    Datagram i starts on the wire at i * 8 ms + 80 us (921600 bit/s, 63 bytes); a USB-serial
    adapter hands bytes over on the next 1 ms tick (FTDI latency timer 1 ms); the host wakes
    50 us + Exp(50 us) later, and with probability 2e-4 per datagram the process is stalled for
    10-100 ms (reads then coalesce). The node drains each read at once. For contrast, the
    reader of figure 5.7: one datagram per poll at 124.875 Hz, stamped at the poll.
    """
    rng = np.random.default_rng(seed)
    byte_ns = 10 * NS_PER_S / 921600
    i = np.arange(n, dtype=np.int64)
    tx_start = i * 8_000_000 + 80_000
    tx_end = tx_start + int(round(63 * byte_ns))
    t_usb = -(-tx_end // 1_000_000) * 1_000_000
    t_read = t_usb + 50_000 + rng.exponential(50_000, n).astype(np.int64)
    stall = np.flatnonzero(rng.random(n) < 2e-4)
    for s in stall.tolist():
        until = t_read[s] + int(rng.uniform(10e6, 100e6))
        j = s
        while j < n and t_read[j] < until:
            t_read[j] = until
            j += 1
    t_read = np.maximum.accumulate(t_read)
    data = indexed_datagrams(0, n)
    stamps, pending_max, lag_max, wall = asyncio.run(_simulate(data, n, t_read, t_usb))
    off_ms = (stamps - tx_start) / 1e6
    k = n // 10
    hours = i / 125.0 / 3600.0
    slope = np.polyfit(hours, off_ms, 1)[0]
    reads = int(np.count_nonzero(np.diff(t_read, prepend=-1)))

    print(
        f"simulated hour: {n:,} datagrams, {reads:,} reads, {stall.size} stalls, "
        f"{wall:.1f} s of CPU"
    )
    print(
        f"  stamp - true offset: first 10 % p50 {np.median(off_ms[:k]):.3f} ms p99 "
        f"{np.percentile(off_ms[:k], 99):.3f} ms; last 10 % p50 {np.median(off_ms[-k:]):.3f} ms "
        f"p99 {np.percentile(off_ms[-k:], 99):.3f} ms; max {off_ms.max():.1f} ms (after a "
        f"stall); trend {slope:+.4f} ms per hour"
    )
    print(
        f"  backlog: decoder pending max {pending_max} B; longest wait in the OS buffer "
        f"{lag_max / 1e6:.1f} ms (stalls), never carried to the next read"
    )
    # figure 5.7: one datagram per poll, polls 0.1 % slower than the IMU
    poll_ns = NS_PER_S / 124.875
    k_poll = 0
    naive = np.empty(n)
    for j, ta in enumerate(t_usb.tolist()):
        k_poll = max(k_poll + 1, int(np.ceil(ta / poll_ns)))
        naive[j] = (k_poll * poll_ns - tx_start[j]) / 1e6
    nslope = np.polyfit(hours, naive, 1)[0]
    print(
        f"  reference, one-per-poll reader at 124.875 Hz: offset {np.median(naive[:k]):.1f} ms "
        f"-> {np.median(naive[-k:]):.1f} ms, trend {nslope:+.1f} ms per hour"
    )
    grew = abs(np.median(off_ms[-k:]) - np.median(off_ms[:k])) > 0.1 or pending_max > 63
    print(f"  target: no growth of backlog or offset -> {'GROWTH' if grew else 'OK, no growth'}")


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--latency-s", type=float, default=30.0, help="seconds of 125 Hz traffic")
    ap.add_argument("--replay-speed", type=float, default=100.0, help="pty replay, x real time")
    ap.add_argument("--rt", action="store_true", help="run driver and emulator SCHED_FIFO")
    ap.add_argument(
        "--skip", nargs="*", default=[], choices=["codec", "latency", "replay-sim", "replay-pty"]
    )
    args = ap.parse_args(argv)
    RT["on"] = args.rt
    print(f"bench_stim300: {_pin(0)}, {_realtime()}, Python {sys.version.split()[0]}")
    if "codec" not in args.skip:
        bench_codec()
    if "latency" not in args.skip:
        bench_floor(min(args.latency_s, 10.0))
        bench_latency(args.latency_s)
    if "replay-sim" not in args.skip:
        bench_replay_simulated()
    if "replay-pty" not in args.skip:
        bench_replay(args.replay_speed)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

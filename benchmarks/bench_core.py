"""Foundation benchmarks: bus throughput and latency, loop lag, start-up to IDLE.

Run: ``.venv/bin/python benchmarks/bench_core.py`` (pins itself to one core when it can).
Targets (issue 2): bus >= 200,000 msg/s through one latest-value and one FIFO topic with one
publisher and three subscribers on one core, publish-to-receive p99 <= 0.2 ms; loop lag
p99 <= 2 ms with the core nodes running; ``usm-autonomy run`` start-up to IDLE <= 3 s.
"""

from __future__ import annotations

import asyncio
import os
import re
import statistics
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from usm_autonomy.core.bus import Bus, Fifo, Latest, Topic


@dataclass(frozen=True, slots=True)
class Stamp:
    t_ns: int


async def throughput(topic: Topic[Stamp], n: int, n_subs: int = 3, batch: int = 64) -> float:
    bus = Bus()
    subs = [bus.subscribe(topic) for _ in range(n_subs)]
    done = asyncio.Event()
    counts = [0] * n_subs

    async def reader(i: int) -> None:
        async for m in subs[i]:
            counts[i] += 1
            if m.t_ns == n - 1:
                return

    tasks = [asyncio.create_task(reader(i)) for i in range(n_subs)]
    await asyncio.sleep(0)
    t0 = time.perf_counter()
    for start in range(0, n, batch):
        for i in range(start, min(start + batch, n)):
            bus.publish(topic, Stamp(i))
        await asyncio.sleep(0)
    await asyncio.gather(*tasks)
    dt = time.perf_counter() - t0
    done.set()
    if isinstance(topic.policy, Fifo):
        assert all(c == n for c in counts), counts  # nothing lost on the FIFO topic
    return n / dt


async def latency(topic: Topic[Stamp], n: int = 20000, n_subs: int = 3) -> np.ndarray:
    bus = Bus()
    subs = [bus.subscribe(topic) for _ in range(n_subs)]
    lat: list[int] = []

    async def reader(i: int) -> None:
        async for m in subs[i]:
            if m.t_ns < 0:  # end marker
                return
            lat.append(time.perf_counter_ns() - m.t_ns)

    tasks = [asyncio.create_task(reader(i)) for i in range(n_subs)]
    await asyncio.sleep(0)
    for _ in range(n):
        bus.publish(topic, Stamp(time.perf_counter_ns()))
        await asyncio.sleep(0)
        await asyncio.sleep(0)
    bus.publish(topic, Stamp(-1))
    await asyncio.wait_for(asyncio.gather(*tasks), 30)
    return np.asarray(lat) / 1e6


async def latency_threaded(topic: Topic[Stamp], n: int = 5000) -> np.ndarray:
    """Publish from a worker thread (call_soon_threadsafe hand-over) to one loop subscriber."""
    bus = Bus()
    sub = bus.subscribe(topic)
    lat: list[int] = []

    def worker() -> None:
        for _ in range(n):
            bus.publish(topic, Stamp(time.perf_counter_ns()))
            time.sleep(0.0002)

    th = threading.Thread(target=worker)
    th.start()
    while len(lat) < n:
        m = await sub.get()
        lat.append(time.perf_counter_ns() - m.t_ns)
    th.join()
    return np.asarray(lat) / 1e6


def loop_lag_with_core_nodes(seconds: float = 10.0) -> tuple[float, float, float]:
    from usm_autonomy.config.loader import load_config
    from usm_autonomy.core.clock import RealClock
    from usm_autonomy.core.topics import LOOP_LAG
    from usm_autonomy.mission.daemon import Daemon

    cfg = load_config()
    lags: list[float] = []

    async def go() -> None:
        d = Daemon(cfg, clock=RealClock(), builtin_nodes=False)  # the core nodes only
        run = asyncio.create_task(d.run(duration_s=seconds))
        while d.bus is None:
            await asyncio.sleep(0.01)
        sub = d.bus.subscribe(LOOP_LAG)
        while not run.done():
            try:
                m = await asyncio.wait_for(sub.get(), 0.5)
                lags.append(m.p99_ms)
            except (TimeoutError, Exception):
                if run.done():
                    break
        await run

    asyncio.run(go())
    return (statistics.median(lags), max(lags), float(len(lags)))


def bare_loop_lag(seconds: float = 5.0) -> tuple[float, float]:
    """Lag of an empty loop on this machine right now: the floor the daemon cannot beat."""

    async def go() -> list[float]:
        lags = []
        t_end = time.perf_counter() + seconds
        while time.perf_counter() < t_end:
            t0 = time.perf_counter()
            await asyncio.sleep(0.01)
            lags.append((time.perf_counter() - t0 - 0.01) * 1e3)
        return lags

    lags = asyncio.run(go())
    p50, p99 = np.percentile(lags, [50, 99])
    return float(p50), float(p99)


def startup_to_idle(repeats: int = 5) -> list[float]:
    out = []
    for _ in range(repeats):
        p = subprocess.run(
            [
                sys.executable,
                "-m",
                "usm_autonomy",
                "run",
                "--duration",
                "0.5",
                "--log-format",
                "json",
            ],
            capture_output=True,
            text=True,
            check=True,
        )
        m = re.search(r"daemon IDLE ([0-9.]+) s after start", p.stderr)
        assert m, p.stderr
        out.append(float(m.group(1)))
    return out


def main() -> None:
    try:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
        pinned = "pinned to one core"
    except (AttributeError, OSError):
        pinned = "not pinned"
    print(f"# bench_core ({pinned}, Python {sys.version.split()[0]})")
    fifo: Topic[Stamp] = Topic("bench/fifo", Stamp, Fifo(1024))
    latest: Topic[Stamp] = Topic("bench/latest", Stamp, Latest())
    n = 300_000
    r_f = asyncio.run(throughput(fifo, n))
    r_l = asyncio.run(throughput(latest, n))
    print(f"bus throughput FIFO   1 pub / 3 subs: {r_f:10,.0f} msg/s  (target >= 200,000)")
    print(f"bus throughput latest 1 pub / 3 subs: {r_l:10,.0f} msg/s  (target >= 200,000)")
    for name, topic in (("FIFO", fifo), ("latest", latest)):
        lat = asyncio.run(latency(topic))
        p50, p99 = np.percentile(lat, [50, 99])
        print(
            f"bus latency {name:6s} publish->receive: p50 {p50:.4f} ms  p99 {p99:.4f} ms"
            "  (target p99 <= 0.2 ms)"
        )
    lat = asyncio.run(latency_threaded(Topic("bench/thr", Stamp, Fifo(4096))))
    p50, p99 = np.percentile(lat, [50, 99])
    print(f"bus latency from a worker thread:      p50 {p50:.4f} ms  p99 {p99:.4f} ms")
    b50, b99 = bare_loop_lag()
    print(f"loop lag, bare asyncio loop (machine floor, 5 s): p50 {b50:.3f} ms p99 {b99:.3f} ms")
    med, worst, windows = loop_lag_with_core_nodes()
    print(
        f"loop lag p99 with core nodes (1 s windows over 10 s): median {med:.3f} ms, "
        f"worst {worst:.3f} ms over {windows:.0f} windows  (target p99 <= 2 ms)"
    )
    os.sched_setaffinity(0, os.sched_getaffinity(0) | set(range(os.cpu_count() or 1)))
    st = startup_to_idle()
    print(
        f"start-up of `usm-autonomy run` to IDLE: median {statistics.median(st):.2f} s, "
        f"max {max(st):.2f} s over {len(st)} runs  (target <= 3 s)"
    )
    print(f"(repo {Path(__file__).resolve().parents[1]})")


if __name__ == "__main__":
    main()

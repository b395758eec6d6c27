"""Simulator real-time factors (issue 3), single thread.

    .venv/bin/python benchmarks/bench_sim.py [--seconds S] [--scenarios a,b]

Figures: simulated seconds per second, single thread, as wall-clock time and as the CPU time
of the simulating thread (the 'one core' figure; on a shared, loaded machine the wall-clock
figure is lower):

- full sensor simulation at 644 x 482: stereo rendering + IMU + pressure, target >= 1x;
  also with the ground-truth boxes computed for every frame (informative);
- the lower-resolution presets 'half' (322 x 241) and 'quarter' (161 x 120), target >= 4x;
- truth only (IMU, pressure and ground truth, no images), target >= 50x.

The first frames load the Numba kernels from the cache; a warm-up runs before timing. The
machine's load matters: the script prints the load average next to the figures.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from usm_autonomy.sim.engine import SimEngine
from usm_autonomy.sim.scenarios import ScenarioFile, load_scenario


def _engine(name: str, preset: str, render: bool) -> SimEngine:
    scn, path = load_scenario(name)
    scn = scn.model_copy(update={"camera": scn.camera.model_copy(update={"preset": preset})})
    assert isinstance(scn, ScenarioFile)
    return SimEngine(scn, path, render=render)


def _drive(eng: SimEngine) -> None:
    if eng.platform.kind == "usm":
        nj = eng.platform.usm.geometry.n_joints  # type: ignore[union-attr]
        q = 0.3 * np.sin(np.arange(nj) + eng.t_s)
        eng.command(np.array([0.4, 0.0, 0.0, 0.0, 0.0, 0.08]), q, eng.t_s)


def realtime_factor(
    eng: SimEngine, seconds: float, boxes: bool, chunk: int | None = None
) -> tuple[float, float]:
    """(sim s per wall s, sim s per CPU s of this thread) over ``seconds`` of sim time.

    The CPU-time figure is what one dedicated core would achieve; on a shared, loaded machine
    the wall-clock figure is lower. ``chunk`` is the IMU block size (default: one camera period).
    """
    eng.warm_up()
    step = eng.step(eng.trigger_ratio)
    if eng.renderers is not None:
        seq, i = step.triggers[0]
        eng.render_stereo(seq, float(step.imu.t_s[i]), step.motion, i, boxes=boxes)
    block = chunk or eng.trigger_ratio
    n = int(round(seconds * eng.rate_hz / block))
    t0 = time.perf_counter()
    c0 = time.thread_time()
    for _ in range(n):
        _drive(eng)
        step = eng.step(block)
        if eng.renderers is not None:
            for seq, i in step.triggers:
                eng.render_stereo(seq, float(step.imu.t_s[i]), step.motion, i, boxes=boxes)
    wall = time.perf_counter() - t0
    cpu = time.thread_time() - c0
    sim = n * block / eng.rate_hz
    return sim / wall, sim / cpu


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per figure")
    ap.add_argument("--scenarios", default="pool_lin1,pipe_field")
    args = ap.parse_args()
    rows: list[tuple[str, str, tuple[float, float], float]] = []
    for name in args.scenarios.split(","):
        full = _engine(name, "full", True)
        rows.append((name, "full 644x482: stereo + IMU + pressure",
                     realtime_factor(full, args.seconds, boxes=False), 1.0))
        rows.append((name, "full 644x482 + ground-truth boxes",
                     realtime_factor(full, args.seconds, boxes=True), 1.0))
        half = _engine(name, "half", True)
        rows.append((name, "half 322x241: stereo + IMU + pressure",
                     realtime_factor(half, 2 * args.seconds, boxes=False), 4.0))
        quarter = _engine(name, "quarter", True)
        rows.append((name, "quarter 161x120: stereo + IMU + pressure",
                     realtime_factor(quarter, 4 * args.seconds, boxes=False), 4.0))
        truth = _engine(name, "full", False)
        rows.append((name, "truth only (no images)",
                     realtime_factor(truth, 20 * args.seconds, boxes=False, chunk=150), 50.0))
    load = os.getloadavg()
    print(f"bench_sim: one thread, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}, "
          f"{os.cpu_count()} CPUs")
    print(f"{'scenario':12s} {'what':40s} {'wall':>9s} {'1 core':>9s}   target")
    for name, what, (wall, cpu), target in rows:
        ok = "ok" if cpu >= target else "BELOW TARGET"
        print(f"{name:12s} {what:40s} {wall:8.2f}x {cpu:8.2f}x   >= {target:g}x  {ok}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

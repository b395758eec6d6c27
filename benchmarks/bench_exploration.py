"""Exploration benchmark (issue 11): strategy comparison in the 375 m^2 field and the frontier
update + goal selection time per map update on a 100 x 100 x 30 m map.

    .venv/bin/python benchmarks/bench_exploration.py [--seeds 10] [--skip-compare]

Targets: the combined strategy reaches >= 95 % coverage with a mean path length below the
thesis's best (information gain, 99.68 m) and less total yaw change than nearest frontier;
frontier update + goal selection <= 50 ms per map update.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from usm_autonomy.exploration.compare import compare, format_table, summarise
from usm_autonomy.exploration.frontiers import FrontierTracker
from usm_autonomy.exploration.geofence import Geofence
from usm_autonomy.exploration.selection import select_goal, weights_for
from usm_autonomy.exploration.sim import SimSettings, TruthSensor
from usm_autonomy.mapping.config import MappingSection
from usm_autonomy.mapping.occupancy import OccupancyMap
from usm_autonomy.sim.scenarios import load_scenario
from usm_autonomy.sim.world import build_world

THESIS_BEST_M = 99.68
TARGET_MS = 50.0


def bench_compare(seeds: int) -> bool:
    scn, _ = load_scenario("exploration_375")
    t0 = time.perf_counter()
    results, _ = compare(scn, seeds)
    stats = {s.strategy: s for s in summarise(results)}
    print(f"== strategy comparison, exploration_375, {seeds} seeds "
          f"({time.perf_counter() - t0:.0f} s, grid planner)")
    print(format_table(list(stats.values())))
    c, n = stats["combined"], stats["nearest"]
    ok_cov = c.n_reached_95 == c.n
    ok_len = c.mean_length_m < THESIS_BEST_M
    ok_yaw = c.mean_yaw_change_deg < n.mean_yaw_change_deg
    print(f"combined reaches 95 % in {c.n_reached_95}/{c.n} runs (target all)      "
          f"{'OK' if ok_cov else 'MISS'}")
    print(f"combined mean path {c.mean_length_m:.2f} m vs target < {THESIS_BEST_M} m      "
          f"{'OK' if ok_len else 'MISS'}")
    print(f"combined yaw change {c.mean_yaw_change_deg:.0f} deg vs nearest "
          f"{n.mean_yaw_change_deg:.0f} deg (target less)  {'OK' if ok_yaw else 'MISS'}")
    return ok_cov and ok_len and ok_yaw and seeds >= 10


def bench_update(steps: int) -> bool:
    """A vehicle sweeps a 100 x 100 x 30 m map (0.5 m cells, 2.4 M cells) in lanes; after each
    scan: frontier update of the dirty region + clustering + medians + eq. (14.11)."""
    scn, _ = load_scenario("exploration_375")
    world_sec = scn.world.model_copy(
        update={
            "extent_x_m": [-50.0, 50.0],
            "extent_y_m": [-50.0, 50.0],
            "seabed": scn.world.seabed.model_copy(
                update={"depth_m": 26.0, "relief_m": 1.5, "outcrops": 12, "resolution_m": 0.25}
            ),
        }
    )
    big = scn.model_copy(update={"world": world_sec, "truth": scn.truth.model_copy(
        update={"cloud_resolution_m": 0.25})})
    t0 = time.perf_counter()
    world = build_world(big)
    spec = MappingSection().grid()
    st = SimSettings()
    sensor = TruthSensor(world, spec, st.range_m, st.n_rays)
    print(f"\n== frontier update + goal selection, map {spec.shape} = {spec.n_cells} cells "
          f"(world built in {time.perf_counter() - t0:.0f} s)")
    occ = OccupancyMap(spec, max_range_m=st.range_m)
    gf = Geofence((-48.0, -48.0, 14.0), (48.0, 48.0, 29.0))
    t0 = time.perf_counter()
    tracker = FrontierTracker(occ, gf)
    print(f"geofence initialisation (full evaluation, once per EXPLORE): "
          f"{1e3 * (time.perf_counter() - t0):.0f} ms")
    w = weights_for("combined")
    # lanes 10 m apart at 20 m depth
    lanes = []
    for i, y in enumerate(np.arange(-40.0, 41.0, 10.0)):
        xs = np.arange(-40.0, 40.01, st.scan_step_m)
        lanes.append(np.column_stack([xs if i % 2 == 0 else xs[::-1],
                                      np.full(xs.size, y), np.full(xs.size, 20.0)]))
    poses = np.vstack(lanes)[:steps]
    times, cpu, n_front, n_cand = [], [], [], []
    yaw = 0.0
    for k, p in enumerate(poses):
        res = occ.insert_cloud(sensor.scan(p), p)
        t1 = time.perf_counter()
        c1 = time.thread_time()
        tracker.update(res.changed_flat)
        cand = tracker.candidates()
        sel = select_goal(cand, p, yaw, w)
        dt = time.perf_counter() - t1
        cpu.append(1e3 * (time.thread_time() - c1))
        if k > 0:
            yaw = math.atan2(*(p - poses[k - 1])[1::-1])
        if k >= 2:  # first calls compile / warm the caches
            times.append(1e3 * dt)
            n_front.append(tracker.count())
            n_cand.append(cand.size)
        assert sel is not None
    t = np.asarray(times)
    c = np.asarray(cpu[2:])
    print(f"{t.size} map updates, frontier cells {min(n_front)}..{max(n_front)}, "
          f"candidates {min(n_cand)}..{max(n_cand)}")
    ok_cpu = bool(np.percentile(c, 95) <= TARGET_MS and c.max() <= TARGET_MS)
    ok_wall = bool(np.percentile(t, 95) <= TARGET_MS)
    print(f"per update, thread CPU time: median {np.median(c):.1f} ms, "
          f"p95 {np.percentile(c, 95):.1f} ms, max {c.max():.1f} ms  (target <= {TARGET_MS} ms)"
          f"  {'OK' if ok_cpu else 'MISS'}")
    print(f"per update, wall clock:      median {np.median(t):.1f} ms, "
          f"p95 {np.percentile(t, 95):.1f} ms, max {t.max():.1f} ms  "
          f"{'OK' if ok_wall else 'MISS'} (load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} CPUs: wall clock includes waiting for a CPU)")
    return ok_cpu


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--steps", type=int, default=600, help="map updates of the timing run")
    ap.add_argument("--skip-compare", action="store_true")
    ap.add_argument("--skip-update", action="store_true")
    a = ap.parse_args()
    ok = True
    if not a.skip_update:
        ok &= bench_update(a.steps)
    if not a.skip_compare:
        ok &= bench_compare(a.seeds)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())

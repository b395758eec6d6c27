"""Planning benchmark: validity-check throughput, BIT* convergence in the exploration field,
event-loop lag while planning (thread vs child process), OMPL ``Benchmark`` over planners and
spaces, Voronoi pruning, and the report figures.

Run: .venv/bin/python benchmarks/bench_planning.py [--runs N] [--figures docs/planning]
Targets (issue 6): BIT* first solution <= 50 ms and within 5 % of the best known cost
<= 500 ms; fast validity checks >= 1 M states/s batched; loop lag p99 <= 20 ms while planning;
Voronoi pruning on a ~150 m^2 map <= 1 s.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from usm_autonomy.config.loader import load_file
from usm_autonomy.config.schema import VehicleFile
from usm_autonomy.mapping import synthetic
from usm_autonomy.mapping.distance_field import DistanceField
from usm_autonomy.mapping.occupancy import GridSpec, OccupancyMap
from usm_autonomy.planning.ompl_planner import (
    PlannerSettings,
    PlanningWorld,
    _setup,
    plan,
    solve,
)
from usm_autonomy.planning.smoothing import CurvatureLimits, usm_curvature_limits
from usm_autonomy.planning.spaces import build_space
from usm_autonomy.planning.validity import BodyModel
from usm_autonomy.planning.worker import PlanJob, PlannerProcess, PlannerThread

REPO = Path(__file__).resolve().parents[1]


def known_map(w: synthetic.World) -> OccupancyMap:
    occ = OccupancyMap(GridSpec.from_bounds(w.lo_m, w.hi_m, 0.5))
    occ.set_occupied(w.points_m)
    occ.logodds[np.isnan(occ.logodds)] = occ.params.l_min
    return occ


def bench_validity(world: PlanningWorld) -> None:
    rng = np.random.default_rng(0)
    n = 1_000_000
    spec = world.field.spec
    c = rng.uniform(spec.lo_m, spec.hi_m, (n, 3))
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    world.checker.valid(c[:10], u[:10])
    t0 = time.perf_counter()
    ok = world.checker.valid(c, u)
    t = time.perf_counter() - t0
    m = 20_000
    t0 = time.perf_counter()
    world.exact.poses_collide(c[:m], u[:m])
    te = time.perf_counter() - t0
    print(
        f"validity: fast batched {n / t / 1e6:.1f} M states/s (target >= 1 M/s; "
        f"{ok.mean() * 100:.0f} % valid), exact FCL {m / te / 1e3:.0f} k states/s"
    )


def bench_bitstar(world: PlanningWorld, w: synthetic.World, runs: int, run_s: float) -> None:
    ps = build_space("r3", world.field.spec.lo_m, world.field.spec.hi_m)
    # anytime behaviour over the whole run: no early stop on stalls
    st = PlannerSettings(space="r3", time_budget_s=run_s, simplify=False, stall_s=1e3)
    hist = []
    for _ in range(runs):
        sol = solve(world, ps, w.start_m, w.goal_m, 0.0, 0.0, st, time.perf_counter() + run_s)
        hist.append(sol.history)
    # best known: long Informed RRT* runs and the BIT* runs themselves
    best = min(h[-1][1] for h in hist if h)
    for _ in range(2):
        sti = PlannerSettings(planner="informedrrtstar", space="r3", time_budget_s=4.0,
                              simplify=False, stall_s=1e3)
        sol = solve(world, ps, w.start_m, w.goal_m, 0.0, 0.0, sti, time.perf_counter() + 4.0)
        if sol.history:
            best = min(best, sol.history[-1][1])
    first = [h[0][0] for h in hist if h]
    within = []
    for h in hist:
        ts = [t for t, c in h if c <= 1.05 * best]
        within.append(ts[0] if ts else math.inf)
    reached = [t for t in within if math.isfinite(t)]
    print(
        f"BIT* R^3 exploration field ({runs} runs x {run_s:.1f} s, best known {best:.2f} m, "
        f"straight line {np.linalg.norm(w.goal_m - w.start_m):.2f} m):"
    )
    print(
        f"  first solution median {statistics.median(first) * 1e3:.1f} ms, max "
        f"{max(first) * 1e3:.1f} ms (target <= 50 ms); cost at first "
        f"{statistics.median(h[0][1] for h in hist if h) / best * 100 - 100:+.1f} %"
    )
    med = statistics.median(within) if within else math.inf
    print(
        f"  within 5 % of best: {len(reached)}/{runs} runs, median {med * 1e3:.0f} ms, max "
        f"{max(within) * 1e3:.0f} ms (target <= 500 ms); final cost median "
        f"{statistics.median(h[-1][1] for h in hist) / best * 100 - 100:+.2f} %"
    )


def _loop_lag(executor: object, field: DistanceField, job: PlanJob, n: int) -> tuple[float, ...]:
    async def main() -> tuple[float, ...]:
        lags: list[float] = []
        stop = False

        async def tick() -> None:
            while not stop:
                t = time.perf_counter()
                await asyncio.sleep(0.005)
                lags.append((time.perf_counter() - t - 0.005) * 1e3)

        await executor.plan(field, job)  # type: ignore[attr-defined]  # warm (process start)
        task = asyncio.create_task(tick())
        for _ in range(n):
            await executor.plan(field, job)  # type: ignore[attr-defined]
        stop = True
        await task
        a = np.asarray(lags)
        return float(np.percentile(a, 50)), float(np.percentile(a, 99)), float(a.max())

    return asyncio.run(main())


def bench_loop_lag(
    world: PlanningWorld, w: synthetic.World, body: BodyModel, limits: CurvatureLimits
) -> None:
    job = PlanJob(tuple(w.start_m), tuple(w.goal_m),
                  PlannerSettings(space="r3", time_budget_s=1.0, stall_s=1e3), limits, body,
                  world.n_observed)
    idle = asyncio.run(_idle_lag())
    print(f"loop lag idle (5 ms ticker, no planning): p50 {idle[0]:.2f} p99 {idle[1]:.2f} "
          f"max {idle[2]:.2f} ms")
    for name, ex in (("thread", PlannerThread()), ("process", PlannerProcess())):
        try:
            p50, p99, mx = _loop_lag(ex, world.field, job, 3)
        finally:
            ex.close()
        print(f"loop lag while planning BIT* (3 x 1 s) in a {name:7s}: p50 {p50:.2f} p99 "
              f"{p99:.2f} max {mx:.2f} ms (target p99 <= 20 ms)")


async def _idle_lag() -> tuple[float, float, float]:
    lags = []
    t_end = time.perf_counter() + 2.0
    while time.perf_counter() < t_end:
        t = time.perf_counter()
        await asyncio.sleep(0.005)
        lags.append((time.perf_counter() - t - 0.005) * 1e3)
    a = np.asarray(lags)
    return float(np.percentile(a, 50)), float(np.percentile(a, 99)), float(a.max())


def bench_ompl_benchmark(world: PlanningWorld, w: synthetic.World, runs: int) -> None:
    """ompl.tools.Benchmark: planners in R^3, BIT* in the three spaces (python checkers)."""
    from ompl import tools as ot

    configs = [("r3", p) for p in ("bitstar", "informedrrtstar", "rrtstar")]
    configs += [("dubins", "bitstar"), ("owen", "bitstar")]
    spec = world.field.spec
    print(f"ompl.tools.Benchmark on {w.name} ({runs} runs x 1 s each):")
    with tempfile.TemporaryDirectory() as tmp:
        for space, planner in configs:
            ps = build_space(space, spec.lo_m, spec.hi_m, 4.67, 0.35)
            st = PlannerSettings(planner=planner, space=space)
            pr = _setup(world, ps, w.start_m, w.goal_m, 0.0, 0.0, st)
            if planner == "bitstar":
                pr.planner.setStopOnSolnImprovement(False)  # one solve() per run here
            b = ot.Benchmark(pr.ss, f"{space}")
            b.addPlanner(pr.planner)
            req = ot.Request(1.0, 4096.0, runs, 0.05, False)
            req.simplify = False
            b.benchmark(req)
            b.saveResultsToFile(str(Path(tmp) / f"{space}_{planner}.log"))
            data = b.getRecordedExperimentData()
            rows = data.planners[0].runs if hasattr(data, "planners") else []
            costs, solved = [], 0
            for r in rows:
                d = r.to_dict() if hasattr(r, "to_dict") else dict(r)
                if int(d.get("solved BOOLEAN", 0)):
                    solved += 1
                    c = d.get("best cost REAL", d.get("best cost DOUBLE", math.nan))
                    costs.append(float(c))
            med = statistics.median(costs) if costs else math.nan
            print(f"  {space:6s} {planner:16s} solved {solved}/{runs}, best cost median "
                  f"{med:.2f}")


def bench_voronoi() -> None:
    from usm_autonomy.planning import voronoi as vo

    rng = np.random.default_rng(3)
    pts = np.concatenate([c + rng.normal(scale=0.35, size=(60, 3))
                          for c in rng.uniform([1, 1, 0.5], [14, 9, 3.5], (25, 3))])
    lab = vo.cluster_region_growing(pts, radius_m=0.6, min_points=5)
    hulls = vo.hulls_of(pts, lab)
    t0 = time.perf_counter()
    g = vo.build_voronoi(hulls, [0, 0, 0], [15, 10, 4])
    t_all = time.perf_counter() - t0
    # the LP formulation of eq. (14.4), per (vertex, hull) pair, on a sample
    sample = g.vertices[:40]
    t0 = time.perf_counter()
    for q in sample:
        for h in hulls:
            vo.in_hull_lp(q, h.points)
    t_lp = (time.perf_counter() - t0) / (sample.shape[0] * len(hulls))
    n_pairs = g.n_raw_vertices * len(hulls)
    print(
        f"Voronoi 15 x 10 m map (150 m^2), {len(hulls)} hulls, {g.n_raw_vertices} Voronoi "
        f"vertices / {g.n_raw_edges} edges -> {g.vertices.shape[0]} / {g.edges.shape[0]}: "
        f"pruning {g.prune_s * 1e3:.1f} ms (target <= 1 s; diagram + pruning {t_all * 1e3:.0f}"
        f" ms); LP per pair {t_lp * 1e3:.2f} ms -> {t_lp * n_pairs:.1f} s for all "
        f"{n_pairs} pairs (thesis: 3 +/- 0.2 min)"
    )


def figures(out: Path, vehicle: VehicleFile) -> None:
    """Figures 14.15 (BIT* in X_D + spline), 14.17 (mountain appears) and 14.13 (Voronoi)."""
    from usm_autonomy.planning.figures import PathLayer, plot_views
    from usm_autonomy.planning.monitor import PathMonitor
    from usm_autonomy.planning.voronoi import plan_voronoi

    body = BodyModel.usm(vehicle)
    limits = usm_curvature_limits(vehicle)
    w = synthetic.exploration_field()
    world = PlanningWorld.from_map(known_map(w), body)
    r = plan(world, w.start_m, w.goal_m, PlannerSettings(space="dubins", time_budget_s=3.0),
             limits, 0.0, math.pi / 2)
    plot_views(out / "fig14_15_bitstar_dubins.png", w.points_m,
               [PathLayer("BIT* in X_D (eq. 14.9)", r.raw_m, "tab:red", "-", 1.2),
                PathLayer("natural cubic spline", r.smooth_m, "tab:blue", "--", 1.6)],
               [("start", w.start_m, "g", "o"), ("goal", w.goal_m, "m", "*")],
               title=f"BIT* 3D Dubins: {r.length_m:.1f} m, min clearance "
                     f"{r.min_clearance_m:.2f} m, kappa_max {r.feasibility.kappa_max_per_m:.3f}"
                     f" <= {limits.k_min_per_m:.3f} 1/m")
    flat = synthetic.mountain_world(False)
    occ = known_map(flat)
    field = DistanceField.from_map(occ)
    wd = PlanningWorld(field, body, occ.spec.n_cells)
    first = plan(wd, flat.start_m, flat.goal_m, PlannerSettings(space="dubins"), limits, 0, 0)
    mon = PathMonitor(first.smooth_m)
    robot = first.smooth_m[60]
    mon.update_progress(robot)
    res = occ.set_occupied(synthetic.mountain((30.0, 15.0), 14.0, 4.0, 18.0, 0.25))
    field.update(occ, res.changed_flat)
    wd.invalidate()
    rep = mon.check(wd.checker, wd.exact)
    second = plan(wd, robot, flat.goal_m,
                  PlannerSettings(space="dubins", objective="clearance", time_budget_s=2.0),
                  limits, 0, 0)
    marks = [("robot (last valid state)", robot, "y", "s"), ("goal", flat.goal_m, "m", "*")]
    if rep.point_m is not None:
        marks.append(("collision", rep.point_m, "r", "o"))
    plot_views(out / "fig14_17_mountain_replan.png", occ.occupied_centres(),
               [PathLayer("original path", first.smooth_m, "tab:blue"),
                PathLayer("replanned (clearance objective)", second.smooth_m, "tab:red")],
               marks, title=f"mountain appears: {rep.describe()}; replanned min clearance "
                            f"{second.min_clearance_m:.2f} m")
    b = synthetic.box_world()
    occ_b = known_map(b)
    wb = PlanningWorld.from_map(occ_b, body)
    vp = plan_voronoi(occ_b.occupied_centres(), occ_b.spec.lo_m, occ_b.spec.hi_m, b.start_m,
                      b.goal_m, k=10,
                      path_ok=lambda p: wb.exact.check_path(p, 0.1).valid,
                      segment_ok=lambda a, c: wb.exact.check_path(np.stack([a, c]), 0.1).valid)
    plot_views(out / "fig14_13_voronoi.png", b.points_m,
               [PathLayer("Voronoi shortest path", vp.chosen, "tab:red")],
               [("start", b.start_m, "g", "o"), ("goal", b.goal_m, "m", "*")],
               title=f"generalized Voronoi roadmap: {vp.graph.vertices.shape[0]} vertices, "
                     f"{vp.graph.edges.shape[0]} edges", edges=(vp.graph.vertices, vp.graph.edges))
    print(f"figures written to {out}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--run-s", type=float, default=1.0)
    ap.add_argument("--figures", default=None, help="directory for the report figures")
    ap.add_argument("--skip-ompl-benchmark", action="store_true")
    args = ap.parse_args()
    vehicle = load_file(REPO / "configs" / "vehicle" / "usm_10link.toml", VehicleFile)
    body = BodyModel.usm(vehicle)
    limits = usm_curvature_limits(vehicle)
    w = synthetic.exploration_field()
    t0 = time.perf_counter()
    world = PlanningWorld.from_map(known_map(w), body)
    print(f"exploration field 100 x 100 x 30 m at 0.5 m, map + EDT {time.perf_counter() - t0:.2f}"
          f" s; body {body.kind} r {body.radius_m:.2f} m, l {body.length_m:.2f} m")
    bench_validity(world)
    bench_bitstar(world, w, args.runs, args.run_s)
    bench_loop_lag(world, w, body, limits)
    if not args.skip_ompl_benchmark:
        bench_ompl_benchmark(world, w, 3)
    bench_voronoi()
    if args.figures:
        out = Path(args.figures)
        out.mkdir(parents=True, exist_ok=True)
        figures(out, vehicle)


if __name__ == "__main__":
    main()
    # OMPL's nanobind wheel reports objects still alive at interpreter teardown as "leaks"
    # (planning-libraries.md section 1.5); they are not, so leave without the teardown
    import gc
    import os
    import sys

    gc.collect()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)

"""Mission-leg planning benchmark: every leg of the pipe-inspection mission planned offline on the
true pipe_field world, for several OMPL seeds, with the daemon's planner settings.

The map is what perfect perception builds once everything has been seen: every surface sample
of the simulator's world is an occupied cell of the daemon's grid (mapping defaults, 0.5 m);
unknown space counts as free as in the daemon. The legs are the mission's
(``inspection_legs(prior_from_scenario(scn), ...)`` with the mission file's altitudes), each
starting where the previous leg's path ended, the first one at the scenario's start pose. Each
leg is planned as the planning node does (``PlanningSection.settings``: BIT* in the 3D Dubins
space, ``time_budget_s`` from configs/daemon.toml, start/goal moved out of the safety margin
by at most ``planning.adjust_max_m``).

Per leg and seed it records success, planning time, and the feasibility of the result checked
independently of the planner: collision-free under the exact FCL check and against the true
world's clearance (the sim's distance to the solids vs the vehicle radius), curvature and
torsion within the USM's limits (definition 12.1), and C2 continuity of the spline (jumps of
position, tangent and curvature across the knots).

One OMPL seed per process (OMPL's RNG is seeded once per process), ``--jobs`` processes at a
time. ``--loop-lag`` also plans the legs through a ``PlannerProcess`` child (as the planning node)
while a 5 ms ticker measures this process's event-loop lag.

Run: .venv/bin/python benchmarks/bench_mission_legs.py [--seeds 10] [--jobs 2] [--loop-lag]
Target (issue 6 / mission robustness): every leg plans within the budget for >= 9/10 seeds.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import statistics
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class LegRecord:
    seed: int
    leg: int
    name: str
    ok: bool
    reason: str
    time_s: float
    length_m: float
    exact_free: bool
    true_clearance_m: float
    feasible: bool
    c2_jump: float
    attempts: str
    adjusted_m: float


def _setup(budget_s: float | None) -> dict[str, Any]:
    from usm_autonomy.config.loader import load_config
    from usm_autonomy.mapping.config import MappingSection
    from usm_autonomy.mapping.occupancy import OccupancyMap
    from usm_autonomy.mission.pipe_inspection import inspection_legs, prior_from_scenario
    from usm_autonomy.planning.config import PlanningSection
    from usm_autonomy.planning.ompl_planner import PlanningWorld
    from usm_autonomy.planning.smoothing import usm_curvature_limits
    from usm_autonomy.planning.validity import BodyModel
    from usm_autonomy.sim.scenarios import load_scenario
    from usm_autonomy.sim.world import build_world

    cfg = load_config(ROOT / "configs" / "daemon.toml")
    mapping = cfg.daemon.mapping if getattr(cfg.daemon, "mapping", None) else MappingSection()
    planning = cfg.daemon.planning if getattr(cfg.daemon, "planning", None) else PlanningSection()
    if budget_s is not None:
        planning = planning.model_copy(update={"time_budget_s": budget_s})
    scn, _ = load_scenario(cfg.mission.scenario)
    world = build_world(scn)
    occ = OccupancyMap(mapping.grid(), mapping.log_odds(), mapping.max_range_m)
    occ.set_occupied(world.samples)
    body = BodyModel.usm(cfg.vehicle, planning.body)
    pw = PlanningWorld.from_map(occ, body, mapping.distance_cap_m, mapping.unknown_is_occupied)
    legs = inspection_legs(
        prior_from_scenario(scn), cfg.mission.transit_altitude_m, cfg.mission.pipe_altitude_m
    )
    return {
        "world": world,
        "pw": pw,
        "legs": legs,
        "settings": planning.settings("length"),
        "limits": usm_curvature_limits(cfg.vehicle),
        "body": body,
        "start": np.asarray(scn.usm.start_m, dtype=float),
        "start_yaw": math.radians(scn.usm.start_yaw_deg),
        "vehicle_radius_m": float(cfg.vehicle.radius_m),
    }


def c2_jump(spline: Any) -> float:
    """Largest jump of the unit tangent or of the curvature vector (1/m) across the spline's
    interior knots, evaluated 1 mm either side: O(1e-3) for a C2 curve, O(kappa) at a C1
    joint."""
    from usm_autonomy.control.path import SplinePath

    assert isinstance(spline, SplinePath)
    wp = spline.waypoints
    seg = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    s_knots = np.cumsum(seg)[:-1]
    worst = 0.0
    eps = 1e-3
    for s in s_knots[: min(len(s_knots), 400)]:
        a = spline.evaluate(float(s) - eps)
        b = spline.evaluate(float(s) + eps)
        dt = float(np.linalg.norm(a.tangent - b.tangent))
        dk = float(np.linalg.norm(a.curvature_vector - b.curvature_vector))
        worst = max(worst, dt, dk)
    return worst


def run_seed(seed: int, budget_s: float | None) -> list[LegRecord]:
    """All legs for one OMPL seed (call in a fresh process)."""
    from usm_autonomy.planning.ompl_planner import PlanningError, plan, seed_ompl
    from usm_autonomy.planning.smoothing import feasibility, spline_through

    seed_ompl(seed)
    env = _setup(budget_s)
    pw, world = env["pw"], env["world"]
    st = env["settings"]
    pos = env["start"]
    yaw = env["start_yaw"]
    out: list[LegRecord] = []
    for i, leg in enumerate(env["legs"]):
        t0 = time.perf_counter()
        try:
            goal_yaw = float(getattr(leg, "yaw_rad", math.nan))  # the runner's Goal.yaw_rad
            res = plan(pw, pos, leg.goal_ned, st, env["limits"], yaw, goal_yaw)
        except PlanningError as exc:
            dt = time.perf_counter() - t0
            out.append(LegRecord(seed, i, leg.name, False, f"{exc.code}: {exc}", dt, math.nan,
                                 False, math.nan, False, math.nan, "", math.nan))
            continue
        dt = time.perf_counter() - t0
        pts = res.smooth_m
        exact = bool(pw.exact.check_path(pts, 0.05).valid) if res.ok else False
        true_c = float(np.min(world.clearance(pts))) if pts.shape[0] else math.nan
        spline = spline_through(res.knots_m)
        rep = feasibility(spline, env["limits"], 0.05)
        jump = c2_jump(spline)
        adj = float(np.linalg.norm(pts[-1] - leg.goal_ned)) if pts.shape[0] else math.nan
        ok = bool(res.ok and exact and rep.feasible and dt <= st.time_budget_s + 0.05)
        reason = res.reason or ("over budget" if dt > st.time_budget_s + 0.05 else "")
        out.append(LegRecord(seed, i, leg.name, ok, reason, dt, res.length_m, exact, true_c,
                             rep.feasible, jump, " | ".join(res.attempts), adj))
        if pts.shape[0] >= 2:
            pos = pts[-1].copy()
            d = pts[-1] - pts[-2]
            yaw = math.atan2(d[1], d[0])
    return out


def _worker(args: tuple[int, float | None]) -> list[LegRecord]:
    return run_seed(*args)


def loop_lag(budget_s: float | None) -> None:
    """Event-loop lag of this process (a 5 ms ticker, as ``bench_planning``) while the
    mission's legs are planned one after the other in a ``PlannerProcess`` child, the way the
    planning node does it; the idle floor first."""
    import asyncio

    from usm_autonomy.planning.worker import PlanJob, PlannerProcess

    env = _setup(budget_s)
    pw = env["pw"]

    async def ticker(lags: list[float], stop: asyncio.Event) -> None:
        while not stop.is_set():
            t = time.perf_counter()
            await asyncio.sleep(0.005)
            lags.append((time.perf_counter() - t - 0.005) * 1e3)

    async def main() -> tuple[list[float], list[float], int, float]:
        idle: list[float] = []
        stop = asyncio.Event()
        task = asyncio.create_task(ticker(idle, stop))
        await asyncio.sleep(2.0)
        stop.set()
        await task
        ex = PlannerProcess()
        busy: list[float] = []
        n_ok = 0
        t_plan = 0.0
        try:
            pos, yaw = env["start"], env["start_yaw"]
            first = env["legs"][0]
            warm = PlanJob(tuple(pos), tuple(first.goal_ned), env["settings"], env["limits"],
                           env["body"], pw.n_observed, yaw)
            await ex.plan(pw.field, warm)  # child start-up and kernel loading, not measured
            stop = asyncio.Event()
            task = asyncio.create_task(ticker(busy, stop))
            for leg in env["legs"]:
                job = PlanJob(tuple(float(v) for v in pos), tuple(float(v) for v in leg.goal_ned),
                              env["settings"], env["limits"], env["body"], pw.n_observed, yaw,
                              float(getattr(leg, "yaw_rad", math.nan)))
                t0 = time.perf_counter()
                res = await ex.plan(pw.field, job)
                t_plan += time.perf_counter() - t0
                n_ok += bool(res.ok)
                if res.ok:
                    pos = res.smooth_m[-1]
                    d = res.smooth_m[-1] - res.smooth_m[-2]
                    yaw = math.atan2(d[1], d[0])
            stop.set()
            await task
        finally:
            ex.close()
        return idle, busy, n_ok, t_plan

    idle, busy, n_ok, t_plan = asyncio.run(main())
    a, b = np.asarray(idle), np.asarray(busy)
    print(f"loop lag idle (5 ms ticker): p50 {np.percentile(a, 50):.2f} p99 "
          f"{np.percentile(a, 99):.2f} max {a.max():.2f} ms")
    print(f"loop lag while planning the {len(env['legs'])} legs in a child process "
          f"({n_ok} ok, {t_plan:.1f} s planning): p50 {np.percentile(b, 50):.2f} p99 "
          f"{np.percentile(b, 99):.2f} max {b.max():.2f} ms (target p99 <= 20 ms)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--budget", type=float, default=None, help="override time_budget_s")
    ap.add_argument("--verbose", action="store_true", help="one line per leg and seed")
    ap.add_argument("--loop-lag", action="store_true",
                    help="also measure the event-loop lag while the legs plan in a child process")
    args = ap.parse_args()
    if args.loop_lag:
        loop_lag(args.budget)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    t0 = time.perf_counter()
    ctx = mp.get_context("spawn")
    with ctx.Pool(args.jobs, maxtasksperchild=1) as pool:
        runs = pool.map(_worker, [(s, args.budget) for s in seeds], chunksize=1)
    recs = [r for run in runs for r in run]
    budget = args.budget
    if budget is None:
        from usm_autonomy.config.loader import load_config

        budget = load_config(ROOT / "configs" / "daemon.toml").daemon.planning.time_budget_s
    if args.verbose:
        for r in recs:
            print(f"seed {r.seed:2d} leg {r.leg:2d} {r.name:16s} {'ok  ' if r.ok else 'FAIL'} "
                  f"{r.time_s:5.2f} s {r.length_m:6.1f} m exact={r.exact_free} "
                  f"clear={r.true_clearance_m:.2f} feas={r.feasible} c2={r.c2_jump:.1e} "
                  f"goal_off={r.adjusted_m:.2f} m {r.reason} [{r.attempts}]")
    n_legs = max(r.leg for r in recs) + 1
    print(f"pipe_field mission legs, {len(seeds)} seeds, budget {budget:.1f} s "
          f"({time.perf_counter() - t0:.0f} s wall)")
    for k in range(n_legs):
        rs = [r for r in recs if r.leg == k]
        times = [r.time_s for r in rs]
        n_ok = sum(r.ok for r in rs)
        clear = [r.true_clearance_m for r in rs if r.ok]
        print(f"  leg {k + 1:2d} {rs[0].name:16s} ok {n_ok:2d}/{len(rs)}  time median "
              f"{statistics.median(times):4.2f} s max {max(times):4.2f} s  length median "
              f"{statistics.median([r.length_m for r in rs if r.ok] or [math.nan]):5.1f} m  "
              f"min true clearance {min(clear) if clear else math.nan:4.2f} m")
        for r in rs:
            if not r.ok:
                print(f"      seed {r.seed}: {r.reason} [{r.attempts}]")
    full = [s for s in seeds if all(r.ok for r in recs if r.seed == s)]
    legs_ok = sum(r.ok for r in recs)
    exact_ok = all(r.exact_free for r in recs if r.ok)
    c2 = max((r.c2_jump for r in recs if r.ok), default=math.nan)
    print(f"seeds with every leg planned within the budget: {len(full)}/{len(seeds)} "
          f"(target >= {math.ceil(0.9 * len(seeds))}/{len(seeds)})")
    print(f"legs planned: {legs_ok}/{len(recs)}; all successful paths exact-collision-free: "
          f"{exact_ok}; curvature-feasible: {all(r.feasible for r in recs if r.ok)}; "
          f"largest C2 jump {c2:.1e}")


if __name__ == "__main__":
    main()

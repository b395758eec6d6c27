"""Benchmark: the section 16.1.1 mission without prior pipe knowledge over scenario seeds.

Runs the full daemon (simulator, mapping, planning, control, the pipe observer and the
pipe-following mission) on a copy of ``configs/`` with the scenario's seed changed, the
simulated clock as fast as possible (``clock.sim_rate = 0``) and, in the default
``truth_cloud`` perfect-perception mode, image rendering off (``node.render = false``: the
observer needs only the labelled truth cloud and the camera pose). Prints per seed whether the
mission succeeded (pipe followed past the hidden section to the second structure, back at the
dock) and the mean cross-track distance to the true pipe axis while inspecting.

    .venv/bin/python benchmarks/bench_inspection.py [--seeds 10] [--first-seed 16]
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from usm_autonomy.config.loader import Config, load_config
from usm_autonomy.core.logsetup import configure_logging
from usm_autonomy.core.node import Node, NodeContext
from usm_autonomy.inspection.config import PipeFollowParams
from usm_autonomy.inspection.mission import PipeFollowMission
from usm_autonomy.mission import daemon as daemon_mod
from usm_autonomy.mission.pipe_inspection import follow_mission_nodes, prior_from_scenario

ROOT = Path(__file__).resolve().parents[1]


def prepare(tmp: Path, seed: int, render: bool, hidden: str | None = None,
            sim_rate: float = 0.0) -> Path:
    # rendering (the frame-based observers): quarter resolution, and the simulator waits for
    # each frame (lockstep) so that no frame is dropped however fast the clock runs
    """A copy of configs/ with the scenario seed set, sim_rate 0, rendering on/off and,
    optionally, the pipe's hidden section replaced (``"S0,S1"`` arc lengths in m)."""
    shutil.copytree(ROOT / "configs", tmp / "configs")
    d = tmp / "configs" / "daemon.toml"
    dtxt = re.sub(r"(?m)^sim_rate = .*$", f"sim_rate = {sim_rate}", d.read_text())
    if render:  # building the renderer's scene takes longer than the default boot step
        dtxt = re.sub(r"(?m)^step_timeout_s = .*$", "step_timeout_s = 120.0", dtxt)
    d.write_text(dtxt)
    s = tmp / "configs" / "scenarios" / "pipe_field.toml"
    txt = re.sub(r"(?m)^seed = .*$", f"seed = {seed}", s.read_text())
    txt = txt.replace("[node]\n", f"[node]\nrender = {'true' if render else 'false'}\n")
    if render:
        txt = re.sub(r"(?m)^lockstep = .*$", "lockstep = true", txt)
        txt = txt.replace("[camera]\n", "[camera]\npreset = \"quarter\"\n")
    if hidden:
        txt = re.sub(r"(?m)^hidden_m = .*$", f"hidden_m = [[{hidden}]]", txt)
    s.write_text(txt)
    return d


def run_seed(seed: int, params: PipeFollowParams, render: bool, max_s: float,
             hidden: str | None = None, sim_rate: float = 0.0) -> dict[str, float]:
    made: list[PipeFollowMission] = []

    def factory(cfg: Config, ctx: NodeContext) -> list[Node]:
        from usm_autonomy.sim.scenarios import load_scenario

        scn, _ = load_scenario(cfg.path.parent / "scenarios" / "pipe_field.toml")
        nodes = follow_mission_nodes(cfg, ctx, params, prior_from_scenario(scn))
        made.extend(n for n in nodes if isinstance(n, PipeFollowMission))
        return nodes

    with tempfile.TemporaryDirectory() as t:
        cfg = load_config(prepare(Path(t), seed, render, hidden, sim_rate))
        daemon_mod.NODE_FACTORIES["mission"] = factory
        try:
            t0 = time.perf_counter()
            summary = asyncio.run(daemon_mod.Daemon(cfg).run(max_s))
            wall = time.perf_counter() - t0
        finally:
            daemon_mod.NODE_FACTORIES.pop("mission", None)
    s = made[0].summary
    return {"seed": seed, "success": float(s.success), "xtrack": s.cross_track_mean_m,
            "xtrack_max": s.cross_track_max_m, "xtrack_med": s.cross_track_median_m,
            "goal_xt": s.goal_cross_track_mean_m, "searches": s.searches, "legs": s.legs,
            "end": s.end_phase, "wall_s": wall, "dist": s.distance_m,
            "dock_err": s.dock_error_m, "reason": summary.reason}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=16)
    ap.add_argument("--max-sim-s", type=float, default=1500.0)
    ap.add_argument("--log-level", default="warning")
    ap.add_argument("--step-m", type=float, default=PipeFollowParams().step_m,
                    help="goal distance ahead along the axis")
    ap.add_argument("--standoff-m", type=float, default=PipeFollowParams().standoff_m,
                    help="goal height above the pipe axis")
    ap.add_argument("--seed-list", default=None, help="comma-separated seeds (overrides "
                    "--seeds/--first-seed)")
    ap.add_argument("--sim-rate", type=float, default=0.0,
                    help="clock.sim_rate (0 = as fast as possible; the frame-based observers "
                    "need a finite rate: the clock does not wait for the renderer)")
    ap.add_argument("--observer", default="truth_cloud",
                    choices=["truth_cloud", "truth_frame", "detector"],
                    help="pipe observer; the frame-based ones render images (slower)")
    ap.add_argument("--hidden-m", default=None, metavar="S0,S1",
                    help="replace the hidden section (arc lengths along the pipe, m)")
    args = ap.parse_args()
    configure_logging(args.log_level, "plain")
    logging.getLogger("usm_autonomy").setLevel(args.log_level.upper())
    params = PipeFollowParams(step_m=args.step_m, standoff_m=args.standoff_m,
                              observer_source=args.observer)
    render = args.observer != "truth_cloud"
    rows = []
    seeds = ([int(x) for x in args.seed_list.split(",")] if args.seed_list
             else range(args.first_seed, args.first_seed + args.seeds))
    for seed in seeds:
        r = run_seed(seed, params, render=render, max_s=args.max_sim_s, hidden=args.hidden_m,
                     sim_rate=args.sim_rate)
        rows.append(r)
        print(f"seed {seed}: {'OK  ' if r['success'] else 'FAIL'} end {r['end']:<6} "
              f"cross-track mean {r['xtrack']:.2f} m median {r['xtrack_med']:.2f} m max "
              f"{r['xtrack_max']:.2f} m, goals {r['goal_xt']:.2f} m off the axis, "
              f"{r['searches']} searches, {r['legs']} legs, {r['dist']:.0f} m, dock error "
              f"{r['dock_err']:.1f} m, {r['wall_s']:.0f} s wall ({r['reason']})", flush=True)
    ok = sum(int(r["success"]) for r in rows)
    xt = [r["xtrack"] for r in rows if np.isfinite(r["xtrack"])]
    med = [r["xtrack_med"] for r in rows if np.isfinite(r["xtrack_med"])]
    gx = [r["goal_xt"] for r in rows if np.isfinite(r["goal_xt"])]
    print(f"\nmission success: {ok}/{len(rows)} seeds (target >= 9/10 with the hidden section)")
    if xt:
        print(f"mean cross-track distance to the true pipe axis while inspecting: "
              f"{np.mean(xt):.2f} m (per-seed means {min(xt):.2f}..{max(xt):.2f} m, median of "
              f"per-seed medians {np.median(med):.2f} m)")
    if gx:
        print(f"mean cross-track distance of the following goals: {np.mean(gx):.2f} m")
    hid = args.hidden_m or "the scenario's 14.8,18.4"
    print(f"hidden section (arc length, m): {hid}")
    print(f"mode: localisation oracle, pipe observer {args.observer}, rendering "
          f"{'on (quarter, lockstep)' if render else 'off'}, clock.sim_rate {args.sim_rate:g} "
          "(0 = as fast as possible)")
    return 0 if ok >= 0.9 * len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())

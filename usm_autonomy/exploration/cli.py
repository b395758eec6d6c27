"""``usm-autonomy explore compare``: the strategy comparison of section 14.5.3 (table 14.1,
figures 14.18 and 14.19) in the fast exploration simulation."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from usm_autonomy.config.loader import ConfigError

__all__ = ["register", "cmd_compare"]


def cmd_compare(args: argparse.Namespace) -> int:
    from usm_autonomy.exploration.compare import (
        compare,
        format_table,
        plot_coverage,
        plot_paths,
        summarise,
    )
    from usm_autonomy.exploration.selection import STRATEGIES
    from usm_autonomy.exploration.sim import RunResult, SimSettings
    from usm_autonomy.sim.scenarios import load_scenario

    if args.seeds < 1:
        print(f"error: --seeds must be >= 1, got {args.seeds}", file=sys.stderr)
        return 2
    strategies = args.strategies.split(",") if args.strategies else list(STRATEGIES)
    bad = [s for s in strategies if s not in STRATEGIES]
    if bad:
        print(f"error: unknown strategy {bad[0]!r}; known: {', '.join(STRATEGIES)}",
              file=sys.stderr)
        return 2
    try:
        scn, _ = load_scenario(args.scenario)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        settings = SimSettings(max_path_m=args.max_path, n_rays=args.rays)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()

    def progress(r: RunResult) -> None:
        if not args.quiet:
            print(
                f"seed {r.seed:2d} {r.strategy:16s} {r.path_length_m:7.1f} m "
                f"coverage {100 * r.final_coverage:5.1f} % "
                f"yaw {math.degrees(r.yaw_change_rad):6.0f} deg"
                f" goals {r.n_goals:3d}{'' if r.complete else ' (path cap)'}",
                flush=True,
            )

    results, fields = compare(scn, args.seeds, strategies, settings, progress)
    stats = summarise(results)
    print(f"\nscenario {scn.name}, {args.seeds} seed(s), planner: grid (straight line / A*), "
          f"{time.perf_counter() - t0:.1f} s")
    print(format_table(stats))
    out = Path(args.out)
    cov = plot_coverage(results, out / f"{scn.name}_coverage.png")
    paths = plot_paths(results, fields, out / f"{scn.name}_paths.png")
    print(f"figures: {cov} {paths}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser("explore", help="autonomous exploration tools (section 14.4)")
    sub = p.add_subparsers(dest="explore_cmd", required=True)
    c = sub.add_parser(
        "compare", help="compare the nearest / information-gain / combined strategies"
    )
    c.add_argument("--scenario", default="exploration_375", help="scenario name or file")
    c.add_argument("--seeds", type=int, default=10, help="number of seeded fields")
    c.add_argument("--strategies", default="", help="comma-separated subset (default: all)")
    c.add_argument("--out", default="exploration_report", help="folder for the PNG figures")
    c.add_argument("--max-path", type=float, default=400.0, help="path cap per run [m]")
    c.add_argument("--rays", type=int, default=4000, help="free-space rays per scan")
    c.add_argument("--quiet", action="store_true", help="no line per run")
    c.set_defaults(func=cmd_compare)

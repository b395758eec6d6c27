"""``usm-autonomy plan``: plan a path in a world and report it (figures 14.15-14.17).

The world is a built-in synthetic world (``--scenario exploration_field|mountain|boxes``), a
simulator scenario name (``--scenario NAME`` when ``usm_autonomy.sim`` provides it), a point
cloud file (``--cloud FILE.npy|.npz|.ply``, treated as a fully known map) or a saved occupancy
map (``--map FILE.npz``). Prints length, minimum clearance, planning time and feasibility and
writes a PNG with top and side views. Exit codes: 0 feasible path, 1 a path that failed the
feasibility or collision checks, 2 bad input or no path (the reason on stderr).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["register", "handle_plan", "build_world_map", "parse_vec3"]

DEFAULT_VEHICLE = Path(__file__).resolve().parents[2] / "configs" / "vehicle" / "usm_10link.toml"


def parse_vec3(text: str) -> np.ndarray:
    """'x,y,z' -> array; raises ValueError with the offending text."""
    parts = [p for p in text.replace(" ", "").split(",") if p]
    if len(parts) != 3:
        raise ValueError(f"expected x,y,z, got {text!r}")
    try:
        v = np.array([float(p) for p in parts])
    except ValueError:
        raise ValueError(f"expected three numbers x,y,z, got {text!r}") from None
    return v


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser("plan", help="plan a path in a world, print metrics, write a PNG")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--scenario", help="built-in world or simulator scenario name")
    src.add_argument("--cloud", help="point cloud of the world (.npy, .npz, .ply)")
    src.add_argument("--map", help="occupancy map saved with mapping.io.save_map (.npz)")
    p.add_argument("--start", help="start x,y,z in NED metres (default: the world's)")
    p.add_argument("--goal", help="goal x,y,z in NED metres (default: the world's)")
    p.add_argument("--start-yaw", type=float, default=math.nan, help="start heading [deg]")
    p.add_argument("--goal-yaw", type=float, default=math.nan, help="goal heading [deg]")
    p.add_argument("--method", choices=("sampling", "voronoi"), default="sampling")
    p.add_argument(
        "--planner", choices=("bitstar", "informedrrtstar", "rrtstar"), default="bitstar"
    )
    p.add_argument("--space", choices=("r3", "dubins", "owen"), default="dubins")
    p.add_argument("--objective", choices=("length", "clearance"), default="length")
    p.add_argument("--time", type=float, default=1.0, help="planning budget [s]")
    p.add_argument("--resolution", type=float, default=0.5, help="voxel size [m]")
    p.add_argument("--vehicle", default=str(DEFAULT_VEHICLE), help="vehicle TOML file")
    p.add_argument("--seed", type=int, default=None, help="OMPL random seed")
    p.add_argument("--png", default=None, help="output PNG (default: plan_<world>.png)")
    p.set_defaults(func=handle_plan)


def _sim_world(name: str, resolution: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        from usm_autonomy.sim.scenarios import load_scenario
        from usm_autonomy.sim.world import build_world
    except ImportError:
        raise ValueError(f"unknown world {name!r} and no simulator scenarios available") from None
    scn, _ = load_scenario(name)
    w = build_world(scn)
    pts = np.asarray(w.samples, dtype=np.float64)
    if pts.shape[0] == 0:
        raise ValueError(f"scenario {name!r} has no surface samples")
    lo = pts.min(axis=0) - 1.0
    hi = pts.max(axis=0) + 1.0
    lo[2] = min(lo[2], 0.0)
    return pts, lo, hi


def build_world_map(
    args: argparse.Namespace,
) -> tuple[Any, np.ndarray, np.ndarray | None, np.ndarray | None, str]:
    """(OccupancyMap, occupied points, default start, default goal, world name)."""
    from usm_autonomy.mapping import synthetic
    from usm_autonomy.mapping.io import load_map, load_point_cloud
    from usm_autonomy.mapping.occupancy import GridSpec, OccupancyMap

    start = goal = None
    if args.map:
        occ = load_map(args.map)
        return occ, occ.occupied_centres(), None, None, Path(args.map).stem
    if args.scenario:
        if args.scenario in synthetic.WORLDS:
            w = synthetic.make_world(args.scenario)
            pts, lo, hi, start, goal = w.points_m, w.lo_m, w.hi_m, w.start_m, w.goal_m
        else:
            pts, lo, hi = _sim_world(args.scenario, args.resolution)
        name = args.scenario
    else:
        pts = load_point_cloud(args.cloud)
        if pts.shape[0] == 0:
            raise ValueError(f"{args.cloud}: the point cloud is empty")
        lo = pts.min(axis=0) - 2.0
        hi = pts.max(axis=0) + 2.0
        name = Path(args.cloud).stem
    occ = OccupancyMap(GridSpec.from_bounds(lo, hi, args.resolution))
    occ.set_occupied(pts)
    occ.logodds[np.isnan(occ.logodds)] = occ.params.l_min  # a known map: the rest is free
    return occ, pts, start, goal, name


def _fail(msg: str) -> int:
    print(f"plan: {msg}", file=sys.stderr)
    return 2


def handle_plan(args: argparse.Namespace) -> int:
    from usm_autonomy.config.loader import ConfigError, load_file
    from usm_autonomy.config.schema import VehicleFile
    from usm_autonomy.mapping.occupancy import MapError
    from usm_autonomy.planning.figures import PathLayer, plot_views
    from usm_autonomy.planning.ompl_planner import (
        PlannerSettings,
        PlanningError,
        PlanningWorld,
        plan,
        seed_ompl,
    )
    from usm_autonomy.planning.smoothing import (
        SmoothingError,
        feasibility,
        shortcut,
        spline_through,
        usm_curvature_limits,
    )
    from usm_autonomy.planning.validity import BodyModel

    try:
        vehicle = load_file(Path(args.vehicle), VehicleFile)
    except ConfigError as exc:
        return _fail(f"invalid vehicle file:\n{exc}")
    try:
        occ, pts, d_start, d_goal, name = build_world_map(args)
        start = parse_vec3(args.start) if args.start else d_start
        goal = parse_vec3(args.goal) if args.goal else d_goal
    except (MapError, ValueError, ConfigError, OSError) as exc:
        return _fail(str(exc))
    if start is None or goal is None:
        return _fail("--start and --goal are needed for this world")
    if args.seed is not None:
        seed_ompl(args.seed)
    limits = usm_curvature_limits(vehicle)
    body = BodyModel.usm(vehicle)
    world = PlanningWorld.from_map(occ, body)
    t0 = time.perf_counter()
    png = Path(args.png) if args.png else Path(f"plan_{name}.png")
    layers: list[PathLayer] = []
    edges = None
    if args.method == "voronoi":
        from usm_autonomy.planning.voronoi import VoronoiError, plan_voronoi

        try:
            vp = plan_voronoi(
                occ.occupied_centres(),
                occ.spec.lo_m,
                occ.spec.hi_m,
                start,
                goal,
                k=10,
                path_ok=lambda p: world.exact.check_path(p, 0.1).valid,
                segment_ok=lambda a, b: world.exact.check_path(np.stack([a, b]), 0.1).valid,
            )
            simp = shortcut(
                vp.chosen, lambda a, b: world.exact.check_path(np.stack([a, b]), 0.1).valid
            )
            spline = spline_through(simp)
        except (VoronoiError, SmoothingError) as exc:
            return _fail(str(exc))
        _, rows = spline.sample(0.1)
        smooth = rows[:, 0].copy()
        rep = feasibility(spline, limits)
        free = world.exact.check_path(smooth).valid
        c_min, _ = world.checker.path_clearance(smooth)
        ok = free and rep.feasible
        print(
            f"world {name}: Voronoi planner, {vp.graph.vertices.shape[0]} vertices, "
            f"{vp.graph.edges.shape[0]} edges after pruning ({vp.graph.prune_s * 1e3:.1f} ms)"
        )
        length = spline.length_m
        layers = [
            PathLayer("Voronoi path", vp.chosen, "tab:blue", "--", 1.2),
            PathLayer("smoothed", smooth, "tab:red"),
        ]
        edges = (vp.graph.vertices, vp.graph.edges)
        planning_s = time.perf_counter() - t0
        feas_txt = "feasible" if rep.feasible else f"infeasible ({rep.reason})"
        kmax = rep.kappa_max_per_m
    else:
        try:
            settings = PlannerSettings(
                planner=args.planner,
                space=args.space,
                objective=args.objective,
                time_budget_s=args.time,
            )
            res = plan(
                world,
                start,
                goal,
                settings,
                limits,
                math.radians(args.start_yaw),
                math.radians(args.goal_yaw),
            )
        except PlanningError as exc:
            alt = ""
            if exc.alternative_m is not None:
                alt = f"\nnearest valid alternative: {np.round(exc.alternative_m, 2).tolist()}"
            return _fail(f"{exc.code}: {exc}{alt}")
        ok, free, length, c_min = (
            res.ok,
            res.exact_collision_free,
            res.length_m,
            res.min_clearance_m,
        )
        planning_s = res.planning_time_s
        rep = res.feasibility
        assert rep is not None
        feas_txt = "feasible" if rep.feasible else f"infeasible ({rep.reason})"
        kmax = rep.kappa_max_per_m
        print(
            f"world {name}: {res.planner} in {res.space} ({res.objective} objective), "
            f"first solution {res.first_solution_s * 1e3:.1f} ms, attempts: "
            f"{'; '.join(res.attempts)}"
        )
        layers = [
            PathLayer(f"{res.planner} ({res.space})", res.raw_m, "tab:blue", "--", 1.2),
            PathLayer("C2 spline", res.smooth_m, "tab:red"),
        ]
    print(
        f"length {length:.2f} m, min clearance {c_min:.2f} m, planning time "
        f"{planning_s:.3f} s, max curvature {kmax:.3f} 1/m "
        f"(limit {limits.k_min_per_m:.3f}), {feas_txt}, "
        f"{'collision-free' if free else 'IN COLLISION'} (exact check)"
    )
    plot_views(
        png,
        pts,
        layers,
        [("start", start, "g", "o"), ("goal", goal, "m", "*")],
        title=f"{name}: {args.method} {'' if args.method == 'voronoi' else args.space}",
        edges=edges,
    )
    print(f"wrote {png}")
    return 0 if ok else 1

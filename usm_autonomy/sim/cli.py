"""``usm-autonomy sim ...``: scenario listing, dataset export and single-frame previews.

- ``sim list``: the scenarios in ``configs/scenarios``;
- ``sim export --scenario NAME --out DIR --format euroc|mcap [--duration S] [--workers N]
  [--twist u,v,w,p,q,r] [--no-images]``: write a EuRoC ASL folder or a ROS 2 MCAP file;
- ``sim render --scenario NAME --out FILE.png [--time S]``: render the left camera once.

Heavy imports happen inside the handlers (fast CLI start-up). Exit codes: 0 ok, 2 bad input.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["register"]


def _engine(name: str, render: bool = True):  # type: ignore[no-untyped-def]
    from usm_autonomy.sim.engine import SimEngine

    return SimEngine.from_name(name, render=render)


def _twist(text: str | None) -> list[float] | None:
    if text is None:
        return None
    parts = [p for p in text.split(",") if p.strip()]
    if len(parts) != 6:
        raise ValueError(f"--twist needs 6 comma-separated numbers u,v,w,p,q,r, got {text!r}")
    return [float(p) for p in parts]


def _cmd_list(args: argparse.Namespace) -> int:
    from usm_autonomy.config.loader import ConfigError
    from usm_autonomy.sim.scenarios import list_scenarios, load_scenario

    for name in list_scenarios():
        try:
            scn, _ = load_scenario(name)
            print(f"{name:18s} {scn.platform:4s} {scn.world.kind:8s} {scn.description}")
        except ConfigError as exc:
            print(f"{name:18s} INVALID: {exc}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    import numpy as np

    from usm_autonomy.config.loader import ConfigError
    from usm_autonomy.sim.export import FORMATS, export_scenario

    if args.format not in FORMATS:
        print(f"unknown --format {args.format!r} (known: {', '.join(FORMATS)})", file=sys.stderr)
        return 2
    if args.duration is not None and args.duration <= 0:
        print("--duration must be > 0 seconds", file=sys.stderr)
        return 2
    if args.workers < 1:
        print("--workers must be >= 1", file=sys.stderr)
        return 2
    try:
        twist = _twist(args.twist)
        eng = _engine(args.scenario, render=not args.no_images)
    except (ConfigError, ValueError) as exc:
        print(f"sim export: {exc}", file=sys.stderr)
        return 2

    def progress(f: float) -> None:
        if args.verbose:
            print(f"\r{100 * f:5.1f} %", end="", file=sys.stderr, flush=True)

    summary = export_scenario(
        eng, Path(args.out), args.format, args.duration, args.workers,
        None if twist is None else np.asarray(twist), progress,
    )
    if args.verbose:
        print(file=sys.stderr)
    print(
        f"wrote {summary.path} ({summary.format}): {summary.duration_s:.2f} s, "
        f"{summary.imu_samples} IMU samples, {summary.frames} stereo frames, "
        f"path length {summary.length_m:.2f} m"
    )
    return 0


def _cmd_render(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from usm_autonomy.config.loader import ConfigError

    if args.time < 0:
        print("--time must be >= 0", file=sys.stderr)
        return 2
    try:
        eng = _engine(args.scenario)
    except ConfigError as exc:
        print(f"sim render: {exc}", file=sys.stderr)
        return 2
    k = int(round(args.time * eng.rate_hz))
    k -= k % eng.trigger_ratio
    if k:
        eng.step(k)
    step = eng.step(eng.trigger_ratio)
    seq, i = step.triggers[0]
    res = eng.render_stereo(seq, float(step.imu.t_s[i]), step.motion, i)
    img = res.left.image
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    if args.boxes:
        img = np.ascontiguousarray(img if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
        colors = {0: (0, 255, 255), 1: (255, 0, 255), 2: (255, 255, 0)}
        for b, c in zip(res.boxes_px, res.class_ids, strict=True):
            x0, y0, x1, y1 = (int(round(v)) for v in b)
            cv2.rectangle(img, (x0, y0), (x1, y1), colors.get(int(c), (255, 255, 255)), 1)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), img):
        print(f"sim render: cannot write {out}", file=sys.stderr)
        return 2
    print(f"wrote {out}: t = {step.imu.t_s[i]:.3f} s, {len(res.boxes_px)} boxes")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``sim`` with its subcommands to the main parser."""
    sim = subparsers.add_parser("sim", help="built-in simulator: scenarios, export, previews")
    sub = sim.add_subparsers(dest="sim_command", required=True)
    p = sub.add_parser("list", help="list the shipped scenarios")
    p.set_defaults(func=_cmd_list)
    p = sub.add_parser("export", help="write a scenario as a EuRoC folder or an MCAP file")
    p.add_argument("--scenario", required=True, help="scenario name or path to a .toml file")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--format", default="euroc", help="euroc (default) or mcap")
    p.add_argument("--duration", type=float, default=None, help="seconds (default: scenario)")
    p.add_argument("--workers", type=int, default=1, help="render threads (default 1)")
    p.add_argument("--twist", default=None, help="constant base command u,v,w,p,q,r (USM)")
    p.add_argument("--no-images", action="store_true", help="sensors and truth only")
    p.add_argument("-v", "--verbose", action="store_true", help="show progress")
    p.set_defaults(func=_cmd_export)
    p = sub.add_parser("render", help="render the left camera of a scenario once")
    p.add_argument("--scenario", required=True)
    p.add_argument("--out", required=True, help="PNG file")
    p.add_argument("--time", type=float, default=0.0, help="scenario time in seconds")
    p.add_argument("--boxes", action="store_true", help="draw the ground-truth boxes")
    p.set_defaults(func=_cmd_render)

"""``usm-autonomy slam ...``: trajectory evaluation and offline odometry runs.

``slam eval EST GT`` prints ATE, RPE, drift and the thesis's end-pose score for one pair. With
two directories it evaluates every sequence and prints tables shaped like thesis table 9.2:
``GT`` holds one reference per sequence (``<seq>.txt`` TUM, ``<seq>.csv`` EuRoC, or an EuRoC
folder ``<seq>/``); ``EST`` holds ``<mode>/<seq>.txt`` (one column per mode) or ``<seq>.txt``
(one column). A missing estimate prints ``X`` (lost / failed, as in the thesis).

``slam run DATA --out TRAJ.txt [--mode M]`` runs the odometry on an EuRoC ASL folder.

``slam table --out DIR [--modes ...] [--sequences ...] [--duration S]`` exports (or reuses)
the nine simulated pool sequences of table 9.1, runs every mode, evaluates against the
simulator's ground truth and prints the table-9.2-shaped results (also written to
``DIR/table.txt`` and ``DIR/table.md``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["register", "eval_handler", "run_handler", "table_handler"]

_MODES = ("stereo_inertial", "stereo", "mono_inertial", "mono")

_GT_SUFFIXES = (".txt", ".tum", ".csv")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``slam eval``, ``slam run`` and ``slam table``, and loop closing's ``slam vocab``,
    ``slam loop`` (``usm_autonomy.slam.loop.cli``)."""
    from usm_autonomy.slam.loop.cli import register_slam

    slam = subparsers.add_parser("slam", help="visual-inertial odometry tools")
    sub = slam.add_subparsers(dest="slam_command", required=True)
    register_slam(sub)

    ev = sub.add_parser("eval", help="ATE/RPE/drift/end-pose score of trajectories")
    ev.add_argument("est", help="estimated trajectory (TUM) or directory of estimates")
    ev.add_argument("gt", help="reference (TUM, EuRoC csv or folder) or directory of references")
    ev.add_argument("--align", choices=("se3", "sim3", "none"), default="se3")
    ev.add_argument("--max-diff", type=float, default=0.01, help="association tolerance [s]")
    ev.add_argument("--offset", type=float, default=0.0, help="time offset added to GT [s]")
    ev.add_argument("--rpe-delta", type=float, default=1.0, help="RPE pair spacing")
    ev.add_argument("--rpe-unit", choices=("m", "frames"), default="m")
    ev.add_argument(
        "--scale-frames",
        type=int,
        default=None,
        help="fit the estimate's scale over the first N poses for the end-pose score "
        "('GT scaled', section 9.2.1)",
    )
    ev.set_defaults(func=eval_handler)

    rn = sub.add_parser("run", help="run the odometry on an EuRoC ASL folder")
    rn.add_argument("data", help="EuRoC ASL folder (with mav0/ or cam0/ cam1/ imu0/)")
    rn.add_argument("--out", required=True, help="output TUM trajectory file")
    rn.add_argument("--mode", choices=_MODES, default="stereo_inertial")
    rn.add_argument("--max-frames", type=int, default=0, help="stop after N frames (0 = all)")
    rn.add_argument("--features", type=int, default=300, help="tracked feature budget")
    rn.add_argument("--no-local-ba", action="store_true", help="disable local mapping BA")
    rn.set_defaults(func=run_handler)

    tb = sub.add_parser("table", help="all pool sequences x all modes, table 9.2 layout")
    tb.add_argument("--out", required=True, help="work folder (data cache, trajectories)")
    tb.add_argument("--modes", nargs="+", choices=_MODES, default=list(_MODES))
    tb.add_argument("--sequences", nargs="+", default=None, help="subset (default: all nine)")
    tb.add_argument(
        "--duration",
        type=float,
        default=None,
        help="cut sequences to S seconds (default: full)",
    )
    tb.add_argument("--features", type=int, default=300, help="tracked feature budget")
    tb.add_argument("--workers", type=int, default=2, help="simulator export workers")
    tb.add_argument(
        "--mono-scale-frames",
        type=int,
        default=100,
        help="mono: poses used to fit the scale of the end-pose score ('GT scaled')",
    )
    tb.add_argument("--no-local-ba", action="store_true", help="disable local mapping BA")
    tb.set_defaults(func=table_handler)


def _print_single(args: argparse.Namespace) -> int:
    from usm_autonomy.slam.evaluation import evaluate
    from usm_autonomy.slam.trajectory_io import read_trajectory

    est = read_trajectory(args.est)
    gt = read_trajectory(args.gt)
    ev = evaluate(
        est,
        gt,
        align=args.align,
        max_diff_s=args.max_diff,
        offset_s=args.offset,
        rpe_delta=args.rpe_delta,
        rpe_unit=args.rpe_unit,
        scale_frames=args.scale_frames,
    )
    a = ev.ate
    lines = [
        f"matched poses      {ev.n_matched}  "
        f"(alignment {args.align}, scale {ev.alignment.scale:.6f})",
        f"path length        {ev.path_length_m:.3f} m over {ev.duration_s:.2f} s",
        "metric             rmse       mean     median        std        min        max",
        f"ATE [m]        {a.rmse:10.6f} {a.mean:10.6f} {a.median:10.6f} {a.std:10.6f} "
        f"{a.min:10.6f} {a.max:10.6f}",
    ]
    if ev.rpe is not None:
        r = ev.rpe
        lines.append(
            f"RPE [m]        {r.rmse:10.6f} {r.mean:10.6f} {r.median:10.6f} {r.std:10.6f} "
            f"{r.min:10.6f} {r.max:10.6f}   (delta {args.rpe_delta:g} {args.rpe_unit}, n {r.n})"
        )
    e = ev.end_pose
    lines.append(
        f"end-pose error     {e.error_m:.4f} m  = {e.drift_percent:.3f} % of distance"
        f"  (score scale {e.scale:.4f})"
    )
    print("\n".join(lines))
    return 0


def _find_reference(gt_dir: Path, seq: str) -> Path | None:
    for suf in _GT_SUFFIXES:
        p = gt_dir / f"{seq}{suf}"
        if p.is_file():
            return p
    p = gt_dir / seq
    return p if p.is_dir() else None


def _print_tables(args: argparse.Namespace) -> int:
    from usm_autonomy.slam.evaluation import EvaluationError, evaluate, format_table
    from usm_autonomy.slam.trajectory_io import TrajectoryFormatError, read_trajectory

    est_dir, gt_dir = Path(args.est), Path(args.gt)
    seqs = sorted(
        {p.stem for p in gt_dir.iterdir() if p.is_file() and p.suffix in _GT_SUFFIXES}
        | {p.name for p in gt_dir.iterdir() if p.is_dir()}
    )
    if not seqs:
        print(f"slam eval: no references in {gt_dir}", file=sys.stderr)
        return 2
    mode_dirs = sorted(p for p in est_dir.iterdir() if p.is_dir())
    modes = {p.name: p for p in mode_dirs} if mode_dirs else {est_dir.name: est_dir}
    end: dict[tuple[str, str], float | None] = {}
    drift: dict[tuple[str, str], float | None] = {}
    ate_t: dict[tuple[str, str], float | None] = {}
    for seq in seqs:
        ref_path = _find_reference(gt_dir, seq)
        if ref_path is None:
            continue
        ref = read_trajectory(ref_path)
        for mode, mdir in modes.items():
            est_path = mdir / f"{seq}.txt"
            if not est_path.is_file():
                end[(seq, mode)] = drift[(seq, mode)] = ate_t[(seq, mode)] = None
                continue
            try:
                ev = evaluate(
                    read_trajectory(est_path),
                    ref,
                    align=args.align,
                    max_diff_s=args.max_diff,
                    offset_s=args.offset,
                    rpe_delta=None,
                    scale_frames=args.scale_frames,
                )
            except (EvaluationError, TrajectoryFormatError) as exc:
                print(f"slam eval: {seq}/{mode}: {exc}", file=sys.stderr)
                end[(seq, mode)] = drift[(seq, mode)] = ate_t[(seq, mode)] = None
                continue
            end[(seq, mode)] = ev.end_pose.error_m
            drift[(seq, mode)] = ev.end_pose.drift_percent
            ate_t[(seq, mode)] = ev.ate.rmse
    cols = list(modes)
    print("End-pose error [m] (section 9.2.1, X = lost or missing)")
    print(format_table(seqs, cols, end, "{:.2f}"))
    print("End-pose error [% of distance]")
    print(format_table(seqs, cols, drift, "{:.2f}"))
    print(f"ATE RMSE [m] ({args.align} alignment)")
    print(format_table(seqs, cols, ate_t, "{:.3f}"))
    return 0


def eval_handler(args: argparse.Namespace) -> int:
    """``slam eval``: one pair or two directories (table 9.2 layout)."""
    from usm_autonomy.slam.evaluation import EvaluationError
    from usm_autonomy.slam.trajectory_io import TrajectoryFormatError

    est, gt = Path(args.est), Path(args.gt)
    for p in (est, gt):
        if not p.exists():
            print(f"slam eval: {p} does not exist", file=sys.stderr)
            return 2
    try:
        if est.is_dir() and gt.is_dir() and not (gt / "mav0").is_dir():
            return _print_tables(args)
        if est.is_dir():
            print(f"slam eval: {est} is a directory but {gt} is not", file=sys.stderr)
            return 2
        return _print_single(args)
    except (EvaluationError, TrajectoryFormatError) as exc:
        print(f"slam eval: {exc}", file=sys.stderr)
        return 2


def run_handler(args: argparse.Namespace) -> int:
    """``slam run``: odometry over an EuRoC ASL folder, TUM trajectory out, timing printed."""
    from usm_autonomy.slam.runner import RunnerError, run_euroc

    try:
        summary = run_euroc(
            Path(args.data),
            Path(args.out),
            mode=args.mode,
            max_frames=args.max_frames,
            n_features=args.features,
            local_ba=not getattr(args, "no_local_ba", False),
        )
    except RunnerError as exc:
        print(f"slam run: {exc}", file=sys.stderr)
        return 2
    print(summary)
    return 0


def table_handler(args: argparse.Namespace) -> int:
    """``slam table``: the table-9.2 experiment over the simulated pool sequences."""
    from usm_autonomy.slam.table import (
        SEQUENCES,
        TableError,
        data_tag,
        format_markdown,
        format_rows,
        run_table,
    )

    out = Path(args.out)
    seqs = tuple(args.sequences) if args.sequences else SEQUENCES
    try:
        if args.workers < 1:
            raise TableError("--workers must be >= 1")
        out.mkdir(parents=True, exist_ok=True)
        rows = run_table(
            out,
            seqs,
            args.modes,
            args.duration,
            args.features,
            args.workers,
            args.mono_scale_frames,
            log=lambda m: print(m, file=sys.stderr, flush=True),
            local_ba=not args.no_local_ba,
        )
    except (TableError, OSError) as exc:
        print(f"slam table: {exc}", file=sys.stderr)
        return 2
    head = (
        f"Pool sequences ({data_tag(args.duration)}), {args.features} features; end-pose "
        "score section 9.2.1 (mono: Sim(3), GT scaled); X = failed\n"
    )
    text = head + format_rows(rows)
    notes = [f"{r.seq} {r.mode}: {r.note or r.error}" for r in rows if r.note or r.error]
    if notes:
        text += "\n".join(notes) + "\n"
    (out / "table.txt").write_text(text, encoding="utf-8")
    (out / "table.md").write_text(format_markdown(rows), encoding="utf-8")
    print(text, end="")
    return 0

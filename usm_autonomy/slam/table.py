"""The table-9.2 experiment: every simulated pool sequence in every odometry mode.

For each sequence of thesis table 9.1 (``pool_lin1-3``, ``pool_rot1-4``, ``pool_map1-2``) the
simulator's EuRoC export is made once and cached (``<out>/data/<tag>/<seq>/`` with a
``.complete`` marker written after the export finished), each mode is run with
:func:`~usm_autonomy.slam.runner.run_euroc` (trajectory to ``<out>/traj/<mode>/<seq>.txt``, so
``slam eval <out>/traj <out>/data/<tag>`` re-evaluates them) and evaluated against the
simulator's ground truth: the end-pose score of section 9.2.1 in metres and per cent of the
distance travelled, ATE RMSE, whether track was lost, and the per-frame tracking time.

Metric modes are aligned by SE(3); the scale-ambiguous ``mono`` mode by Sim(3), and its end-pose
score is the thesis's "GT scaled" variant (scale fitted over the first ``mono_scale_frames``
poses).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from usm_autonomy.slam.evaluation import EvaluationError, evaluate
from usm_autonomy.slam.runner import MODES, RunnerError, RunSummary, run_euroc
from usm_autonomy.slam.trajectory_io import TrajectoryFormatError, read_trajectory

__all__ = [
    "SEQUENCES",
    "TableError",
    "TableRow",
    "data_tag",
    "ensure_sequence",
    "evaluate_run",
    "run_table",
    "format_rows",
    "format_markdown",
]

#: thesis table 9.1 order
SEQUENCES: tuple[str, ...] = (
    "pool_lin1",
    "pool_lin2",
    "pool_lin3",
    "pool_rot1",
    "pool_rot2",
    "pool_rot3",
    "pool_rot4",
    "pool_map1",
    "pool_map2",
)

_COMPLETE = ".complete"


class TableError(ValueError):
    """Bad arguments for the table experiment (unknown sequence or mode, bad duration)."""


@dataclass(frozen=True)
class TableRow:
    """One (sequence, mode) cell group of the table; ``error`` is set when the run failed."""

    seq: str
    mode: str
    length_m: float = math.nan
    end_m: float = math.nan
    end_percent: float = math.nan
    ate_m: float = math.nan
    lost: bool = True
    lost_frames: int = 0
    tracked: int = 0
    frames: int = 0
    mean_ms: float = math.nan
    p99_ms: float = math.nan
    keyframes: int = 0
    note: str = ""
    error: str = ""


def data_tag(duration_s: float | None) -> str:
    """Cache folder name for a duration (``full`` = the scenario's own duration)."""
    return "full" if duration_s is None else f"d{duration_s:g}s"


def ensure_sequence(
    cache: Path,
    seq: str,
    duration_s: float | None,
    workers: int = 1,
    log: Callable[[str], None] = print,
) -> Path:
    """The EuRoC folder of ``seq`` under ``cache``; exported by the simulator when missing."""
    folder = cache / data_tag(duration_s) / seq
    if (folder / _COMPLETE).is_file():
        return folder
    from usm_autonomy.sim.engine import SimEngine
    from usm_autonomy.sim.export import export_scenario

    log(f"exporting {seq} ({data_tag(duration_s)}) to {folder}")
    eng = SimEngine.from_name(seq, render=True)
    export_scenario(eng, folder.parent, "euroc", duration_s, workers)
    (folder / _COMPLETE).write_text("ok\n", encoding="utf-8")
    return folder


def evaluate_run(
    seq: str, mode: str, traj: Path, gt_dir: Path, summary: RunSummary, mono_scale_frames: int
) -> TableRow:
    """Score one run against the simulator's ground truth (section 9.2.1, ATE)."""
    mono = mode == "mono"
    try:
        ev = evaluate(
            read_trajectory(traj),
            read_trajectory(gt_dir),
            align="sim3" if mono else "se3",
            rpe_delta=None,
            scale_frames=mono_scale_frames if mono else None,
        )
    except (EvaluationError, TrajectoryFormatError) as exc:
        return TableRow(seq, mode, error=str(exc))
    ref_len = read_trajectory(gt_dir).path_length_m()
    return TableRow(
        seq,
        mode,
        length_m=ref_len,
        end_m=ev.end_pose.error_m,
        end_percent=100.0 * ev.end_pose.error_m / ref_len if ref_len > 0 else math.nan,
        ate_m=ev.ate.rmse,
        lost=summary.lost > 0,
        lost_frames=summary.lost,
        tracked=summary.tracked,
        frames=summary.frames,
        mean_ms=summary.mean_ms,
        p99_ms=summary.p99_ms,
        keyframes=summary.keyframes,
        note=summary.note,
    )


def run_table(
    out: Path,
    seqs: Sequence[str] = SEQUENCES,
    modes: Sequence[str] = MODES,
    duration_s: float | None = None,
    n_features: int = 300,
    workers: int = 1,
    mono_scale_frames: int = 100,
    log: Callable[[str], None] = print,
    local_ba: bool = True,
) -> list[TableRow]:
    """Export (or reuse) each sequence, run each mode, evaluate; one row per (seq, mode)."""
    bad_seq = [s for s in seqs if s not in SEQUENCES]
    if bad_seq:
        raise TableError(f"unknown sequence(s) {bad_seq} (known: {', '.join(SEQUENCES)})")
    bad_mode = [m for m in modes if m not in MODES]
    if bad_mode:
        raise TableError(f"unknown mode(s) {bad_mode} (known: {', '.join(MODES)})")
    if duration_s is not None and not duration_s > 0:
        raise TableError(f"duration must be > 0 s, got {duration_s}")
    rows: list[TableRow] = []
    for seq in seqs:
        data = ensure_sequence(out / "data", seq, duration_s, workers, log)
        for mode in modes:
            traj = out / "traj" / mode / f"{seq}.txt"
            traj.parent.mkdir(parents=True, exist_ok=True)
            try:
                summary = run_euroc(data, traj, mode=mode, n_features=n_features, local_ba=local_ba)
            except RunnerError as exc:
                traj.unlink(missing_ok=True)
                rows.append(TableRow(seq, mode, error=str(exc)))
                log(f"{seq} {mode}: failed ({exc})")
                continue
            row = evaluate_run(seq, mode, traj, data, summary, mono_scale_frames)
            rows.append(row)
            log(
                f"{seq} {mode}: end {row.end_m:.3f} m ({row.end_percent:.2f} %), "
                f"ATE {row.ate_m:.3f} m, lost {row.lost_frames}, {row.mean_ms:.1f} ms"
            )
    return rows


def _f(v: float, fmt: str) -> str:
    return "X" if not math.isfinite(v) else fmt.format(v)


_HEAD = ("sequence", "mode", "length m", "end-pose m", "end-pose %", "ATE m", "lost",
         "mean ms", "p99 ms", "KFs")  # fmt: skip


def _cells(r: TableRow) -> tuple[str, ...]:
    if r.error:
        return (r.seq, r.mode, "X", "X", "X", "X", "failed", "X", "X", "X")
    lost = f"yes ({r.lost_frames})" if r.lost else "no"
    return (
        r.seq, r.mode, _f(r.length_m, "{:.2f}"), _f(r.end_m, "{:.3f}"),
        _f(r.end_percent, "{:.2f}"), _f(r.ate_m, "{:.3f}"), lost,
        _f(r.mean_ms, "{:.1f}"), _f(r.p99_ms, "{:.1f}"), str(r.keyframes),
    )  # fmt: skip


def format_rows(rows: Sequence[TableRow]) -> str:
    """Plain-text table in the layout of thesis table 9.2 (one line per sequence and mode)."""
    cells = [_HEAD, *(_cells(r) for r in rows)]
    widths = [max(len(c[k]) for c in cells) for k in range(len(_HEAD))]
    lines = []
    for n, c in enumerate(cells):
        just = [c[k].ljust(widths[k]) if k < 2 else c[k].rjust(widths[k]) for k in range(len(c))]
        lines.append("  ".join(just))
        if n == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines) + "\n"


def format_markdown(rows: Sequence[TableRow]) -> str:
    """The same table as Markdown (for ``benchmarks/RESULTS.md``)."""
    out = ["| " + " | ".join(_HEAD) + " |", "|" + "---|" * len(_HEAD)]
    out += ["| " + " | ".join(_cells(r)) + " |" for r in rows]
    return "\n".join(out) + "\n"

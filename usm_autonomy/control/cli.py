"""``usm-autonomy control test CASE [--sweep PARAM] [--out DIR]``: section 15.4 simulations.

Runs one of the kinematic closed-loop cases (:data:`~usm_autonomy.control.scenarios.CASES`),
prints the metrics table and writes PNG plots (matplotlib, Agg backend, imported on first use).
``--sweep`` repeats the case over a parameter (look-ahead, gains, task speed) and overlays the
errors, reproducing the trends of figures 15.7-15.14. The ``current`` case always runs
proportional LOS and ILOS side by side.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the control modules pull in SciPy and Numba: import them when run
    from usm_autonomy.control.law import ControlParams
    from usm_autonomy.control.path import SplinePath
    from usm_autonomy.control.scenarios import SimulationResult

#: Case names of ``usm_autonomy.control.scenarios.CASES`` (a test keeps the two equal).
CASES = ("line", "hairpin05", "hairpin033", "helix", "current")

__all__ = ["SWEEPS", "apply_overrides", "handle_test", "plot_overview", "plot_sweep", "register"]

# name -> (section, field, default values, link whose errors are plotted)
SWEEPS: dict[str, tuple[str, str, tuple[float, ...], str]] = {
    "lookahead": ("guidance", "lookahead_m", (0.2, 0.5, 1.0, 2.0), "base"),
    "kp": ("guidance", "k_p_att", (0.4, 0.8, 2.0, 4.0), "base"),
    "speed": ("guidance", "speed_m_s", (0.25, 0.5, 1.0), "base"),
    "ilos_gain": ("guidance", "ilos_gain", (0.1, 0.25, 0.5), "base"),
    "ee_speed": ("clik", "task_speed_m_s", (0.5, 1.0, 2.0, 4.0), "head"),
    "ee_gain": ("clik", "task_gain", (0.0, 0.5, 2.0, 5.0), "head"),
    "ee_lookahead": ("clik", "lookahead_m", (0.1, 0.2, 0.5, 1.0), "head"),
}
_OVERRIDES = {
    "lookahead": ("guidance", "lookahead_m"),
    "kp": ("guidance", "k_p_att"),
    "speed": ("guidance", "speed_m_s"),
    "law": ("guidance", "law"),
    "velocity_mode": ("guidance", "velocity_mode"),
    "ee_speed": ("clik", "task_speed_m_s"),
    "ee_gain": ("clik", "task_gain"),
    "ee_lookahead": ("clik", "lookahead_m"),
    "variant": ("clik", "variant"),
}


def _set(params: ControlParams, section: str, name: str, value: object) -> ControlParams:
    sub = getattr(params, section)
    return replace(params, **{section: replace(sub, **{name: value})})


def apply_overrides(params: ControlParams, args: argparse.Namespace) -> ControlParams:
    """ControlParams with the command-line overrides applied (ValueError if invalid)."""
    for opt, (section, name) in _OVERRIDES.items():
        val = getattr(args, opt, None)
        if val is not None:
            params = _set(params, section, name, val)
    return params


def _sweep_row(label: str, r: SimulationResult) -> str:
    m = r.metrics
    return (
        f"{label:>10} {m.base.cross.ss_max:>10.4f} {m.head.cross.ss_max:>10.4f} "
        f"{m.tail.cross.ss_max:>10.4f} {m.base.cross.max:>9.4f} {m.overshoot_m:>9.4f} "
        f"{m.peak_yaw_rate_rad_s:>8.3f} {m.base.yaw.rms * 57.29578:>9.3f} "
        f"{m.head.yaw.rms * 57.29578:>9.3f}"
    )


_SWEEP_HDR = (
    f"{'value':>10} {'base ss':>10} {'head ss':>10} {'tail ss':>10} {'base max':>9} "
    f"{'overshoot':>9} {'peak r':>8} {'yaw rms':>9} {'head yaw':>9}"
)


def handle_test(args: argparse.Namespace) -> int:
    """Handler of ``control test``; returns 0, or 2 for bad input (message on stderr)."""
    from usm_autonomy.control.law import ControlParams
    from usm_autonomy.control.metrics import format_metrics
    from usm_autonomy.control.scenarios import run_scenario
    case = args.case
    if case not in CASES:
        print(f"unknown case {case!r}; choose one of {', '.join(CASES)}", file=sys.stderr)
        return 2
    try:
        params = apply_overrides(ControlParams(), args)
    except ValueError as exc:
        print(f"invalid parameter: {exc}", file=sys.stderr)
        return 2
    out_dir = Path(args.out)
    if args.sweep is None:
        runs = [("", params)]
        if case == "current":
            runs = [("los", _set(params, "guidance", "law", "los")),
                    ("ilos", _set(params, "guidance", "law", "ilos"))]
        results = []
        for tag, prm in runs:
            res = run_scenario(case, prm)
            results.append(res)
            name = f"{case}_{tag}" if tag else case
            print(format_metrics(res.metrics, f"== {name} (final mode {res.final_mode.value})"))
            png = plot_overview(res, out_dir / f"{name}_overview.png")
            print(f"wrote {png}")
        if case == "current":
            png = plot_sweep(results, ["LOS", "ILOS"], "base",
                             "0.2 m/s cross current: proportional LOS vs ILOS",
                             out_dir / "current_los_vs_ilos.png")
            print(f"wrote {png}")
        return 0
    if args.sweep not in SWEEPS:
        print(f"unknown sweep {args.sweep!r}; choose one of {', '.join(SWEEPS)}", file=sys.stderr)
        return 2
    section, field_name, defaults, link = SWEEPS[args.sweep]
    values = defaults
    if args.values:
        try:
            values = tuple(float(v) for v in args.values.split(","))
        except ValueError:
            print(f"--values must be comma-separated numbers, got {args.values!r}",
                  file=sys.stderr)
            return 2
    if args.sweep == "ilos_gain":
        params = _set(params, "guidance", "law", "ilos")
    results, labels = [], []
    print(f"== {case}: sweep {args.sweep} ({section}.{field_name}); errors in m, yaw in deg")
    print(_SWEEP_HDR)
    for v in values:
        try:
            prm = _set(params, section, field_name, v)
        except ValueError as exc:
            print(f"invalid sweep value {v}: {exc}", file=sys.stderr)
            return 2
        res = run_scenario(case, prm)
        results.append(res)
        labels.append(f"{args.sweep} = {v:g}")
        print(_sweep_row(f"{v:g}", res))
    suffix = f"_{args.tag}" if args.tag else ""
    fixed = ", ".join(
        f"{k}={getattr(args, k)}" for k in _OVERRIDES if getattr(args, k, None) is not None
    )
    title = f"{case}: sweep of {section}.{field_name}" + (f" ({fixed})" if fixed else "")
    png = plot_sweep(results, labels, link, title,
                     out_dir / f"{case}_sweep_{args.sweep}{suffix}.png")
    print(f"wrote {png}")
    return 0


def _pyplot() -> ModuleType:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


_LINK_POS = {"base": "p_base", "head": "p_head", "tail": "p_tail"}
_LINK_YAW = {"base": "yaw_base", "head": "yaw_head", "tail": "yaw_tail"}


def _errors(path: SplinePath, pos: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, ...]:
    from usm_autonomy.control.metrics import path_errors
    s, e = path_errors(path, pos)
    t = path.evaluate_many(s)[:, 1]
    az = np.arctan2(t[:, 1], t[:, 0])
    yaw_err = (az - yaw + np.pi) % (2.0 * np.pi) - np.pi
    return s, e[:, 1], e[:, 2], yaw_err


def plot_overview(result: SimulationResult, out_path: Path) -> Path:
    """Write the overview figure of one run to ``out_path`` (PNG): plan view (or side view for
    3-D paths) with chain snapshots, curvature profile (fig. 15.11), commanded rates, and the
    cross-track, vertical and yaw errors of the base link and both tips."""
    from usm_autonomy.control.metrics import path_errors
    from usm_autonomy.control.path import ROW_SCALARS
    plt = _pyplot()
    sc, log = result.scenario, result.log
    path = sc.path
    s_path, rows = path.sample(0.02)
    xyz = rows[:, 0]
    three_d = float(np.ptp(xyz[:, 2])) > 0.05
    fig, axes = plt.subplots(2, 3, figsize=(15, 8.5))
    ax = axes[0, 0]
    ax.plot(xyz[:, 1], xyz[:, 0], "k-", lw=1.0, label="path")
    for name, col in (("base", "C0"), ("head", "C1"), ("tail", "C2")):
        p = getattr(log, _LINK_POS[name])
        ax.plot(p[:, 1], p[:, 0], color=col, lw=0.9, label=name)
    for k in np.linspace(0, len(log.t_s) - 1, 6).astype(int):
        chain = np.vstack([log.p_tail[k], log.joint_positions[k], log.p_head[k]])
        ax.plot(chain[:, 1], chain[:, 0], "-o", color="0.4", ms=2, lw=1.2)
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"{sc.name}: plan view")
    ax.legend(fontsize=8)
    ax = axes[0, 1]
    if three_d:
        ax.plot(s_path, -xyz[:, 2], "k-", lw=1.0, label="path height")
        sb, _ = path_errors(path, log.p_base)
        ax.plot(sb, -log.p_base[:, 2], "C0--", lw=1.0, label="base height")
        ax.set_xlabel("arc length [m]")
        ax.set_ylabel("height (-down) [m]")
        ax.set_title("side view along the path")
        ax.legend(fontsize=8)
    else:
        ax.plot(s_path, rows[:, ROW_SCALARS, 0], "k-")
        ax.set_xlabel("arc length [m]")
        ax.set_ylabel("curvature [1/m]")
        ax.set_title("path curvature (cf. fig. 15.11)")
    ax = axes[0, 2]
    ax.plot(log.t_s, log.yaw_rate_cmd, "C0-", lw=1.0, label="yaw rate cmd (base)")
    ax.plot(log.t_s, np.abs(log.qdot_cmd).max(axis=1), "C3-", lw=0.8, label="max |joint rate|")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("rate [rad/s]")
    ax.legend(fontsize=8)
    ax.set_title("commanded rates")
    for col_i, (label, idx) in enumerate((("cross-track", 1), ("vertical", 2), ("yaw", 3))):
        ax = axes[1, col_i]
        for name, col in (("base", "C0"), ("head", "C1"), ("tail", "C2")):
            err = _errors(path, getattr(log, _LINK_POS[name]), getattr(log, _LINK_YAW[name]))
            y = np.degrees(err[idx]) if idx == 3 else err[idx]
            ax.plot(log.t_s, y, color=col, lw=1.0, label=name)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"{label} error [{'deg' if idx == 3 else 'm'}]")
        ax.axvline(sc.ss_start_s, color="0.6", ls=":", lw=0.8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title(f"{label} error")
    fig.tight_layout()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=90)
    plt.close(fig)
    return out_path


def plot_sweep(
    results: Sequence[SimulationResult],
    labels: Sequence[str],
    link: str,
    title: str,
    out_path: Path,
    *,
    t_start_s: float = 0.0,
) -> Path:
    """Cross-track and yaw error of ``link`` for each run of a sweep, overlaid (figures 15.7-15.10,
    15.12-15.14)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.5))
    for res, lab in zip(results, labels, strict=True):
        log = res.log
        _, cross, _, yaw = _errors(
            res.scenario.path, getattr(log, _LINK_POS[link]), getattr(log, _LINK_YAW[link])
        )
        keep = log.t_s >= t_start_s
        axes[0].plot(log.t_s[keep], cross[keep], lw=1.0, label=lab)
        axes[1].plot(log.t_s[keep], np.degrees(yaw[keep]), lw=1.0, label=lab)
    axes[0].set_ylabel(f"{link} cross-track error [m]")
    axes[1].set_ylabel(f"{link} yaw error [deg]")
    for ax in axes:
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=90)
    plt.close(fig)
    return out_path


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``control test`` to the main CLI."""
    control = subparsers.add_parser("control", help="guidance and kinematic control tools")
    sub = control.add_subparsers(dest="control_command", required=True)
    test = sub.add_parser("test", help="run a section 15.4 simulation case, print metrics, plot")
    test.add_argument("case", help=f"one of: {', '.join(CASES)}")
    test.add_argument("--sweep", help=f"parameter to sweep: {', '.join(SWEEPS)}")
    test.add_argument("--values", help="comma-separated sweep values (default: built-in set)")
    test.add_argument("--out", default="control-test", help="directory for the PNG plots")
    test.add_argument("--tag", help="suffix for the sweep plot's file name")
    test.add_argument("--lookahead", type=float, help="base look-ahead Delta_b [m]")
    test.add_argument("--kp", type=float, help="yaw/pitch gain k_p [1/s]")
    test.add_argument("--speed", type=float, help="desired speed U [m/s]")
    test.add_argument("--law", choices=("los", "ilos"), help="base guidance law")
    test.add_argument("--velocity-mode", dest="velocity_mode", choices=("surge", "los"),
                      help="base velocity reference (eq. 15.4)")
    test.add_argument("--ee-speed", dest="ee_speed", type=float, help="task speed u_ee [m/s]")
    test.add_argument("--ee-gain", dest="ee_gain", type=float, help="task gain lambda [1/s]")
    test.add_argument("--ee-lookahead", dest="ee_lookahead", type=float,
                      help="tip look-ahead Delta_ee [m]")
    test.add_argument("--variant", choices=("full_body", "thesis"), help="CLIK task variant")
    test.set_defaults(func=handle_test)

"""Strategy comparison of section 14.5.3: table 14.1 statistics and figures 14.18 / 14.19.

``field_from_scenario`` turns a simulator scenario into the exploration set-up: the world
(seed varied per run), the geofence (the scenario's world extent horizontally, from 2 m above
the start depth down to half a metre below the deepest seabed), a map padded by the sensor
range and the start pose (jittered by up to 1 m and 0.5 rad per seed). ``compare`` runs every
strategy on every seed; ``format_table`` prints mean / median / std path length, final
coverage, time to 95 % coverage and total yaw change; ``plot_coverage`` and ``plot_paths``
write the two figures as PNG.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from usm_autonomy.exploration.geofence import Geofence
from usm_autonomy.exploration.selection import STRATEGIES
from usm_autonomy.exploration.sim import RunResult, SimSettings, TruthSensor, run_exploration
from usm_autonomy.mapping.occupancy import GridSpec
from usm_autonomy.sim.scenarios import ScenarioFile
from usm_autonomy.sim.world import World, build_world

__all__ = [
    "Field",
    "field_from_scenario",
    "compare",
    "StrategyStats",
    "summarise",
    "format_table",
    "plot_coverage",
    "plot_paths",
]

FloatArray = npt.NDArray[np.float64]


@dataclass
class Field:
    """One exploration set-up drawn from a scenario and a seed."""

    world: World
    spec: GridSpec
    geofence: Geofence
    start_m: FloatArray
    start_yaw_rad: float
    seed: int


def field_from_scenario(
    scn: ScenarioFile, seed: int, resolution_m: float = 0.5, range_m: float = 7.0
) -> Field:
    """The world of ``scn`` with seed ``scn.seed + seed`` and the set-up described above."""
    world = build_world(scn.model_copy(update={"seed": scn.seed + seed}))
    x0, x1 = scn.world.extent_x_m
    y0, y1 = scn.world.extent_y_m
    start = np.asarray(scn.usm.start_m, dtype=np.float64)
    z_bottom = float(world.samples[:, 2].max()) if world.samples.size else start[2] + 2.0
    z_lo = start[2] - 2.0
    z_hi = math.ceil(z_bottom / resolution_m) * resolution_m + 0.5
    geofence = Geofence((x0, y0, z_lo), (x1, y1, z_hi))
    pad = range_m + 1.0
    spec = GridSpec.from_bounds(
        [x0 - pad, y0 - pad, max(z_lo - pad, 0.0)], [x1 + pad, y1 + pad, z_hi + 2.0], resolution_m
    )
    rng = np.random.default_rng([seed, 1410])
    jitter = np.r_[rng.uniform(-1.0, 1.0, 2), 0.0]
    yaw = math.radians(scn.usm.start_yaw_deg) + float(rng.uniform(-0.5, 0.5))
    return Field(world, spec, geofence, start + jitter, yaw, seed)


def compare(
    scn: ScenarioFile,
    seeds: int,
    strategies: Sequence[str] = STRATEGIES,
    settings: SimSettings | None = None,
    progress: Callable[[RunResult], None] | None = None,
) -> tuple[dict[str, list[RunResult]], dict[int, Field]]:
    """Run every strategy on ``seeds`` fields; results per strategy and the fields by seed."""
    if seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {seeds}")
    st = settings if settings is not None else SimSettings()
    out: dict[str, list[RunResult]] = {s: [] for s in strategies}
    fields: dict[int, Field] = {}
    for k in range(seeds):
        f = field_from_scenario(scn, k, range_m=st.range_m)
        fields[k] = f
        sensor = TruthSensor(f.world, f.spec, st.range_m, st.n_rays)
        for s in strategies:
            r = run_exploration(
                f.world, f.spec, f.geofence, f.start_m, f.start_yaw_rad, s, st, seed=k,
                sensor=sensor,
            )
            out[s].append(r)
            if progress is not None:
                progress(r)
    return out, fields


@dataclass(frozen=True)
class StrategyStats:
    """Table-14.1 figures of one strategy over its runs."""

    strategy: str
    n: int
    mean_length_m: float
    median_length_m: float
    std_length_m: float
    mean_coverage: float
    min_coverage: float
    mean_t95_s: float  # over runs that reached 95 %
    n_reached_95: int
    mean_yaw_change_deg: float
    mean_frontier_ms: float
    max_frontier_ms: float


def summarise(results: dict[str, list[RunResult]]) -> list[StrategyStats]:
    out = []
    for s, runs in results.items():
        lengths = np.array([r.path_length_m for r in runs])
        cov = np.array([r.final_coverage for r in runs])
        t95 = np.array([r.time_to_95_s for r in runs])
        ok = np.isfinite(t95)
        ms = np.concatenate([np.asarray(r.frontier_ms) for r in runs]) if runs else np.zeros(1)
        out.append(
            StrategyStats(
                strategy=s,
                n=len(runs),
                mean_length_m=float(lengths.mean()),
                median_length_m=float(np.median(lengths)),
                std_length_m=float(lengths.std(ddof=1)) if len(runs) > 1 else 0.0,
                mean_coverage=float(cov.mean()),
                min_coverage=float(cov.min()),
                mean_t95_s=float(t95[ok].mean()) if ok.any() else math.nan,
                n_reached_95=int(ok.sum()),
                mean_yaw_change_deg=float(np.degrees([r.yaw_change_rad for r in runs]).mean()),
                mean_frontier_ms=float(ms.mean()) if ms.size else 0.0,
                max_frontier_ms=float(ms.max()) if ms.size else 0.0,
            )
        )
    return out


def format_table(stats: Sequence[StrategyStats]) -> str:
    """Table 14.1 style, one column per strategy."""
    names = [s.strategy for s in stats]
    rows: list[tuple[str, list[str]]] = [
        ("runs", [str(s.n) for s in stats]),
        ("mean path length [m]", [f"{s.mean_length_m:.2f} +- {s.std_length_m:.2f}" for s in stats]),
        ("median path length [m]", [f"{s.median_length_m:.2f}" for s in stats]),
        ("coverage at the end [%]", [
            f"{100 * s.mean_coverage:.1f} (min {100 * s.min_coverage:.1f})" for s in stats
        ]),
        ("time to 95 % coverage [s]", [
            f"{s.mean_t95_s:.1f} ({s.n_reached_95}/{s.n})" for s in stats
        ]),
        ("total yaw change [deg]", [f"{s.mean_yaw_change_deg:.0f}" for s in stats]),
    ]
    w0 = max(len(r[0]) for r in rows)
    widths = [max(len(n), *(len(r[1][i]) for r in rows)) for i, n in enumerate(names)]
    lines = ["  ".join([" " * w0, *(n.rjust(w) for n, w in zip(names, widths, strict=True))])]
    for label, vals in rows:
        cells = (v.rjust(w) for v, w in zip(vals, widths, strict=True))
        lines.append("  ".join([label.ljust(w0), *cells]))
    return "\n".join(lines)


def plot_coverage(results: dict[str, list[RunResult]], path: Path) -> Path:
    """Figure 14.19: coverage against mission time (mean over seeds, thin lines per run)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for i, (s, runs) in enumerate(results.items()):
        colour = f"C{i}"
        t_end = max(float(r.t_s[-1]) for r in runs)
        grid = np.linspace(0.0, t_end, 200)
        curves = []
        for r in runs:
            c = np.interp(grid, r.t_s, r.coverage, right=float(r.coverage[-1]))
            curves.append(c)
            ax.plot(r.t_s, 100 * r.coverage, color=colour, alpha=0.15, lw=0.8)
        ax.plot(grid, 100 * np.mean(curves, axis=0), color=colour, lw=2, label=s)
    ax.axhline(95.0, color="k", ls=":", lw=0.8)
    ax.set_xlabel("mission time [s]")
    ax.set_ylabel("coverage [%]")
    ax.set_ylim(0, 101)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_paths(results: dict[str, list[RunResult]], fields: dict[int, Field], path: Path,
               seed: int = 0) -> Path:
    """Figure 14.18: the path of each strategy over the final map of one seed (top view)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = fields[seed]
    spec = f.spec
    n = len(results)
    fig, axes = plt.subplots(1, n, figsize=(5 * n, 3.6), squeeze=False)
    lo, hi = spec.lo_m, spec.hi_m
    sl = spec.slices_of_box(f.geofence.lo, f.geofence.hi)
    for ax, (s, runs) in zip(axes[0], results.items(), strict=True):
        r = next(x for x in runs if x.seed == seed)
        if r.known_grid is not None:
            known = r.known_grid[:, :, sl[2]].mean(axis=2)
            ax.imshow(known.T, origin="lower", extent=(lo[0], hi[0], lo[1], hi[1]),
                      cmap="Greys", vmin=0, vmax=1, alpha=0.6)
        g0, g1 = f.geofence.lo, f.geofence.hi
        ax.plot([g0[0], g1[0], g1[0], g0[0], g0[0]], [g0[1], g0[1], g1[1], g1[1], g0[1]],
                "b--", lw=1)
        ax.plot(r.path_m[:, 0], r.path_m[:, 1], "r-", lw=1.5)
        ax.plot(r.path_m[0, 0], r.path_m[0, 1], "go")
        ax.set_title(f"{s}: {r.path_length_m:.1f} m, {100 * r.final_coverage:.0f} %")
        ax.set_xlabel("north x [m]")
        ax.set_ylabel("east y [m]")
        ax.set_aspect("equal")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path

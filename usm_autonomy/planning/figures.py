"""Top and side views of planned paths over the occupied voxels (figures 14.13-14.17 style).

NED frame: the top view shows east (y) to the right and north (x) up; the side view shows
north to the right and depth (z) growing downwards.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

__all__ = ["PathLayer", "plot_views"]

FloatArray = npt.NDArray[np.float64]


@dataclass
class PathLayer:
    """One polyline to draw."""

    label: str
    points_m: FloatArray
    color: str = "tab:red"
    style: str = "-"
    width: float = 1.8


def plot_views(
    path_png: str | Path,
    occupied_m: npt.ArrayLike,
    layers: list[PathLayer],
    markers: list[tuple[str, npt.ArrayLike, str, str]] | None = None,
    title: str = "",
    edges: tuple[FloatArray, npt.NDArray[np.int64]] | None = None,
    max_points: int = 60000,
) -> Path:
    """Write a PNG with a top view (left) and a side view (right); returns its path.

    ``markers`` are (label, point, colour, matplotlib marker); ``edges`` an optional graph
    (vertices, edge index pairs) drawn thinly, e.g. a Voronoi roadmap.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    occ = np.asarray(occupied_m, dtype=np.float64).reshape(-1, 3)
    if occ.shape[0] > max_points:
        occ = occ[np.random.default_rng(0).choice(occ.shape[0], max_points, replace=False)]
    fig, (ax_top, ax_side) = plt.subplots(1, 2, figsize=(13, 5.2))
    for ax, (i, j) in ((ax_top, (1, 0)), (ax_side, (0, 2))):
        if occ.shape[0]:
            ax.scatter(
                occ[:, i],
                occ[:, j],
                s=1.0,
                c=occ[:, 2],
                cmap="Greys_r",
                alpha=0.35,
                linewidths=0,
                rasterized=True,
            )
        if edges is not None:
            v, e = edges
            for a, b in e[: min(len(e), 6000)]:
                ax.plot([v[a, i], v[b, i]], [v[a, j], v[b, j]], color="tab:blue", lw=0.3, alpha=0.5)
        for ly in layers:
            p = np.asarray(ly.points_m, dtype=np.float64).reshape(-1, 3)
            if p.shape[0]:
                ax.plot(p[:, i], p[:, j], ly.style, color=ly.color, lw=ly.width, label=ly.label)
        for label, pt, color, sym in markers or []:
            q = np.asarray(pt, dtype=np.float64).reshape(3)
            ax.plot(q[i], q[j], sym, color=color, ms=8, label=label)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, lw=0.3, alpha=0.5)
    ax_top.set_xlabel("east y [m]")
    ax_top.set_ylabel("north x [m]")
    ax_top.set_title("top view")
    ax_side.set_xlabel("north x [m]")
    ax_side.set_ylabel("depth z [m]")
    ax_side.invert_yaxis()
    ax_side.set_title("side view")
    ax_top.legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out = Path(path_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out

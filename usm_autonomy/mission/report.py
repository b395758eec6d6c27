"""Mission report: paths, map, pipe track, events and timings of one run as PNG + HTML.

Pure core: :class:`MissionTrace` (what a run produced, as arrays and lists) and
:func:`write_report` (one figure of the vehicle track over the planned paths, the occupied map
cells and the pipe points, plus an HTML page with the summary, the time spent in each mission
state and the event log). Shell: :class:`MissionReportNode` collects the trace from the bus
during the run and writes the report when the daemon stops (if the mission started), next to
the run's recording when recording is on, else in ``mission.report_dir``.
"""

from __future__ import annotations

import asyncio
import datetime as _dt
import html
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from usm_autonomy.core.clock import NS_PER_S
from usm_autonomy.core.node import Node, NodeContext
from usm_autonomy.core.topics import EVENTS, MISSION_STATE, OCCUPANCY, ODOMETRY, PATH

__all__ = ["MissionTrace", "state_durations", "write_report", "MissionReportNode", "report_nodes"]

FloatArray = npt.NDArray[np.float64]


@dataclass
class MissionTrace:
    """Everything the report shows; times in ns on the daemon clock, positions NED [m]."""

    title: str
    track_t_ns: list[int] = field(default_factory=list)
    track_ned: list[FloatArray] = field(default_factory=list)
    paths_ned: list[FloatArray] = field(default_factory=list)
    occupied_xy: dict[tuple[int, int], float] = field(default_factory=dict)  # cell -> depth
    cell_m: float = 0.5
    pipe_ned: list[FloatArray] = field(default_factory=list)
    events: list[tuple[int, str, str, str]] = field(default_factory=list)  # t, source, name, why
    states: list[tuple[int, str, str]] = field(default_factory=list)  # t, state, trigger
    notes: list[str] = field(default_factory=list)

    def distance_m(self) -> float:
        if len(self.track_ned) < 2:
            return 0.0
        p = np.asarray(self.track_ned)
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def state_durations(states: list[tuple[int, str, str]], t_end_ns: int) -> dict[str, float]:
    """Seconds spent in each mission state (a state entered again accumulates)."""
    out: dict[str, float] = {}
    for (t, s, _), nxt in zip(states, [*states[1:], (t_end_ns, "", "")], strict=True):
        out[s] = out.get(s, 0.0) + max(nxt[0] - t, 0) / NS_PER_S
    return out


def _figure(trace: MissionTrace, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 7))
    if trace.occupied_xy:
        cells = np.array(list(trace.occupied_xy.keys()), dtype=float) * trace.cell_m
        depth = np.array(list(trace.occupied_xy.values()))
        sc = ax.scatter(cells[:, 1], cells[:, 0], c=depth, s=4, marker="s", cmap="Greys",
                        label="occupied cells (shallowest)")
        fig.colorbar(sc, ax=ax, label="depth of the shallowest occupied cell [m]")
    for i, p in enumerate(trace.paths_ned):
        ax.plot(p[:, 1], p[:, 0], "-", color="tab:blue", lw=0.8, alpha=0.6,
                label="planned paths" if i == 0 else None)
    if trace.pipe_ned:
        q = np.vstack(trace.pipe_ned)
        ax.plot(q[:, 1], q[:, 0], ".", color="tab:orange", ms=2, label="pipe points seen")
    if trace.track_ned:
        t = np.asarray(trace.track_ned)
        ax.plot(t[:, 1], t[:, 0], "-", color="tab:red", lw=1.5, label="vehicle track")
        ax.plot(t[0, 1], t[0, 0], "o", color="tab:green", label="start")
        ax.plot(t[-1, 1], t[-1, 0], "x", color="k", label="end")
    ax.set_xlabel("east y [m]")
    ax.set_ylabel("north x [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(trace.title)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def write_report(trace: MissionTrace, out_dir: Path, stem: str) -> tuple[Path, Path]:
    """Write ``<stem>.png`` and ``<stem>.html`` into ``out_dir``; returns both paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    png, page = out_dir / f"{stem}.png", out_dir / f"{stem}.html"
    _figure(trace, png)
    times = [t for t in (trace.track_t_ns[:1] + trace.track_t_ns[-1:]) if t]
    t0 = min([*times, *(s[0] for s in trace.states[:1])], default=0)
    t1 = max([*times, *(e[0] for e in trace.events[-1:])], default=t0)
    dur = state_durations(trace.states, t1)
    e = html.escape
    rows_s = "".join(f"<tr><td>{e(s)}</td><td>{v:.1f}</td></tr>" for s, v in dur.items())
    rows_e = "".join(
        f"<tr><td>{(t - t0) / NS_PER_S:.2f}</td><td>{e(src)}</td><td>{e(name)}</td>"
        f"<td>{e(why)}</td></tr>" for t, src, name, why in trace.events
    )
    notes = "".join(f"<li>{e(n)}</li>" for n in trace.notes)
    page.write_text(
        "<!doctype html><html><head><meta charset='utf-8'>"
        f"<title>{e(trace.title)}</title><style>body{{font-family:sans-serif;margin:2em}}"
        "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px;"
        "text-align:left;font-size:90%}</style></head><body>"
        f"<h1>{e(trace.title)}</h1><ul>"
        f"<li>written {_dt.datetime.now(_dt.UTC).isoformat(timespec='seconds')}</li>"
        f"<li>duration {(t1 - t0) / NS_PER_S:.1f} s on the daemon clock</li>"
        f"<li>distance travelled {trace.distance_m():.1f} m</li>"
        f"<li>{len(trace.paths_ned)} planned paths, {len(trace.events)} events</li>{notes}</ul>"
        f"<img src='{png.name}' alt='track, paths, map and pipe'>"
        "<h2>Time in each mission state [s]</h2><table><tr><th>state</th><th>s</th></tr>"
        f"{rows_s}</table><h2>Events</h2><table><tr><th>t [s]</th><th>source</th>"
        f"<th>event</th><th>reason</th></tr>{rows_e}</table></body></html>",
        encoding="utf-8",
    )
    return png, page


class MissionReportNode(Node):
    """Collects the mission trace from the bus; writes the report on stop."""

    name = "mission_report"
    boot_step = "ready"

    def __init__(self, ctx: NodeContext, title: str, out_dir: Path, track_period_s: float = 0.5,
                 cell_m: float = 0.5) -> None:
        super().__init__(ctx)
        self.trace = MissionTrace(title, cell_m=cell_m)
        self.out_dir = out_dir
        self.track_period_ns = int(track_period_s * NS_PER_S)
        self.written: tuple[Path, Path] | None = None
        self._subs = [ctx.bus.subscribe(t) for t in (ODOMETRY, EVENTS, MISSION_STATE, PATH,
                                                     OCCUPANCY)]
        from usm_autonomy.inspection.topics import PIPE_POINTS

        self._pipe = ctx.bus.subscribe(PIPE_POINTS)

    def _take(self) -> None:
        tr = self.trace
        odo, ev, st, path, occ = self._subs
        for o in odo.drain():
            if not tr.track_t_ns or o.t_ns - tr.track_t_ns[-1] >= self.track_period_ns:
                tr.track_t_ns.append(o.t_ns)
                tr.track_ned.append(np.asarray(o.p_m, dtype=np.float64).copy())
        for m in ev.drain():
            tr.events.append((m.t_ns, m.source, m.name, m.reason))
        for m in st.drain():
            tr.states.append((m.t_ns, m.state, m.trigger))
        for m in path.drain():
            tr.paths_ned.append(np.asarray(m.waypoints_ned, dtype=np.float64).copy())
        for u in occ.drain():
            c = np.asarray(u.centres_ned, dtype=np.float64).reshape(-1, 3)
            c = c[np.asarray(u.occupied, dtype=bool).reshape(-1)]
            c = c[np.argsort(c[:, 2], kind="stable")]  # shallowest first per column
            cols, first = np.unique(np.floor(c[:, :2] / tr.cell_m).astype(np.int64), axis=0,
                                    return_index=True)
            for (i, j), z in zip(cols.tolist(), c[first, 2].tolist(), strict=True):
                tr.occupied_xy[(i, j)] = min(tr.occupied_xy.get((i, j), math.inf), z)
        for m in self._pipe.drain():
            p = np.asarray(m.p_ned, dtype=np.float64).reshape(-1, 3)
            tr.pipe_ned.append(p[:: max(1, p.shape[0] // 50)].copy())

    async def run(self) -> None:
        while True:
            self._take()
            await asyncio.sleep(0.2)

    async def stop(self) -> None:
        self._take()
        if not any(st in ("DP", "MOVE") for _, st, _ in self.trace.states):
            self.log.info("no mission ran (never left IDLE): no report")
            return
        stem = "mission-" + _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
        try:
            self.written = await asyncio.to_thread(write_report, self.trace, self.out_dir, stem)
        except OSError as exc:
            self.log.error("mission report not written to %s: %s", self.out_dir, exc)
            return
        self.log.info("mission report: %s and %s", *self.written)


def report_nodes(cfg: object, ctx: NodeContext) -> list[Node]:
    """Daemon factory: a report for every mission that does something (not ``idle``)."""
    m = cfg.mission  # type: ignore[attr-defined]
    if m.kind == "idle" or not m.report_dir:
        return []
    rec = cfg.daemon.io.recording  # type: ignore[attr-defined]
    out = Path(rec.directory if rec.enabled else m.report_dir)
    title = (f"{m.name}: {m.kind} in {m.scenario}, localisation {m.localisation}, "
             f"perception {m.perception}")
    cell_m = cfg.daemon.mapping.resolution_m  # type: ignore[attr-defined]
    return [MissionReportNode(ctx, title, out, cell_m=cell_m)]

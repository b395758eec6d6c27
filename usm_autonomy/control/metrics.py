"""Path-following metrics of the simulation tests (thesis section 15.4.2).

Errors are measured against the path itself (with its tangent extensions past the ends, the
reference the controller uses there, remark E.4) in the level frame at the closest point:
cross-track = horizontal offset to starboard, vertical = offset along the remaining normal
(down for a level path). Per guided link (base link, head tip, tail tip): RMS, maximum,
steady-state maximum / mean / signed mean (steady state: t >= ``ss_start_s``), yaw error relative
to the path tangent's azimuth. Also: cross-track overshoot of the base link after it first
crosses the path, peak commanded yaw rate and joint rate, and the full-body deviation (largest
distance of any joint from the path) in steady state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from usm_autonomy.control.path import ROW_TAN, SplinePath
from usm_autonomy.control.projection import project_global, project_point

__all__ = [
    "ErrorStats",
    "LinkMetrics",
    "TrackLog",
    "TrackingMetrics",
    "compute_metrics",
    "format_metrics",
    "overshoot",
    "path_errors",
]

FloatArray = NDArray[np.float64]
_EXTEND_M = 1e3


@dataclass(frozen=True, eq=False)
class TrackLog:
    """Time series of a closed-loop run (positions NED, yaw angles of the link frames)."""

    t_s: FloatArray
    p_base: FloatArray
    p_head: FloatArray
    p_tail: FloatArray
    yaw_base: FloatArray
    yaw_head: FloatArray
    yaw_tail: FloatArray
    yaw_rate_cmd: FloatArray
    qdot_cmd: FloatArray
    joint_positions: FloatArray
    q: FloatArray


@dataclass(frozen=True)
class ErrorStats:
    """Statistics of one error signal (metres or radians)."""

    rms: float
    max: float
    ss_max: float
    ss_mean: float
    ss_bias: float

    @classmethod
    def of(cls, err: FloatArray, ss: NDArray[np.bool_]) -> ErrorStats:
        a = np.abs(err)
        tail = err[ss] if np.any(ss) else err[-1:]
        return cls(
            rms=float(np.sqrt(np.mean(err**2))),
            max=float(a.max()),
            ss_max=float(np.abs(tail).max()),
            ss_mean=float(np.abs(tail).mean()),
            ss_bias=float(tail.mean()),
        )


@dataclass(frozen=True)
class LinkMetrics:
    cross: ErrorStats
    vertical: ErrorStats
    yaw: ErrorStats

    @property
    def ss_distance_max(self) -> float:
        """Upper bound of the steady-state distance to the path."""
        return math.hypot(self.cross.ss_max, self.vertical.ss_max)


@dataclass(frozen=True)
class TrackingMetrics:
    base: LinkMetrics
    head: LinkMetrics
    tail: LinkMetrics
    overshoot_m: float
    peak_yaw_rate_rad_s: float
    peak_joint_rate_rad_s: float
    full_body_ss_max_m: float
    duration_s: float


def path_errors(path: SplinePath, points: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Closest-point parameters (T,) and level-frame errors (T, 3) of a trajectory.

    The first sample is projected globally, the rest warm-started from the previous one.
    """
    pts = np.asarray(points, dtype=float)
    lo, hi = (None, None) if path.closed else (-_EXTEND_M, path.length_m + _EXTEND_M)
    s = np.empty(len(pts))
    glo, ghi = (None, None) if path.closed else (0.0, path.length_m)
    res = project_global(path, pts[0], glo, ghi)
    s_prev = project_point(path, pts[0], res.s_m, lo, hi).s_m
    for i, p in enumerate(pts):
        s_prev = project_point(path, p, s_prev, lo, hi, max_step_m=1.0).s_m
        s[i] = s_prev
    rows = path.evaluate_many(s)
    t = rows[:, ROW_TAN]
    u = np.column_stack([-t[:, 1], t[:, 0], np.zeros(len(t))])
    nrm = np.linalg.norm(u, axis=1)
    vert = nrm < 1e-9
    u[vert] = [0.0, 1.0, 0.0]
    nrm[vert] = 1.0
    u /= nrm[:, None]
    v = np.cross(t, u)
    d = pts - rows[:, 0]
    e = np.column_stack(
        [np.einsum("ij,ij->i", d, t), np.einsum("ij,ij->i", d, u), np.einsum("ij,ij->i", d, v)]
    )
    return s, e


def _yaw_error(path: SplinePath, s: FloatArray, yaw: FloatArray) -> FloatArray:
    t = path.evaluate_many(s)[:, ROW_TAN]
    az = np.arctan2(t[:, 1], t[:, 0])
    return (az - yaw + np.pi) % (2.0 * np.pi) - np.pi


def overshoot(cross: FloatArray) -> float:
    """Largest excursion past the path after the first crossing (0 if it never crosses)."""
    if cross.size == 0 or abs(cross[0]) < 1e-9:
        return float(np.abs(cross).max()) if cross.size else 0.0
    sign = math.copysign(1.0, float(cross[0]))
    crossed = np.flatnonzero(sign * cross <= 0.0)
    if crossed.size == 0:
        return 0.0
    return float(max(0.0, -(sign * cross[crossed[0] :]).min()))


def compute_metrics(path: SplinePath, log: TrackLog, ss_start_s: float) -> TrackingMetrics:
    """All metrics of a run; steady state is t >= ``ss_start_s``."""
    ss = log.t_s >= ss_start_s
    links = {}
    base_cross = np.zeros(0)
    for name, pos, yaw in (
        ("base", log.p_base, log.yaw_base),
        ("head", log.p_head, log.yaw_head),
        ("tail", log.p_tail, log.yaw_tail),
    ):
        s, e = path_errors(path, pos)
        if name == "base":
            base_cross = e[:, 1]
        links[name] = LinkMetrics(
            ErrorStats.of(e[:, 1], ss), ErrorStats.of(e[:, 2], ss),
            ErrorStats.of(_yaw_error(path, s, yaw), ss),
        )
    full = 0.0
    if log.joint_positions.size and np.any(ss):
        for j in range(log.joint_positions.shape[1]):
            _, e = path_errors(path, log.joint_positions[ss, j])
            full = max(full, float(np.hypot(e[:, 1], e[:, 2]).max()))
    return TrackingMetrics(
        base=links["base"],
        head=links["head"],
        tail=links["tail"],
        overshoot_m=overshoot(base_cross),
        peak_yaw_rate_rad_s=float(np.abs(log.yaw_rate_cmd).max()),
        peak_joint_rate_rad_s=float(np.abs(log.qdot_cmd).max()) if log.qdot_cmd.size else 0.0,
        full_body_ss_max_m=full,
        duration_s=float(log.t_s[-1] - log.t_s[0]),
    )


def format_metrics(m: TrackingMetrics, title: str = "") -> str:
    """Plain-text table of the metrics (metres, degrees, rad/s)."""
    lines = [title] if title else []
    hdr = f"{'link':<6}{'signal':<10}{'rms':>9}{'max':>9}{'ss max':>9}{'ss mean':>9}{'ss bias':>9}"
    lines.append(hdr)
    lines.append("-" * len(hdr))
    for name, lm in (("base", m.base), ("head", m.head), ("tail", m.tail)):
        for sig, st, scale in (
            ("cross m", lm.cross, 1.0), ("vert m", lm.vertical, 1.0),
            ("yaw deg", lm.yaw, 180.0 / math.pi),
        ):
            lines.append(
                f"{name:<6}{sig:<10}{st.rms * scale:>9.4f}{st.max * scale:>9.4f}"
                f"{st.ss_max * scale:>9.4f}{st.ss_mean * scale:>9.4f}{st.ss_bias * scale:>9.4f}"
            )
    lines.append(
        f"overshoot {m.overshoot_m:.4f} m | peak yaw rate {m.peak_yaw_rate_rad_s:.3f} rad/s | "
        f"peak joint rate {m.peak_joint_rate_rad_s:.3f} rad/s | full-body ss max "
        f"{m.full_body_ss_max_m:.4f} m | {m.duration_s:.1f} s"
    )
    return "\n".join(lines)

"""Post-processing of planned paths: simplification, C2 smoothing, kinematic feasibility.

- ``shortcut`` removes superfluous waypoints (section 14.2.1, footnote 2) by greedy
  line-of-sight shortcuts under a segment-validity test.
- The C2 path is the natural cubic spline through the waypoints by chord length, reused from
  ``usm_autonomy.control.path.SplinePath`` (the same spline the path follower tracks).
- ``usm_curvature_limits`` evaluates eq. (12.3): the USM's links wrapped on a circle of curvature
  kappa subtend ``theta_i = 2 asin(kappa l_i / 2)`` each, joint i bends by
  ``(theta_i + theta_{i+1}) / 2`` (plus the end offset ``q_f`` at the head), and every joint must
  stay within its limit. Yaw joints bend the chain horizontally, pitch joints vertically, so the
  yaw limit uses the chords between consecutive yaw joints (the pitch joints between them
  straight) and the pitch limit likewise.
- ``feasibility`` is definition 12.1: the spline's horizontal and vertical curvature within the
  limits (and its torsion within an optional limit).
- ``allowance`` is the deviation of the spline from the piecewise-linear path (section 12.6);
  ``allowance_ok`` checks it pointwise against the path's clearance margin, which guarantees the
  spline stays collision-free when the margin is a Lipschitz lower bound.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from usm_autonomy.config.schema import VehicleFile
from usm_autonomy.control.path import ROW_POS, ROW_SCALARS, ROW_TAN, PathError, SplinePath

__all__ = [
    "CurvatureLimits",
    "FeasibilityReport",
    "chain_curvature_limit",
    "usm_curvature_limits",
    "shortcut",
    "dedupe",
    "densify",
    "fillet",
    "spline_through",
    "feasibility",
    "allowance",
    "point_segment_distance",
    "SmoothingError",
]

FloatArray = npt.NDArray[np.float64]


class SmoothingError(ValueError):
    """Waypoints that cannot be smoothed (too few distinct points, non-finite)."""


@dataclass(frozen=True)
class CurvatureLimits:
    """Curvature limits of the vehicle [1/m]; torsion limit inf when not constrained."""

    k_yaw_per_m: float
    k_pitch_per_m: float
    k_torsion_per_m: float = math.inf

    @property
    def k_min_per_m(self) -> float:
        return min(self.k_yaw_per_m, self.k_pitch_per_m)

    @property
    def min_turning_radius_m(self) -> float:
        """Radius of the tightest circle the vehicle can follow in any plane."""
        return 1.0 / self.k_min_per_m


def _joint_angles(kappa: float, chords: list[float], q_front: float) -> list[float]:
    th = [2.0 * math.asin(min(1.0, 0.5 * kappa * c)) for c in chords]
    angles = [q_front + 0.5 * th[0] + 0.5 * th[1]] if len(th) > 1 else []
    angles += [0.5 * (th[i] + th[i + 1]) for i in range(1, len(th) - 1)]
    return angles


def chain_curvature_limit(
    chords_m: list[float], q_max_rad: float, q_front_rad: float = 0.0
) -> float:
    """Largest curvature a chain of rigid chords can wrap with every joint within q_max.

    ``chords_m`` are the rigid lengths between consecutive joints of one axis (the first and
    last measured to the chain's ends); the head's end-effector offset ``q_front_rad`` is added
    to the first joint, as in eq. (12.3). Solved by bisection (the joint angles grow
    monotonically with kappa).
    """
    if len(chords_m) < 2 or min(chords_m) <= 0.0:
        raise ValueError("a chain needs at least two positive chord lengths")
    if not 0.0 < q_max_rad - q_front_rad:
        raise ValueError("the end-effector offset exceeds the joint limit")
    hi = 2.0 / max(chords_m)  # chords of a full half-circle
    if max(_joint_angles(hi, chords_m, q_front_rad)) <= q_max_rad:
        return hi
    lo = 0.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if max(_joint_angles(mid, chords_m, q_front_rad)) <= q_max_rad:
            lo = mid
        else:
            hi = mid
    return lo


def _axis_chords(links: list[float], axes: list[str], which: str) -> list[float]:
    pos = np.concatenate([[0.0], np.cumsum(links)])
    joints = [pos[i + 1] for i, a in enumerate(axes) if a == which]
    if not joints:
        return []
    marks = [0.0, *joints, float(pos[-1])]
    return [b - a for a, b in zip(marks[:-1], marks[1:], strict=True)]


def usm_curvature_limits(
    vehicle: VehicleFile, q_front_rad: float = 0.0, k_torsion_per_m: float = math.inf
) -> CurvatureLimits:
    """Eq. (12.3) for the configured USM: horizontal (yaw) and vertical (pitch) limits."""
    links = list(vehicle.link_lengths_m)
    axes = list(vehicle.joint_axes)
    out = []
    for which in ("yaw", "pitch"):
        chords = _axis_chords(links, axes, which)
        if len(chords) < 2:
            out.append(0.0)  # no joint of this axis: the chain cannot bend that way
        else:
            out.append(chain_curvature_limit(chords, vehicle.joint_limit_rad, q_front_rad))
    return CurvatureLimits(out[0], out[1], k_torsion_per_m)


def dedupe(points: npt.ArrayLike, min_spacing_m: float = 0.01) -> FloatArray:
    """Drop points closer than ``min_spacing_m`` to the previously kept one."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if p.shape[0] == 0:
        return p
    keep = [0]
    for i in range(1, p.shape[0]):
        if np.linalg.norm(p[i] - p[keep[-1]]) >= min_spacing_m:
            keep.append(i)
    if len(keep) > 1 and np.linalg.norm(p[-1] - p[keep[-1]]) > 0 and keep[-1] != p.shape[0] - 1:
        keep[-1] = p.shape[0] - 1  # always end on the goal
    return p[keep]


def shortcut(
    points: npt.ArrayLike, segment_ok: Callable[[FloatArray, FloatArray], bool]
) -> FloatArray:
    """Greedy simplification: from each kept vertex jump to the farthest visible one."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if p.shape[0] <= 2:
        return p.copy()
    out = [p[0]]
    i = 0
    n = p.shape[0]
    while i < n - 1:
        j = n - 1
        while j > i + 1 and not segment_ok(p[i], p[j]):
            j -= 1
        out.append(p[j])
        i = j
    return np.asarray(out)


def densify(points: npt.ArrayLike, max_spacing_m: float) -> FloatArray:
    """Insert points so no segment is longer than ``max_spacing_m``."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = [p[:1]]
    for a, b in zip(p[:-1], p[1:], strict=True):
        k = max(1, int(math.ceil(np.linalg.norm(b - a) / max_spacing_m)))
        t = np.arange(1, k + 1)[:, None] / k
        out.append(a + t * (b - a))
    return np.concatenate(out)


def fillet(points: npt.ArrayLike, radius_m: float, spacing_m: float) -> FloatArray:
    """Round every corner of a polyline with a circular arc of ``radius_m`` (G1, curvature
    1/radius), sampled every ``spacing_m``; each arc's tangent length is capped at half of the
    adjacent legs (a tighter arc then). Used to give R^3 paths a bounded curvature before the
    spline (section 12.6: arcs keep the allowance small)."""
    p = dedupe(points)
    if p.shape[0] < 3:
        return p.copy()
    out = [p[:1]]
    legs = np.linalg.norm(np.diff(p, axis=0), axis=1)
    for i in range(1, p.shape[0] - 1):
        u1 = (p[i] - p[i - 1]) / legs[i - 1]
        u2 = (p[i + 1] - p[i]) / legs[i]
        phi = math.acos(float(np.clip(u1 @ u2, -1.0, 1.0)))
        if phi < 1e-3:
            out.append(p[i : i + 1])
            continue
        t = min(radius_m * math.tan(0.5 * phi), 0.5 * legs[i - 1], 0.5 * legs[i])
        r = t / math.tan(0.5 * phi)
        a = p[i] - t * u1
        bis = u2 - u1
        bis /= np.linalg.norm(bis)
        c = p[i] + (r / math.cos(0.5 * phi)) * bis
        e1 = (a - c) / np.linalg.norm(a - c)
        e2 = u1  # the arc starts along the incoming leg
        n = max(2, int(math.ceil(r * phi / spacing_m)) + 1)
        th = np.linspace(0.0, phi, n)
        out.append(c + r * (np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2))
    out.append(p[-1:])
    return dedupe(np.concatenate(out))


def spline_through(waypoints: npt.ArrayLike) -> SplinePath:
    """The natural cubic (C2) spline through the waypoints, by arc length."""
    p = dedupe(waypoints)
    if p.shape[0] < 2:
        raise SmoothingError("smoothing needs at least two distinct waypoints")
    try:
        return SplinePath(p)
    except PathError as exc:
        raise SmoothingError(str(exc)) from None


@dataclass(frozen=True)
class FeasibilityReport:
    """Definition 12.1 on a sampled spline."""

    feasible: bool
    kappa_max_per_m: float
    kappa_yaw_max_per_m: float
    kappa_pitch_max_per_m: float
    torsion_max_per_m: float
    limits: CurvatureLimits
    s_worst_m: float
    reason: str = ""


def feasibility(
    path: SplinePath, limits: CurvatureLimits, spacing_m: float = 0.1
) -> FeasibilityReport:
    """Curvature (split into yaw/pitch parts) and torsion of the spline against the limits."""
    s, rows = path.sample(spacing_m)
    kappa = rows[:, ROW_SCALARS, 0]
    tau = rows[:, ROW_SCALARS, 1]
    kh, kv = path.curvature_components(spacing_m)
    kh = np.abs(kh)
    kv = np.abs(kv)
    # torsion is ill-defined where the curve is (nearly) straight
    bent = kappa > 1e-3
    tau_max = float(np.max(np.abs(tau[bent]))) if np.any(bent) else 0.0
    ratio = np.maximum(kh / max(limits.k_yaw_per_m, 1e-12), kv / max(limits.k_pitch_per_m, 1e-12))
    worst = int(np.argmax(ratio))
    problems = []
    if kh.max() > limits.k_yaw_per_m:
        problems.append(f"horizontal curvature {kh.max():.3f} > {limits.k_yaw_per_m:.3f} 1/m")
    if kv.max() > limits.k_pitch_per_m:
        problems.append(f"vertical curvature {kv.max():.3f} > {limits.k_pitch_per_m:.3f} 1/m")
    if tau_max > limits.k_torsion_per_m:
        problems.append(f"torsion {tau_max:.3f} > {limits.k_torsion_per_m:.3f} 1/m")
    return FeasibilityReport(
        feasible=not problems,
        kappa_max_per_m=float(kappa.max()),
        kappa_yaw_max_per_m=float(kh.max()),
        kappa_pitch_max_per_m=float(kv.max()),
        torsion_max_per_m=tau_max,
        limits=limits,
        s_worst_m=float(s[worst]),
        reason="; ".join(problems),
    )


def point_segment_distance(
    q: npt.ArrayLike, polyline: npt.ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Distance of each point q (M, 3) to a polyline (N, 3) and the nearest polyline points."""
    qq = np.asarray(q, dtype=np.float64).reshape(-1, 3)
    p = np.asarray(polyline, dtype=np.float64).reshape(-1, 3)
    if p.shape[0] == 1:
        d = np.linalg.norm(qq - p[0], axis=1)
        return d, np.repeat(p[:1], qq.shape[0], axis=0)
    a = p[:-1]
    ab = p[1:] - a
    ll = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    best_d = np.full(qq.shape[0], np.inf)
    best_p = np.zeros_like(qq)
    for k in range(0, qq.shape[0], 2048):
        qs = qq[k : k + 2048]
        t = np.clip(np.einsum("mij,ij->mi", qs[:, None, :] - a[None], ab) / ll, 0.0, 1.0)
        proj = a[None] + t[..., None] * ab[None]
        d = np.linalg.norm(qs[:, None, :] - proj, axis=2)
        j = np.argmin(d, axis=1)
        best_d[k : k + 2048] = d[np.arange(qs.shape[0]), j]
        best_p[k : k + 2048] = proj[np.arange(qs.shape[0]), j]
    return best_d, best_p


def allowance(
    path: SplinePath, polyline: npt.ArrayLike, spacing_m: float = 0.1
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Allowance alpha of the spline: (samples, tangents, alpha per sample, nearest points)."""
    _, rows = path.sample(spacing_m)
    pts = rows[:, ROW_POS].copy()
    tans = rows[:, ROW_TAN].copy()
    d, near = point_segment_distance(pts, polyline)
    return pts, tans, d, near

"""Projection of a point onto the path: Newton's method with line search (thesis appendix E).

The closest-point problem (E.2), min_s f(s) = |p - X(s)|^2, is solved by the Newton step of
lemma E.1,

    ds = <X', p - X> / (<X', X'> - <X'', p - X>),

scaled by alpha^i (backtracking, theorem E.1) until the squared distance decreases. Where the
second derivative is not positive (the point beyond the centre of curvature, remark E.2) the
step falls back to the gradient step <X', p - X> / <X', X'>, which is always a descent direction.
Iterates are warm-started from the previous parameter and confined to a window [s_lo, s_hi]:

- open path: a window reaching past [0, L] projects onto the tangent extensions; a window inside
  [0, L] stops at the path end, the end being the reference point (remark E.4);
- closed path: the parameter is kept unwrapped (any real s), evaluation wraps it, so a Newton step
  crosses the start/end seam without special cases (remark E.3);
- end-effectors: the window is a band around the base link's parameter plus the nominal offset
  of the tip along the chain (figure 15.4 ambiguity).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from usm_autonomy.control.path import ROW_POS, SplinePath, _eval_point

__all__ = [
    "ProjectionResult",
    "end_effector_window",
    "project_global",
    "project_point",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ProjectionResult:
    """Result of a projection: parameter, distance, Newton iterations, convergence flags."""

    s_m: float
    distance_m: float
    iterations: int
    converged: bool
    at_bound: bool


@numba.njit(cache=True, nogil=True)
def _project_kernel(
    p: FloatArray,
    s0: float,
    s_lo: float,
    s_hi: float,
    tol: float,
    max_iter: int,
    alpha: float,
    max_step: float,
    breaks: FloatArray,
    coef: FloatArray,
    s_nodes: FloatArray,
    t_nodes: FloatArray,
    m_nodes: FloatArray,
    seg_nodes: NDArray[np.int64],
    x_nodes: FloatArray,
    tan_nodes: FloatArray,
    u_nodes: FloatArray,
    length: float,
    closed: bool,
    roll_rate: float,
    out: FloatArray,
) -> tuple[float, float, int, bool]:
    """Windowed Newton projection; leaves the geometry at the result in ``out`` (6, 3)."""
    s = min(max(s0, s_lo), s_hi)
    _eval_point(
        s, breaks, coef, s_nodes, t_nodes, m_nodes, seg_nodes, x_nodes, tan_nodes, u_nodes,
        length, closed, roll_rate, out,
    )
    trial = np.empty((6, 3))
    r = p - out[0]
    f = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
    converged = False
    it = 0
    while it < max_iter:
        it += 1
        d1 = out[1]
        d2 = out[2]
        g = d1[0] * r[0] + d1[1] * r[1] + d1[2] * r[2]
        vv = d1[0] * d1[0] + d1[1] * d1[1] + d1[2] * d1[2]
        h = vv - (d2[0] * r[0] + d2[1] * r[1] + d2[2] * r[2])
        if h > 1e-6 * vv:
            step = g / h  # lemma E.1
        else:
            step = g / vv  # remark E.2: f'' <= 0, take the gradient step
        if step > max_step:
            step = max_step
        elif step < -max_step:
            step = -max_step
        a = 1.0
        accepted = False
        s_new = s
        f_new = f
        while a > 1e-8:
            s_new = min(max(s + a * step, s_lo), s_hi)
            _eval_point(
                s_new, breaks, coef, s_nodes, t_nodes, m_nodes, seg_nodes, x_nodes, tan_nodes,
                u_nodes, length, closed, roll_rate, trial,
            )
            rn = p - trial[0]
            f_new = rn[0] * rn[0] + rn[1] * rn[1] + rn[2] * rn[2]
            if f_new <= f:
                accepted = True
                break
            a *= alpha  # theorem E.1: scale the Newton step by alpha^i
        if not accepted or abs(s_new - s) <= tol:
            if accepted:
                s = s_new
                f = f_new
                out[:] = trial
            converged = True
            break
        s = s_new
        f = f_new
        out[:] = trial
        r = p - out[0]
    return s, math.sqrt(f), it, converged


def _bounds(path: SplinePath, s_lo: float | None, s_hi: float | None) -> tuple[float, float]:
    if path.closed:
        lo = -math.inf if s_lo is None else float(s_lo)
        hi = math.inf if s_hi is None else float(s_hi)
    else:
        lo = 0.0 if s_lo is None else float(s_lo)
        hi = path.length_m if s_hi is None else float(s_hi)
    if not lo <= hi:
        raise ValueError(f"projection window [{lo}, {hi}] is empty")
    return lo, hi


def project_point(
    path: SplinePath,
    point: ArrayLike,
    s0: float,
    s_lo: float | None = None,
    s_hi: float | None = None,
    *,
    tol_m: float = 1e-9,
    max_iter: int = 30,
    alpha: float = 0.5,
    max_step_m: float | None = None,
    out: FloatArray | None = None,
) -> ProjectionResult:
    """Local projection of ``point`` onto ``path`` started at ``s0`` (lemma E.1, theorem E.1).

    The default window is [0, L] on an open path and unbounded on a closed one. ``max_step_m``
    bounds a single Newton step (default: a quarter of the path length) so that a warm-started
    search cannot jump to a distant branch. ``out`` (6, 3), if given, receives the geometry at the
    result (rows as :meth:`SplinePath.evaluate_into`).
    """
    p = np.ascontiguousarray(point, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)) or not math.isfinite(s0):
        raise ValueError("projection needs a finite point (3,) and a finite start parameter")
    lo, hi = _bounds(path, s_lo, s_hi)
    buf = np.zeros((6, 3)) if out is None else out
    step = 0.25 * path.length_m if max_step_m is None else float(max_step_m)
    s, dist, it, conv = _project_kernel(
        p, float(s0), lo, hi, tol_m, max_iter, alpha, step, *path.kernel_args, buf
    )
    at_bound = (s <= lo + tol_m) or (s >= hi - tol_m)
    return ProjectionResult(s, dist, it, conv, at_bound)


def project_global(
    path: SplinePath,
    point: ArrayLike,
    s_lo: float | None = None,
    s_hi: float | None = None,
    *,
    spacing_m: float = 0.1,
    out: FloatArray | None = None,
) -> ProjectionResult:
    """Projection without a warm start: dense sampling of the window, then Newton refinement.

    Used to initialise the base link's parameter and after a path change. On a closed path with
    no window the whole loop [0, L) is searched.
    """
    p = np.asarray(point, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError("projection needs a finite point (3,)")
    lo, hi = _bounds(path, s_lo, s_hi)
    if path.closed and not (math.isfinite(lo) and math.isfinite(hi)):
        lo, hi = 0.0, path.length_m
        wlo, whi = -math.inf, math.inf
    else:
        wlo, whi = lo, hi
    n = max(3, math.ceil((hi - lo) / spacing_m) + 1)
    s = np.linspace(lo, hi, n)
    rows = path.evaluate_many(s)
    d2 = np.sum((rows[:, ROW_POS] - p) ** 2, axis=1)
    k = int(np.argmin(d2))
    return project_point(
        path, p, float(s[k]), wlo, whi, max_step_m=2.0 * (hi - lo) / (n - 1), out=out
    )


def end_effector_window(
    s_base_m: float, offset_m: float, fraction: float
) -> tuple[float, float]:
    """Window [lo, hi] for a tip nominally ``offset_m`` ahead (+) or behind (-) the base.

    The window is ``offset_m * (1 -/+ fraction)`` around ``s_base_m``, which keeps a tip's
    projection on the branch of the path next to the base link (figure 15.4).
    """
    a = s_base_m + offset_m * (1.0 - fraction)
    b = s_base_m + offset_m * (1.0 + fraction)
    return (a, b) if a <= b else (b, a)


"""C2 path through 3-D waypoints, parameterised by arc length (thesis section 15.2.3, 12.6).

The path is the natural cubic spline (periodic for closed paths) through the waypoints with
chord-length parameter t. A monotone table t(s), built by Gauss-Legendre quadrature of |P'(t)| and
interpolated by cubic Hermite polynomials (slope dt/ds = 1 / |P'(t)|), maps arc length s to t, so
every query lies exactly on the spline and all geometry (tangent, curvature, torsion) is that of
the spline itself. Frames:

- Frenet frame (t, n, b) of eq. (15.7), undefined where kappa = 0 (there n is replaced by the
  adapted-frame normal u).
- Rotation-minimising adapted frame (t, u, v) of eqs. (15.8)-(15.11), built by double reflection
  (Wang, Juttler, Zheng, Liu 2008) on the table nodes and evaluated between nodes by the same
  reflection, so it is continuous; its angular rate per unit arc length is kappa b (eq. (15.11)).
  The start frame is level (u horizontal, starboard). On closed paths the holonomy angle is
  spread linearly along the loop so the frame closes.
- Level frame (t, u_h, v_h), u_h horizontal: used to report cross-track / vertical errors and to
  split curvature into its yaw and pitch parts for the USM feasibility check, eq. (12.3).

Outside [0, L] an open path is extended along its end tangents (natural end conditions give zero
curvature there, so the extension is C2; remark E.4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline
from scipy.spatial import cKDTree

__all__ = ["PathError", "PathKernelArgs", "PathPoint", "SplinePath"]

FloatArray = NDArray[np.float64]
#: breaks, coef, s/t/slope/segment tables, node positions, tangents, normals, L, closed, roll rate
PathKernelArgs = tuple[
    FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, NDArray[np.int64], FloatArray,
    FloatArray, FloatArray, float, bool, float,
]
_GL_X, _GL_W = np.polynomial.legendre.leggauss(6)

# Rows of the evaluation buffer written by ``_eval_point``.
ROW_POS, ROW_TAN, ROW_D2, ROW_U, ROW_V, ROW_SCALARS = range(6)


class PathError(ValueError):
    """Waypoints do not define a usable path (too few, repeated, non-finite, singular)."""


@dataclass(frozen=True, eq=False)
class PathPoint:
    """Geometry of the path at arc length ``s_m`` (all vectors in NED)."""

    s_m: float
    position: FloatArray
    tangent: FloatArray
    curvature_vector: FloatArray
    u: FloatArray
    v: FloatArray
    curvature: float
    torsion: float

    @property
    def rmaf(self) -> FloatArray:
        """Rotation-minimising adapted frame, columns (t, u, v)."""
        return np.column_stack([self.tangent, self.u, self.v])


@numba.njit(cache=True, nogil=True)
def _eval_point(
    s: float,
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
) -> None:
    """Fill ``out`` (6, 3): position, unit tangent, d2X/ds2, u, v, (kappa, tau, s_wrapped)."""
    kn = s_nodes.size
    if closed:
        s = s - length * math.floor(s / length)
    extra = 0.0
    if not closed and s < 0.0:
        extra = s
        s = 0.0
    elif not closed and s > length:
        extra = s - length
        s = length
    # Table interval k with s_nodes[k] <= s <= s_nodes[k + 1].
    lo, hi = 0, kn - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if s_nodes[mid] <= s:
            lo = mid
        else:
            hi = mid
    k = lo
    h = s_nodes[k + 1] - s_nodes[k]
    w = (s - s_nodes[k]) / h
    w2 = w * w
    w3 = w2 * w
    t = (
        (2.0 * w3 - 3.0 * w2 + 1.0) * t_nodes[k]
        + (w3 - 2.0 * w2 + w) * h * m_nodes[k]
        + (-2.0 * w3 + 3.0 * w2) * t_nodes[k + 1]
        + (w3 - w2) * h * m_nodes[k + 1]
    )
    i = seg_nodes[k]
    tau = t - breaks[i]
    p0 = np.empty(3)
    p1 = np.empty(3)
    p2 = np.empty(3)
    p3 = np.empty(3)
    for j in range(3):
        a0, a1, a2, a3 = coef[i, 0, j], coef[i, 1, j], coef[i, 2, j], coef[i, 3, j]
        p0[j] = a0 + tau * (a1 + tau * (a2 + tau * a3))
        p1[j] = a1 + tau * (2.0 * a2 + 3.0 * tau * a3)
        p2[j] = 2.0 * a2 + 6.0 * tau * a3
        p3[j] = 6.0 * a3
    speed = math.sqrt(p1[0] ** 2 + p1[1] ** 2 + p1[2] ** 2)
    tan = p1 / speed
    dot = p2[0] * tan[0] + p2[1] * tan[1] + p2[2] * tan[2]
    d2 = (p2 - dot * tan) / (speed * speed)
    cx = p1[1] * p2[2] - p1[2] * p2[1]
    cy = p1[2] * p2[0] - p1[0] * p2[2]
    cz = p1[0] * p2[1] - p1[1] * p2[0]
    cc = cx * cx + cy * cy + cz * cz
    kappa = math.sqrt(cc) / speed**3
    torsion = 0.0
    if cc > 1e-18:
        torsion = (cx * p3[0] + cy * p3[1] + cz * p3[2]) / cc
    # Double reflection from node k to s (Wang et al. 2008).
    v1 = p0 - x_nodes[k]
    c1 = v1[0] ** 2 + v1[1] ** 2 + v1[2] ** 2
    r_l = u_nodes[k].copy()
    t_l = tan_nodes[k].copy()
    if c1 > 1e-24:
        f = 2.0 / c1
        r_l -= f * (v1[0] * r_l[0] + v1[1] * r_l[1] + v1[2] * r_l[2]) * v1
        t_l -= f * (v1[0] * t_l[0] + v1[1] * t_l[1] + v1[2] * t_l[2]) * v1
    v2 = tan - t_l
    c2 = v2[0] ** 2 + v2[1] ** 2 + v2[2] ** 2
    u = r_l
    if c2 > 1e-24:
        u = r_l - (2.0 / c2) * (v2[0] * r_l[0] + v2[1] * r_l[1] + v2[2] * r_l[2]) * v2
    # Re-orthonormalise against the tangent.
    ud = u[0] * tan[0] + u[1] * tan[1] + u[2] * tan[2]
    u = u - ud * tan
    u = u / math.sqrt(u[0] ** 2 + u[1] ** 2 + u[2] ** 2)
    v = np.empty(3)
    v[0] = tan[1] * u[2] - tan[2] * u[1]
    v[1] = tan[2] * u[0] - tan[0] * u[2]
    v[2] = tan[0] * u[1] - tan[1] * u[0]
    if roll_rate != 0.0:
        ang = roll_rate * s
        ca, sa = math.cos(ang), math.sin(ang)
        u_r = ca * u + sa * v
        v = -sa * u + ca * v
        u = u_r
    if extra != 0.0:
        p0 = p0 + extra * tan
        d2 = np.zeros(3)
        kappa = 0.0
        torsion = 0.0
    out[0] = p0
    out[1] = tan
    out[2] = d2
    out[3] = u
    out[4] = v
    out[5, 0] = kappa
    out[5, 1] = torsion
    out[5, 2] = s + extra


@numba.njit(cache=True, nogil=True)
def _eval_many(
    s_arr: FloatArray,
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
) -> None:
    """Vectorised :func:`_eval_point`: ``out`` is (len(s_arr), 6, 3)."""
    for n in range(s_arr.size):
        _eval_point(
            s_arr[n], breaks, coef, s_nodes, t_nodes, m_nodes, seg_nodes, x_nodes, tan_nodes,
            u_nodes, length, closed, roll_rate, out[n],
        )


@numba.njit(cache=True, nogil=True, inline="always")
def _dot3(a: FloatArray, b: FloatArray) -> float:
    return float(a[0] * b[0] + a[1] * b[1] + a[2] * b[2])


@numba.njit(cache=True, nogil=True)
def _transport_nodes(x: FloatArray, tan: FloatArray, u0: FloatArray) -> FloatArray:
    """Rotation-minimising normal u at every node by double reflection."""
    n = x.shape[0]
    u = np.empty((n, 3))
    u[0] = u0
    for i in range(n - 1):
        v1 = x[i + 1] - x[i]
        c1 = _dot3(v1, v1)
        r_l = u[i] - (2.0 / c1) * _dot3(v1, u[i]) * v1
        t_l = tan[i] - (2.0 / c1) * _dot3(v1, tan[i]) * v1
        v2 = tan[i + 1] - t_l
        c2 = _dot3(v2, v2)
        nxt = r_l
        if c2 > 1e-24:
            nxt = r_l - (2.0 / c2) * _dot3(v2, r_l) * v2
        nxt = nxt - _dot3(nxt, tan[i + 1]) * tan[i + 1]
        u[i + 1] = nxt / math.sqrt(_dot3(nxt, nxt))
    return u


def _level_normal(tangent: FloatArray) -> FloatArray:
    """Horizontal unit vector to starboard of ``tangent`` (NED), or east if it is vertical."""
    u = np.array([-tangent[1], tangent[0], 0.0])
    n = float(np.hypot(u[0], u[1]))
    if n < 1e-9:
        return np.array([0.0, 1.0, 0.0])
    return u / n


class SplinePath:
    """Arc-length parameterised natural cubic spline through 3-D waypoints (NED, metres).

    ``closed=True`` builds a periodic spline that returns to the first waypoint (a repeated final
    waypoint equal to the first is accepted and dropped). Raises :class:`PathError` for fewer
    than two waypoints (three for a closed path), non-finite values, or waypoints closer than
    ``min_spacing_m`` to each other.
    """

    def __init__(
        self,
        waypoints_ned: ArrayLike,
        *,
        closed: bool = False,
        min_spacing_m: float = 1e-3,
        max_node_spacing_m: float = 0.05,
    ) -> None:
        try:
            pts = np.array(waypoints_ned, dtype=float)
        except (TypeError, ValueError) as exc:
            raise PathError(f"waypoints are not a numeric (n, 3) array: {exc}") from exc
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise PathError(f"waypoints must have shape (n, 3), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise PathError("waypoints contain NaN or infinite values")
        if closed and pts.shape[0] >= 2 and np.linalg.norm(pts[0] - pts[-1]) < min_spacing_m:
            pts = pts[:-1]
        need = 3 if closed else 2
        if pts.shape[0] < need:
            raise PathError(f"a {'closed' if closed else 'open'} path needs >= {need} waypoints")
        pairs = sorted(cKDTree(pts).query_pairs(min_spacing_m))
        if pairs:
            i, j = pairs[0]
            raise PathError(
                f"repeated waypoints {i} and {j} (closer than {min_spacing_m} m)"
                + ("; use closed=True for a loop" if (i, j) == (0, pts.shape[0] - 1) else "")
            )
        self._waypoints = pts.copy()
        self._closed = bool(closed)
        ext = np.vstack([pts, pts[:1]]) if closed else pts
        t = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ext, axis=0), axis=1))])
        spline = CubicSpline(t, ext, bc_type="periodic" if closed else "natural")
        # scipy: c[k, i] multiplies (t - t_i)^(3 - k); ours: coef[i, k] multiplies (t - t_i)^k.
        coef = np.ascontiguousarray(np.transpose(spline.c[::-1], (1, 0, 2)))
        t_nodes, seg_nodes = self._subdivide(t, max_node_spacing_m)
        speed_nodes = np.linalg.norm(spline(t_nodes, 1), axis=1)
        a, b = t_nodes[:-1], t_nodes[1:]
        mid, half = 0.5 * (a + b), 0.5 * (b - a)
        tq = mid[:, None] + half[:, None] * _GL_X[None, :]
        speed_q = np.linalg.norm(spline(tq.reshape(-1), 1), axis=1).reshape(tq.shape)
        if min(speed_nodes.min(), speed_q.min()) < 1e-3:
            raise PathError("the spline through these waypoints is not regular (cusp)")
        ds = half * (speed_q @ _GL_W)
        s_nodes = np.concatenate([[0.0], np.cumsum(ds)])
        self._length = float(s_nodes[-1])
        x_nodes = spline(t_nodes)
        tan_nodes = spline(t_nodes, 1) / speed_nodes[:, None]
        x_nodes = np.ascontiguousarray(x_nodes)
        tan_nodes = np.ascontiguousarray(tan_nodes)
        u_nodes = _transport_nodes(x_nodes, tan_nodes, _level_normal(tan_nodes[0]))
        roll_rate = 0.0
        if closed:
            # Holonomy: angle from the transported u back to the start u about t_0.
            u_end, u_0, t_0 = u_nodes[-1], u_nodes[0], tan_nodes[0]
            ang = math.atan2(float(np.cross(u_end, u_0) @ t_0), float(u_end @ u_0))
            roll_rate = ang / self._length
        self._args: PathKernelArgs = (
            np.ascontiguousarray(t),
            coef,
            s_nodes,
            t_nodes,
            1.0 / speed_nodes,
            seg_nodes,
            np.ascontiguousarray(x_nodes),
            np.ascontiguousarray(tan_nodes),
            u_nodes,
            self._length,
            self._closed,
            float(roll_rate),
        )
        self._roll_rate = float(roll_rate)
        self._buf = np.zeros((1, 6, 3))
        self._sbuf = np.zeros(1)
        self._node_s = s_nodes

    @staticmethod
    def _subdivide(t: FloatArray, max_spacing: float) -> tuple[FloatArray, NDArray[np.int64]]:
        nodes: list[FloatArray] = []
        segs: list[NDArray[np.int64]] = []
        for i in range(t.size - 1):
            m = max(4, math.ceil((t[i + 1] - t[i]) / max_spacing))
            nodes.append(np.linspace(t[i], t[i + 1], m, endpoint=False))
            segs.append(np.full(m, i, dtype=np.int64))
        nodes.append(t[-1:])
        segs.append(np.array([t.size - 2], dtype=np.int64))
        return np.concatenate(nodes), np.concatenate(segs)

    # ------------------------------------------------------------------ properties
    @property
    def length_m(self) -> float:
        return self._length

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def waypoints(self) -> FloatArray:
        return self._waypoints.copy()

    @property
    def kernel_args(self) -> PathKernelArgs:
        """Arrays passed to the Numba kernels (read-only use)."""
        return self._args

    @property
    def frame_roll_rate(self) -> float:
        """Tangential rate (rad/m) added to close the adapted frame on a closed path."""
        return self._roll_rate

    # ------------------------------------------------------------------ evaluation
    def wrap(self, s_m: float) -> float:
        """Arc length mapped into [0, L) on a closed path; unchanged on an open path."""
        if self._closed:
            return s_m - self._length * math.floor(s_m / self._length)
        return s_m

    def evaluate_into(self, s_m: float, out: FloatArray) -> None:
        """Raw evaluation into ``out`` (6, 3); see ``ROW_*`` for the rows (hot-loop use)."""
        self._sbuf[0] = s_m
        _eval_many(self._sbuf, *self._args, out.reshape(1, 6, 3))

    def evaluate_many(self, s_m: ArrayLike) -> FloatArray:
        """(n, 6, 3) rows position, tangent, d2X/ds2, u, v, (kappa, tau, s) for each s."""
        s = np.ascontiguousarray(np.atleast_1d(np.asarray(s_m, dtype=float)))
        out = np.zeros((s.size, 6, 3))
        _eval_many(s, *self._args, out)
        return out

    def evaluate(self, s_m: float) -> PathPoint:
        """Full geometry at arc length ``s_m``."""
        out = self.evaluate_many([s_m])[0]
        return PathPoint(
            s_m=float(s_m),
            position=out[ROW_POS].copy(),
            tangent=out[ROW_TAN].copy(),
            curvature_vector=out[ROW_D2].copy(),
            u=out[ROW_U].copy(),
            v=out[ROW_V].copy(),
            curvature=float(out[ROW_SCALARS, 0]),
            torsion=float(out[ROW_SCALARS, 1]),
        )

    def position(self, s_m: float) -> FloatArray:
        return np.array(self.evaluate_many([s_m])[0, ROW_POS])

    def tangent(self, s_m: float) -> FloatArray:
        return np.array(self.evaluate_many([s_m])[0, ROW_TAN])

    def curvature(self, s_m: float) -> float:
        return float(self.evaluate_many([s_m])[0, ROW_SCALARS, 0])

    def torsion(self, s_m: float) -> float:
        return float(self.evaluate_many([s_m])[0, ROW_SCALARS, 1])

    def frenet_frame(self, s_m: float) -> FloatArray:
        """Frenet frame, columns (t, n, b) of eq. (15.7); n := u where the curvature vanishes."""
        out = self.evaluate_many([s_m])[0]
        t, d2 = out[ROW_TAN], out[ROW_D2]
        k = float(np.linalg.norm(d2))
        n = d2 / k if k > 1e-9 else out[ROW_U]
        return np.column_stack([t, n, np.cross(t, n)])

    def rmaf_frame(self, s_m: float) -> FloatArray:
        """Rotation-minimising adapted frame, columns (t, u, v) of eq. (15.8)."""
        out = self.evaluate_many([s_m])[0]
        return np.column_stack([out[ROW_TAN], out[ROW_U], out[ROW_V]])

    def frame_angular_rate(self, s_m: float) -> FloatArray:
        """Angular velocity of the adapted frame per metre of arc, kappa b (eq. (15.11))."""
        out = self.evaluate_many([s_m])[0]
        w: FloatArray = np.cross(out[ROW_TAN], out[ROW_D2]) + self._roll_rate * out[ROW_TAN]
        return w

    def level_frame(self, s_m: float) -> FloatArray:
        """Columns (t, u_h, v_h) with u_h horizontal to starboard (error reporting frame)."""
        t = self.tangent(s_m)
        u = _level_normal(t)
        return np.column_stack([t, u, np.cross(t, u)])

    def sample(self, spacing_m: float | None = None) -> tuple[FloatArray, FloatArray]:
        """Arc lengths (n,) and evaluation rows (n, 6, 3) covering [0, L]."""
        if spacing_m is None:
            s = np.union1d(self._node_s, 0.5 * (self._node_s[1:] + self._node_s[:-1]))
        else:
            s = np.linspace(0.0, self._length, max(2, math.ceil(self._length / spacing_m) + 1))
        return s, self.evaluate_many(s)

    def curvature_components(self, spacing_m: float | None = None) -> tuple[FloatArray, FloatArray]:
        """Horizontal (yaw) and vertical (pitch) parts of the curvature vector along the path.

        With roll held at zero, yaw joints bend the chain about the vertical and pitch joints
        about the horizontal normal: kappa_h = d2X . u_h, kappa_v = d2X . v_h.
        """
        _, rows = self.sample(spacing_m)
        t, d2 = rows[:, ROW_TAN], rows[:, ROW_D2]
        u = np.column_stack([-t[:, 1], t[:, 0], np.zeros(len(t))])
        nrm = np.linalg.norm(u, axis=1)
        vertical = nrm < 1e-9
        u[vertical] = np.array([0.0, 1.0, 0.0])
        nrm[vertical] = 1.0
        u /= nrm[:, None]
        v = np.cross(t, u)
        return np.einsum("ij,ij->i", d2, u), np.einsum("ij,ij->i", d2, v)

    def max_curvature(self) -> float:
        """Largest curvature on [0, L] sampled at twice the table resolution."""
        _, rows = self.sample()
        return float(rows[:, ROW_SCALARS, 0].max())

    def max_slope_rad(self) -> float:
        """Largest inclination of the tangent to the horizontal plane."""
        _, rows = self.sample()
        return float(np.arcsin(np.clip(np.abs(rows[:, ROW_TAN, 2]), 0.0, 1.0)).max())

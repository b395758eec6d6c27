"""Closed-loop inverse kinematics for the end-effector path tasks (thesis section 15.3.3).

Tasks: the tip positions sigma_i = eta_{i/I,1} (eq. (15.16)) of the head and the tail, with the
position Jacobians J_i,pos (eq. (15.17)) from :mod:`usm_autonomy.control.kinematics`. The task
error is the offset from the tip to its windowed projection on the path, eq. (15.18), and the
joint rates follow eq. (15.19)

    qdot_i = J_i,pos^+ (sigma_d_dot + Lambda_i sigma_tilde_i),

with the LOS desired task velocity of lemma 15.3.1, eq. (15.21): sigma_d_dot = t_i,d u_i,d, where
t_i,d is the eq. (15.2) LOS direction of the tip towards the path (look-ahead Delta_ee) and u_i,d
the task speed. Two variants:

- ``"thesis"``: eq. (15.19) with eq. (15.21) exactly; the base motion is a perturbation
  (lemma 15.3.1 bounds its effect). With a single 2-DOF joint between base and tip, as in the
  thesis' simulations, J_pos cannot move the tip along the chain, so only the lateral part of
  (15.21) acts.
- ``"full_body"`` (default): for chains with several joints per side J_pos has rank 3 and the
  along-path part of (15.21) would be realised by curling the chain, while pinning the tip's
  along-path position locks in whatever bend the approach left. The task is therefore the
  tip's position across the path: sigma_tilde and the cross-path part of (15.21) projected on
  the normal plane (u, v) at the projection (J = [u v]^T J_pos, 2 x n), minus the tip velocity
  caused by the base twist, J_i,base nu_b (base feed-forward). The along-path direction joins
  the null space, where the posture term below shapes the chain.

Each side (joints between the base and that tip) is solved separately with a selectively damped
pseudo-inverse: singular values below ``singular_threshold`` get damping
mu^2 = mu_max^2 (1 - (sigma / eps)^2) (the straight chain is singular along its axis). Joints
that would cross their limits (less a margin) in the next period are frozen at the rate that
stops them there and the rest re-solved; a null-space term -k_null (q - q_ref) pulls the chain
towards the path-conforming posture q_ref (:func:`conforming_posture`, the inscribed polygon of
eq. (12.3) for the local curvature; q_ref = 0 on straight segments); finally the side's rates
are scaled uniformly to the joint-rate limit (1.5 rad/s on Eelume, section 15.4.1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from usm_autonomy.control.guidance import los_angles
from usm_autonomy.control.kinematics import ChainKinematics, UsmGeometry
from usm_autonomy.control.path import (
    ROW_D2,
    ROW_POS,
    ROW_TAN,
    ROW_U,
    ROW_V,
    SplinePath,
    _eval_point,
)

__all__ = [
    "ClikParams",
    "PostureModel",
    "TipTask",
    "clik_joint_rates",
    "conforming_posture",
    "damped_least_squares",
    "posture_reference",
    "tip_task",
]

FloatArray = NDArray[np.float64]
_VARIANTS = ("full_body", "thesis")
_EYE3 = np.eye(3)
_ZERO3 = np.zeros(3)


@dataclass(frozen=True)
class ClikParams:
    """End-effector task tuning (thesis defaults: Delta_ee = 0.2 m, u_ee = 2 m/s, lambda = 0.5)."""

    lookahead_m: float = 0.2
    task_speed_m_s: float = 2.0
    task_gain: float = 0.5
    variant: str = "full_body"
    damping_m: float = 0.05
    singular_threshold_m: float = 0.1
    null_space_gain: float = 2.0
    window_fraction: float = 0.5
    joint_limit_margin_rad: float = 0.02

    def __post_init__(self) -> None:
        if self.variant not in _VARIANTS:
            raise ValueError(f"CLIK variant must be one of {_VARIANTS}, got {self.variant!r}")
        for name in ("lookahead_m", "singular_threshold_m"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val > 0.0):
                raise ValueError(f"{name} must be finite and positive, got {val}")
        for name in ("task_speed_m_s", "task_gain", "damping_m", "null_space_gain",
                     "joint_limit_margin_rad"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val >= 0.0):
                raise ValueError(f"{name} must be finite and non-negative, got {val}")
        if not 0.0 < self.window_fraction < 1.0:
            raise ValueError("window_fraction must lie in (0, 1)")


@dataclass(frozen=True, eq=False)
class TipTask:
    """Reference of one tip: path parameter, task error (world and path frame), task velocity.

    ``basis_rows`` (m, 3) spans the task directions: (u, v) of the adapted frame (full body) or
    the identity (thesis); the task Jacobian is ``basis_rows @ J_pos``.
    """

    s_m: float
    reference_w: FloatArray
    error_w: FloatArray
    error_path_m: FloatArray
    direction_w: FloatArray
    velocity_w: FloatArray
    basis_rows: FloatArray


@numba.njit(cache=True, nogil=True)
def _task_kernel(
    g: FloatArray,
    p_tip: FloatArray,
    v_base: FloatArray,
    lookahead: float,
    speed: float,
    gain: float,
    thesis: bool,
) -> FloatArray:
    """Rows: error (world), error (path frame), LOS direction (world), task velocity (world)."""
    out = np.zeros((4, 3))
    e_w = g[ROW_POS] - p_tip
    x = -(g[ROW_TAN, 0] * e_w[0] + g[ROW_TAN, 1] * e_w[1] + g[ROW_TAN, 2] * e_w[2])
    y = -(g[ROW_U, 0] * e_w[0] + g[ROW_U, 1] * e_w[1] + g[ROW_U, 2] * e_w[2])
    z = -(g[ROW_V, 0] * e_w[0] + g[ROW_V, 1] * e_w[1] + g[ROW_V, 2] * e_w[2])
    psi, theta = los_angles(x, y, z, lookahead, 0.0, 0.0)
    ct = math.cos(theta)
    d_w = ct * math.cos(psi) * g[ROW_TAN] + ct * math.sin(psi) * g[ROW_U] - math.sin(theta) * g[
        ROW_V
    ]
    v = speed * d_w + gain * e_w
    if not thesis:
        v -= v_base
    out[0] = e_w
    out[1, 0], out[1, 1], out[1, 2] = x, y, z
    out[2] = d_w
    out[3] = v
    return out


def tip_task(
    g: FloatArray,
    s_m: float,
    p_tip_w: FloatArray,
    params: ClikParams,
    tip_velocity_from_base_w: FloatArray | None = None,
) -> TipTask:
    """Task error (15.18) and commanded task velocity sigma_d_dot + Lambda sigma_tilde (world).

    ``g`` (6, 3) is the path evaluation at the tip's projection ``s_m`` (rows as
    :meth:`SplinePath.evaluate_into`). ``tip_velocity_from_base_w`` = J_base nu_b is subtracted
    in the full-body variant, whose task space is the normal plane (u, v).
    """
    thesis = params.variant == "thesis"
    v_base = _ZERO3 if tip_velocity_from_base_w is None else tip_velocity_from_base_w
    out = _task_kernel(
        g, np.ascontiguousarray(p_tip_w, dtype=float), np.ascontiguousarray(v_base, dtype=float),
        params.lookahead_m, params.task_speed_m_s, params.task_gain, thesis,
    )
    basis = _EYE3 if thesis else g[ROW_U : ROW_V + 1].copy()
    return TipTask(s_m, g[ROW_POS].copy(), out[0], out[1], out[2], out[3], basis)


@dataclass(frozen=True, eq=False)
class PostureModel:
    """Per-joint data for :func:`conforming_posture`.

    ``arc_offset_m``: signed distance of each joint from the base-frame origin along the straight
    chain (+ towards the head); ``chord_prev_m`` / ``chord_next_m``: distance to the neighbouring
    vertex (joint of the same axis type, or chain tip) behind / ahead; ``is_yaw``.
    """

    arc_offset_m: FloatArray
    chord_prev_m: FloatArray
    chord_next_m: FloatArray
    is_yaw: NDArray[np.bool_]

    @classmethod
    def of(cls, geometry: UsmGeometry) -> PostureModel:
        lengths = geometry.link_lengths_m
        pos = np.cumsum(lengths)[:-1]
        base_pos = float(lengths[: geometry.base_index].sum() + 0.5 * lengths[geometry.base_index])
        is_yaw = np.array([a == "yaw" for a in geometry.joint_axes])
        prev = np.zeros(pos.size)
        nxt = np.zeros(pos.size)
        total = float(lengths.sum())
        for k in range(pos.size):
            same = np.flatnonzero(is_yaw == is_yaw[k])
            before = pos[same[same < k]]
            after = pos[same[same > k]]
            prev[k] = pos[k] - (before[-1] if before.size else 0.0)
            nxt[k] = (after[0] if after.size else total) - pos[k]
        return cls(pos - base_pos, prev, nxt, is_yaw)


@numba.njit(cache=True, nogil=True)
def _conforming(
    k_h: FloatArray,
    k_v: FloatArray,
    chord_prev: FloatArray,
    chord_next: FloatArray,
    is_yaw: NDArray[np.bool_],
    q_lo: FloatArray,
    q_hi: FloatArray,
) -> FloatArray:
    n = chord_prev.size
    q = np.zeros(n)
    for j in range(n):
        k = k_h[j] if is_yaw[j] else -k_v[j]
        a = min(1.0, max(-1.0, 0.5 * chord_prev[j] * k))
        b = min(1.0, max(-1.0, 0.5 * chord_next[j] * k))
        q[j] = min(q_hi[j], max(q_lo[j], math.asin(a) + math.asin(b)))
    return q


def conforming_posture(
    model: PostureModel, geometry: UsmGeometry, kappa_h: FloatArray, kappa_v: FloatArray
) -> FloatArray:
    """Joint angles that inscribe the chain in the path (eq. (12.3), appendix C).

    A joint of one type between chords c_prev and c_next on an arc of curvature kappa turns by
    asin(c_prev kappa / 2) + asin(c_next kappa / 2); ``kappa_h`` / ``kappa_v`` are the signed
    horizontal (to starboard) and vertical (down) curvature components at each joint.
    Positive yaw turns to starboard, positive pitch lifts the head, hence the sign of the
    vertical part. Clipped to the joint limits.
    """
    return _conforming(
        np.ascontiguousarray(kappa_h, dtype=float), np.ascontiguousarray(kappa_v, dtype=float),
        model.chord_prev_m, model.chord_next_m, model.is_yaw,
        np.ascontiguousarray(geometry.q_min), np.ascontiguousarray(geometry.q_max),
    )


@numba.njit(cache=True, nogil=True)
def _posture_kernel(
    s_joint: FloatArray,
    chord_prev: FloatArray,
    chord_next: FloatArray,
    is_yaw: NDArray[np.bool_],
    q_lo: FloatArray,
    q_hi: FloatArray,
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
) -> FloatArray:
    n = s_joint.size
    k_h = np.zeros(n)
    k_v = np.zeros(n)
    g = np.zeros((6, 3))
    for j in range(n):
        _eval_point(
            s_joint[j], breaks, coef, s_nodes, t_nodes, m_nodes, seg_nodes, x_nodes, tan_nodes,
            u_nodes, length, closed, roll_rate, g,
        )
        t0, t1, t2 = g[ROW_TAN, 0], g[ROW_TAN, 1], g[ROW_TAN, 2]
        h = math.sqrt(t0 * t0 + t1 * t1)
        if h > 1e-9:
            u0, u1, u2 = -t1 / h, t0 / h, 0.0
        else:
            u0, u1, u2 = 0.0, 1.0, 0.0
        v0 = t1 * u2 - t2 * u1
        v1 = t2 * u0 - t0 * u2
        v2 = t0 * u1 - t1 * u0
        d = g[ROW_D2]
        k_h[j] = d[0] * u0 + d[1] * u1 + d[2] * u2
        k_v[j] = d[0] * v0 + d[1] * v1 + d[2] * v2
    return _conforming(k_h, k_v, chord_prev, chord_next, is_yaw, q_lo, q_hi)


def posture_reference(
    path: SplinePath, model: PostureModel, geometry: UsmGeometry, s_base_m: float
) -> FloatArray:
    """Conforming posture for the curvature at the joints' nominal arc positions s_b + offset."""
    return _posture_kernel(
        s_base_m + model.arc_offset_m, model.chord_prev_m, model.chord_next_m, model.is_yaw,
        np.ascontiguousarray(geometry.q_min), np.ascontiguousarray(geometry.q_max),
        *path.kernel_args,
    )


@numba.njit(cache=True, nogil=True)
def _sym_eig(A: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Eigenvalues and eigenvectors (columns) of a small symmetric matrix, cyclic Jacobi."""
    m = A.shape[0]
    a = A.copy()
    V = np.eye(m)
    scale = 0.0
    for i in range(m):
        for j in range(m):
            scale += a[i, j] * a[i, j]
    for _ in range(60):
        off = 0.0
        for i in range(m):
            for j in range(i + 1, m):
                off += a[i, j] * a[i, j]
        if off <= 1e-30 * scale or off == 0.0:
            break
        for p in range(m - 1):
            for r in range(p + 1, m):
                apr = a[p, r]
                if apr == 0.0:
                    continue
                # Rotation angle that zeroes a[p, r]: tan(2 phi) = 2 a_pr / (a_rr - a_pp).
                theta = (a[r, r] - a[p, p]) / (2.0 * apr)
                t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                sn = t * c
                for k in range(m):
                    akp, akr = a[k, p], a[k, r]
                    a[k, p] = c * akp - sn * akr
                    a[k, r] = sn * akp + c * akr
                for k in range(m):
                    apk, ark = a[p, k], a[r, k]
                    a[p, k] = c * apk - sn * ark
                    a[r, k] = sn * apk + c * ark
                for k in range(m):
                    vkp, vkr = V[k, p], V[k, r]
                    V[k, p] = c * vkp - sn * vkr
                    V[k, r] = sn * vkp + c * vkr
    lam = np.empty(m)
    for i in range(m):
        lam[i] = a[i, i]
    return lam, V


@numba.njit(cache=True, nogil=True)
def _dls_kernel(
    J: FloatArray,
    v: FloatArray,
    q: FloatArray,
    q_ref: FloatArray,
    q_lo: FloatArray,
    q_hi: FloatArray,
    dt: float,
    mu_max: float,
    eps: float,
    k_null: float,
    rate_max: float,
    margin: float,
) -> FloatArray:
    """Selectively damped J^+ v via the eigen-decomposition of J J^T (sigma_i^2 = lambda_i)."""
    m_rows, n = J.shape
    qd = np.zeros(n)
    if n == 0:
        return qd
    free = np.ones(n, dtype=np.bool_)
    fixed_rate = np.zeros(n)
    for _ in range(n + 1):
        Jf = np.zeros((m_rows, n))
        rhs = v.copy()
        for j in range(n):
            if free[j]:
                Jf[:, j] = J[:, j]
            else:
                rhs -= J[:, j] * fixed_rate[j]
        A = np.zeros((m_rows, m_rows))
        for r in range(m_rows):
            for c in range(m_rows):
                acc = 0.0
                for j in range(n):
                    acc += Jf[r, j] * Jf[c, j]
                A[r, c] = acc
        lam, U = _sym_eig(A)
        # W = U diag(1 / (sigma^2 + mu^2)) U^T, the damped inverse of J J^T.
        W = np.zeros((m_rows, m_rows))
        for i in range(m_rows):
            s2 = max(lam[i], 0.0)
            sig = math.sqrt(s2)
            mu2 = 0.0
            if sig < eps:
                mu2 = mu_max * mu_max * (1.0 - (sig / eps) ** 2)
            den = s2 + mu2
            if den <= 1e-300:
                continue
            for r in range(m_rows):
                for c in range(m_rows):
                    W[r, c] += U[r, i] * U[c, i] / den
        x = np.zeros(m_rows)
        for r in range(m_rows):
            for c in range(m_rows):
                x[r] += W[r, c] * rhs[c]
        for j in range(n):
            acc = 0.0
            for r in range(m_rows):
                acc += Jf[r, j] * x[r]
            qd[j] = acc
        if k_null > 0.0:
            z = np.zeros(n)
            for j in range(n):
                if free[j]:
                    z[j] = -k_null * (q[j] - q_ref[j])
            # z - J^T W J z: remove the part of z that would disturb the task.
            jz = np.zeros(m_rows)
            for r in range(m_rows):
                for j in range(n):
                    jz[r] += Jf[r, j] * z[j]
            wjz = np.zeros(m_rows)
            for r in range(m_rows):
                for c in range(m_rows):
                    wjz[r] += W[r, c] * jz[c]
            for j in range(n):
                acc = 0.0
                for r in range(m_rows):
                    acc += Jf[r, j] * wjz[r]
                qd[j] += z[j] - acc
        changed = False
        for j in range(n):
            if not free[j]:
                qd[j] = fixed_rate[j]
                continue
            nxt = q[j] + qd[j] * dt
            hi = q_hi[j] - margin
            lo = q_lo[j] + margin
            if nxt > hi and qd[j] > 0.0:
                free[j] = False
                fixed_rate[j] = max(0.0, (hi - q[j]) / dt)
                changed = True
            elif nxt < lo and qd[j] < 0.0:
                free[j] = False
                fixed_rate[j] = min(0.0, (lo - q[j]) / dt)
                changed = True
        if not changed:
            break
    peak = 0.0
    for j in range(n):
        peak = max(peak, abs(qd[j]))
    if peak > rate_max:
        qd *= rate_max / peak
    return qd


def damped_least_squares(
    J: FloatArray,
    v: FloatArray,
    q: FloatArray,
    q_ref: FloatArray,
    q_lo: FloatArray,
    q_hi: FloatArray,
    dt_s: float,
    params: ClikParams,
    rate_limit_rad_s: float,
) -> FloatArray:
    """Joint rates for one side: damped J^+ v (J is m x n, m <= 3) with joint limits, the
    null-space term and rate saturation."""
    return _dls_kernel(
        np.ascontiguousarray(J, dtype=float),
        np.ascontiguousarray(v, dtype=float),
        np.ascontiguousarray(q, dtype=float),
        np.ascontiguousarray(q_ref, dtype=float),
        np.ascontiguousarray(q_lo, dtype=float),
        np.ascontiguousarray(q_hi, dtype=float),
        float(dt_s),
        params.damping_m,
        params.singular_threshold_m,
        params.null_space_gain,
        float(rate_limit_rad_s),
        params.joint_limit_margin_rad,
    )


@numba.njit(cache=True, nogil=True)
def _clik_kernel(
    J_head: FloatArray,
    J_tail: FloatArray,
    B_head: FloatArray,
    B_tail: FloatArray,
    v_head: FloatArray,
    v_tail: FloatArray,
    use_head: bool,
    use_tail: bool,
    q: FloatArray,
    q_ref: FloatArray,
    q_lo: FloatArray,
    q_hi: FloatArray,
    base: int,
    dt: float,
    mu_max: float,
    eps: float,
    k_null: float,
    rate_max: float,
    margin: float,
) -> FloatArray:
    n = q.size
    qdot = np.zeros(n)
    for side in range(2):
        lo_j, hi_j = (base, n) if side == 0 else (0, base)
        if hi_j <= lo_j or (side == 0 and not use_head) or (side == 1 and not use_tail):
            continue
        J = J_head if side == 0 else J_tail
        B = B_head if side == 0 else B_tail
        v = v_head if side == 0 else v_tail
        m = B.shape[0]
        Js = np.zeros((m, hi_j - lo_j))
        vs = np.zeros(m)
        for r in range(m):
            for c in range(3):
                vs[r] += B[r, c] * v[c]
                for j in range(lo_j, hi_j):
                    Js[r, j - lo_j] += B[r, c] * J[c, j]
        qdot[lo_j:hi_j] = _dls_kernel(
            Js, vs, q[lo_j:hi_j].copy(), q_ref[lo_j:hi_j].copy(), q_lo[lo_j:hi_j].copy(),
            q_hi[lo_j:hi_j].copy(), dt, mu_max, eps, k_null, rate_max, margin,
        )
    return qdot


def clik_joint_rates(
    geometry: UsmGeometry,
    chain: ChainKinematics,
    q: FloatArray,
    head: TipTask | None,
    tail: TipTask | None,
    dt_s: float,
    params: ClikParams,
    q_ref: FloatArray | None = None,
) -> FloatArray:
    """Eq. (15.19) for both tips; a side without a task (or without joints) keeps q' = 0.

    ``q_ref`` is the null-space posture (default: straight, q = 0)."""
    n = geometry.n_joints
    ref = np.zeros(n) if q_ref is None else np.ascontiguousarray(q_ref, dtype=float)
    h = head if head is not None else tail
    t = tail if tail is not None else head
    if h is None or t is None:
        return np.zeros(geometry.n_joints)
    return _clik_kernel(
        chain.J_head_q, chain.J_tail_q, h.basis_rows, t.basis_rows, h.velocity_w, t.velocity_w,
        head is not None, tail is not None, np.ascontiguousarray(q, dtype=float), ref,
        geometry.q_min, geometry.q_max, geometry.base_index, float(dt_s), params.damping_m,
        params.singular_threshold_m, params.null_space_gain, geometry.joint_rate_limit_rad_s,
        params.joint_limit_margin_rad,
    )


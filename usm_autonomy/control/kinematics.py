"""USM link-chain kinematics: D-H forward kinematics, end-effector Jacobians, eq. (15.28).

Public API (stable; shared with the simulator's kinematic vehicle)
------------------------------------------------------------------
Conventions: world frame NED; every link frame FRD (x along the link towards the head, y to
starboard, z down). Links are numbered 0 (tail) ... N (head); joint k (0 <= k < N) sits at the
front end of link k and rotates link k+1 relative to link k about the link-k z axis ("yaw",
positive turns the head to starboard) or y axis ("pitch", positive lifts the head). The floating
base frame F_b sits at the centre of the base link (default: the longest link, remark 15.2.1).
The body twist is ``twist_b = [u, v, w, p, q, r]`` in F_b (m/s, rad/s).

``UsmGeometry(link_lengths_m, joint_axes, joint_limits_rad, joint_rate_limit_rad_s=1.5,
base_link=None)``
    Validated, immutable chain description (N+1 link lengths, N joint axes, limits).
    ``UsmGeometry.from_head_first(...)`` takes the lists ordered head to tail.
``UsmState(R_wb, p_w, q)``                       base attitude, base position, joint angles.
``dh_table(geometry) -> (a_m, alpha_rad)``       D-H parameters of eq. (2.5), d = 0, theta = q.
``dh_transform(theta, a, alpha) -> (4, 4)``      eq. (2.5).
``link_frames(geometry, R_wb, p_w, q) -> (N+1, 4, 4)``  world pose of each link-centre frame.
``end_effector_positions(geometry, R_wb, p_w, q) -> (p_tail_w, p_head_w)``  chain tips.
``end_effector_jacobians(geometry, R_wb, p_w, q) -> EndEffectorJacobians``
    Position Jacobians (3, N) w.r.t. q and (3, 6) w.r.t. the base twist of both tips.
``chain_kinematics(geometry, R_wb, p_w, q) -> ChainKinematics``  everything above in one call.
``integrate_kinematics(geometry, state, twist_b, qdot, dt_s, current_ned_m_s=None) -> UsmState``
    One eq. (15.28) Euler step, joint rates saturated, joint limits enforced, roll held at zero.
``curvature_limits(geometry) -> (kappa_yaw_max, kappa_pitch_max)``  eq. (12.3).
``rotation_zyx(phi, theta, psi)``, ``euler_zyx(R)``, ``eelume_like_geometry()``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "ChainKinematics",
    "EndEffectorJacobians",
    "GeometryError",
    "UsmGeometry",
    "UsmState",
    "chain_kinematics",
    "curvature_limits",
    "dh_table",
    "dh_transform",
    "eelume_like_geometry",
    "end_effector_jacobians",
    "end_effector_positions",
    "euler_step",
    "euler_zyx",
    "integrate_kinematics",
    "link_frames",
    "rotation_zyx",
    "skew",
]

FloatArray = NDArray[np.float64]
_AXES = ("yaw", "pitch")


class GeometryError(ValueError):
    """The USM geometry or a kinematic input is malformed."""


def _twist_offset(axis: str) -> float:
    """Constant rotation about x that turns a link frame's z axis onto the joint axis."""
    return 0.0 if axis == "yaw" else -0.5 * math.pi


@dataclass(frozen=True, eq=False)
class UsmGeometry:
    """Link chain of a USM with revolute yaw/pitch joints (assumption 15.2.1).

    ``joint_limits_rad`` is a scalar (symmetric, all joints), a length-N sequence of symmetric
    limits, or an (N, 2) array of [lower, upper] limits.
    """

    link_lengths_m: FloatArray
    joint_axes: tuple[str, ...]
    joint_limits_rad: FloatArray
    joint_rate_limit_rad_s: float = 1.5
    base_link: int | None = None

    def __post_init__(self) -> None:
        lengths = np.asarray(self.link_lengths_m, dtype=float).reshape(-1)
        if lengths.size < 2:
            raise GeometryError("a USM needs at least two links")
        if not np.all(np.isfinite(lengths)) or np.any(lengths <= 0.0):
            raise GeometryError("link lengths must be finite and positive")
        axes = tuple(str(a).lower() for a in self.joint_axes)
        if len(axes) != lengths.size - 1:
            raise GeometryError(
                f"{lengths.size} links need {lengths.size - 1} joint axes, got {len(axes)}"
            )
        bad = [a for a in axes if a not in _AXES]
        if bad:
            raise GeometryError(f"joint axes must be 'yaw' or 'pitch', got {bad}")
        lim = np.asarray(self.joint_limits_rad, dtype=float)
        n = len(axes)
        if lim.ndim == 0:
            lim = np.column_stack([-np.full(n, abs(float(lim))), np.full(n, abs(float(lim)))])
        elif lim.ndim == 1 and lim.size == n:
            lim = np.column_stack([-np.abs(lim), np.abs(lim)])
        elif lim.shape != (n, 2):
            raise GeometryError(f"joint limits must be a scalar, ({n},) or ({n}, 2)")
        if not np.all(np.isfinite(lim)) or np.any(lim[:, 0] >= lim[:, 1]):
            raise GeometryError("joint limits must be finite with lower < upper")
        if np.any(lim[:, 0] > 0.0) or np.any(lim[:, 1] < 0.0):
            raise GeometryError("joint limits must contain the straight configuration q = 0")
        rate = float(self.joint_rate_limit_rad_s)
        if not math.isfinite(rate) or rate <= 0.0:
            raise GeometryError("joint rate limit must be finite and positive")
        base = self.base_link
        if base is None:
            longest = np.flatnonzero(lengths >= lengths.max() - 1e-12)
            base = int(longest[np.argmin(np.abs(longest - 0.5 * (lengths.size - 1)))])
        base = int(base)
        if not 0 <= base < lengths.size:
            raise GeometryError(f"base link {base} outside 0..{lengths.size - 1}")
        lengths.setflags(write=False)
        lim.setflags(write=False)
        object.__setattr__(self, "link_lengths_m", lengths)
        object.__setattr__(self, "joint_axes", axes)
        object.__setattr__(self, "joint_limits_rad", lim)
        object.__setattr__(self, "joint_rate_limit_rad_s", rate)
        object.__setattr__(self, "base_link", base)
        twist = np.array([_twist_offset(a) for a in axes] + [0.0])
        a_m = lengths[1:].copy()
        alpha = twist[1:] - twist[:-1]
        q_min = np.ascontiguousarray(lim[:, 0])
        q_max = np.ascontiguousarray(lim[:, 1])
        for arr in (twist, a_m, alpha, q_min, q_max):
            arr.setflags(write=False)
        object.__setattr__(self, "_q_min", q_min)
        object.__setattr__(self, "_q_max", q_max)
        object.__setattr__(self, "_twist", twist)
        object.__setattr__(self, "_dh", (a_m, alpha))

    @classmethod
    def from_head_first(
        cls,
        link_lengths_m: Sequence[float],
        joint_axes: Sequence[str],
        joint_limits_rad: ArrayLike,
        joint_rate_limit_rad_s: float = 1.5,
        base_link: int | None = None,
    ) -> UsmGeometry:
        """Build from lists ordered head (index 0) to tail; ``base_link`` counts from the head."""
        lengths = list(link_lengths_m)[::-1]
        lim = np.asarray(joint_limits_rad, dtype=float)
        if lim.ndim >= 1:
            lim = lim[::-1]
        base = None if base_link is None else len(lengths) - 1 - int(base_link)
        return cls(np.asarray(lengths), tuple(joint_axes)[::-1], lim, joint_rate_limit_rad_s, base)

    @property
    def n_joints(self) -> int:
        return len(self.joint_axes)

    @property
    def n_links(self) -> int:
        return int(self.link_lengths_m.size)

    @property
    def base_index(self) -> int:
        """Index of the base link (``base_link`` resolved, always an int)."""
        return int(self.base_link)  # type: ignore[arg-type]

    @property
    def q_min(self) -> FloatArray:
        """Lower joint limits (N,), contiguous and read-only."""
        return self._q_min  # type: ignore[attr-defined,no-any-return]

    @property
    def q_max(self) -> FloatArray:
        """Upper joint limits (N,), contiguous and read-only."""
        return self._q_max  # type: ignore[attr-defined,no-any-return]


    @property
    def total_length_m(self) -> float:
        return float(self.link_lengths_m.sum())

    @property
    def head_offset_m(self) -> float:
        """Distance from the base-frame origin to the head tip along the straight chain."""
        b = self.base_index
        return float(0.5 * self.link_lengths_m[b] + self.link_lengths_m[b + 1 :].sum())

    @property
    def tail_offset_m(self) -> float:
        """Distance from the base-frame origin to the tail tip along the straight chain."""
        b = self.base_index
        return float(0.5 * self.link_lengths_m[b] + self.link_lengths_m[:b].sum())

    @property
    def head_joints(self) -> slice:
        """Joints that move the head tip with the base fixed."""
        return slice(self.base_index, self.n_joints)

    @property
    def tail_joints(self) -> slice:
        """Joints that move the tail tip with the base fixed."""
        return slice(0, self.base_index)


@dataclass(frozen=True, eq=False)
class UsmState:
    """Kinematic state: base attitude ``R_wb`` (3, 3), base position ``p_w`` (3,), joints ``q``."""

    R_wb: FloatArray
    p_w: FloatArray
    q: FloatArray


@dataclass(frozen=True, eq=False)
class EndEffectorJacobians:
    """Position Jacobians of both chain tips, world coordinates.

    ``J_*_q`` (3, N): d p / d q with the base fixed. ``J_*_base`` (3, 6): d p / d twist_b.
    """

    p_tail_w: FloatArray
    p_head_w: FloatArray
    J_tail_q: FloatArray
    J_head_q: FloatArray
    J_tail_base: FloatArray
    J_head_base: FloatArray


@dataclass(frozen=True, eq=False)
class ChainKinematics(EndEffectorJacobians):
    """Full chain evaluation: link-centre frames, joint origins and axes, tips, Jacobians."""

    link_frames_w: FloatArray
    joint_positions_w: FloatArray
    joint_axes_w: FloatArray


def skew(v: ArrayLike) -> FloatArray:
    """Skew-symmetric matrix S(v) with S(v) x = v x x."""
    x, y, z = np.asarray(v, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotation_zyx(phi: float, theta: float, psi: float) -> FloatArray:
    """Rotation R_wb from ZYX Euler angles, eq. (2.6)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st],
            [sp * ct, cp * cf + sp * st * sf, -cp * sf + sp * cf * st],
            [-st, ct * sf, ct * cf],
        ]
    )


def euler_zyx(R: ArrayLike) -> tuple[float, float, float]:
    """(phi, theta, psi) of a rotation matrix, inverse of :func:`rotation_zyx`."""
    m = np.asarray(R, dtype=float)
    theta = -math.asin(max(-1.0, min(1.0, float(m[2, 0]))))
    phi = math.atan2(float(m[2, 1]), float(m[2, 2]))
    psi = math.atan2(float(m[1, 0]), float(m[0, 0]))
    return phi, theta, psi


def dh_transform(theta: float, a: float, alpha: float) -> FloatArray:
    """Homogeneous D-H transform of a revolute joint with d = 0, eq. (2.5)."""
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def dh_table(geometry: UsmGeometry) -> tuple[FloatArray, FloatArray]:
    """D-H parameters (a_k, alpha_k) of joints k = 0..N-1; theta_k = q_k, d_k = 0.

    Frame D_k sits on joint k with z along its axis; ``A_k = dh_transform(q_k, a_k, alpha_k)``
    maps D_k to D_{k+1} (D_N is the FRD frame of the head tip). The tail tip FRD frame maps to D_0
    by a translation l_0 along x and a rotation about x by the joint-0 twist offset.
    """
    return geometry._dh  # type: ignore[attr-defined,no-any-return]


@numba.njit(cache=True, nogil=True)
def _chain_kernel(
    lengths: FloatArray,
    twist: FloatArray,
    base: int,
    R_wb: FloatArray,
    p_w: FloatArray,
    q: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Forward kinematics and tip Jacobians in one pass (D-H chain from the tail tip)."""
    n = q.size
    # Rear frame of every link in tail-tip coordinates: rotation columns and origin.
    link_R = np.zeros((n + 1, 3, 3))
    link_p = np.zeros((n + 1, 3))
    jpos0 = np.zeros((n, 3))
    jax0 = np.zeros((n, 3))
    Rd = np.eye(3)
    pd = np.zeros(3)
    link_R[0] = Rd
    # Tail tip -> D_0: translate along x by l_0, rotate about x by the joint-0 twist offset.
    for i in range(3):
        pd[i] += lengths[0] * Rd[i, 0]
    _rot_x_cols(Rd, twist[0])
    for k in range(n):
        jpos0[k] = pd
        jax0[k] = Rd[:, 2]
        # A_k = Rot_z(q_k) Trans_x(a_k) Rot_x(alpha_k), eq. (2.5), applied column-wise.
        _rot_z_cols(Rd, q[k])
        # Rear frame of link k+1: the D-H frame with the joint-k twist offset removed.
        link_R[k + 1] = Rd
        _rot_x_cols(link_R[k + 1], -twist[k])
        link_p[k + 1] = pd
        for i in range(3):
            pd[i] += lengths[k + 1] * Rd[i, 0]
        _rot_x_cols(Rd, twist[k + 1] - twist[k])
    # Base frame (centre of the base link) in tail coordinates; world = Rw0 (x - pb0) + p_w.
    Rb0 = link_R[base]
    pb0 = link_p[base] + 0.5 * lengths[base] * Rb0[:, 0]
    Rw0 = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for m in range(3):
                acc += R_wb[i, m] * Rb0[j, m]
            Rw0[i, j] = acc
    frames = np.zeros((n + 1, 4, 4))
    for k in range(n + 1):
        c = link_p[k] + 0.5 * lengths[k] * link_R[k][:, 0]
        for i in range(3):
            for j in range(3):
                acc = 0.0
                for m in range(3):
                    acc += Rw0[i, m] * link_R[k, m, j]
                frames[k, i, j] = acc
        frames[k, :3, 3] = _mv(Rw0, c - pb0) + p_w
        frames[k, 3, 3] = 1.0
    jpos = np.zeros((n, 3))
    jax = np.zeros((n, 3))
    for k in range(n):
        jpos[k] = _mv(Rw0, jpos0[k] - pb0) + p_w
        jax[k] = _mv(Rw0, jax0[k])
    p_tail = _mv(Rw0, -pb0) + p_w
    p_head = _mv(Rw0, pd - pb0) + p_w
    jq = np.zeros((2, 3, n))
    for k in range(n):
        side = 1 if k >= base else 0
        sign = 1.0 if side == 1 else -1.0
        tip = p_head if side == 1 else p_tail
        z = jax[k]
        r = tip - jpos[k]
        jq[side, 0, k] = sign * (z[1] * r[2] - z[2] * r[1])
        jq[side, 1, k] = sign * (z[2] * r[0] - z[0] * r[2])
        jq[side, 2, k] = sign * (z[0] * r[1] - z[1] * r[0])
    jb = np.zeros((2, 3, 6))
    for side in range(2):
        r = p_tail - p_w if side == 0 else p_head - p_w
        for c in range(3):
            jb[side, :, c] = R_wb[:, c]
            col = R_wb[:, c]
            # -S(r) R_wb column c = -(r x col)
            jb[side, 0, 3 + c] = -(r[1] * col[2] - r[2] * col[1])
            jb[side, 1, 3 + c] = -(r[2] * col[0] - r[0] * col[2])
            jb[side, 2, 3 + c] = -(r[0] * col[1] - r[1] * col[0])
    return frames, jpos, jax, p_tail, p_head, jq, jb


@numba.njit(cache=True, nogil=True, inline="always")
def _mv(R: FloatArray, v: FloatArray) -> FloatArray:
    out = np.empty(3)
    for i in range(3):
        out[i] = R[i, 0] * v[0] + R[i, 1] * v[1] + R[i, 2] * v[2]
    return out


@numba.njit(cache=True, nogil=True, inline="always")
def _rot_x_cols(R: FloatArray, angle: float) -> None:
    """R <- R Rot_x(angle), in place."""
    c, s = math.cos(angle), math.sin(angle)
    for i in range(3):
        y, z = R[i, 1], R[i, 2]
        R[i, 1] = c * y + s * z
        R[i, 2] = -s * y + c * z


@numba.njit(cache=True, nogil=True, inline="always")
def _rot_z_cols(R: FloatArray, angle: float) -> None:
    """R <- R Rot_z(angle), in place."""
    c, s = math.cos(angle), math.sin(angle)
    for i in range(3):
        x, y = R[i, 0], R[i, 1]
        R[i, 0] = c * x + s * y
        R[i, 1] = -s * x + c * y


def _check_pose(geometry: UsmGeometry, R_wb: ArrayLike, p_w: ArrayLike, q: ArrayLike) -> tuple[
    FloatArray, FloatArray, FloatArray
]:
    R = np.ascontiguousarray(R_wb, dtype=float)
    p = np.ascontiguousarray(p_w, dtype=float)
    qq = np.ascontiguousarray(q, dtype=float)
    if R.shape != (3, 3) or p.shape != (3,) or qq.shape != (geometry.n_joints,):
        raise GeometryError(
            f"expected R_wb (3, 3), p_w (3,), q ({geometry.n_joints},); "
            f"got {R.shape}, {p.shape}, {qq.shape}"
        )
    return R, p, qq


def chain_kinematics(
    geometry: UsmGeometry, R_wb: ArrayLike, p_w: ArrayLike, q: ArrayLike
) -> ChainKinematics:
    """Forward kinematics of every link and the tip Jacobians (eqs. (2.3), (2.5), (15.17))."""
    R, p, qq = _check_pose(geometry, R_wb, p_w, q)
    frames, jpos, jax, p_tail, p_head, jq, jb = _chain_kernel(
        geometry.link_lengths_m, geometry._twist, geometry.base_index, R, p, qq  # type: ignore[attr-defined]
    )
    return ChainKinematics(
        p_tail_w=p_tail,
        p_head_w=p_head,
        J_tail_q=jq[0],
        J_head_q=jq[1],
        J_tail_base=jb[0],
        J_head_base=jb[1],
        link_frames_w=frames,
        joint_positions_w=jpos,
        joint_axes_w=jax,
    )


def link_frames(geometry: UsmGeometry, R_wb: ArrayLike, p_w: ArrayLike, q: ArrayLike) -> FloatArray:
    """World pose (N+1, 4, 4) of each link's FRD frame at the link centre."""
    return chain_kinematics(geometry, R_wb, p_w, q).link_frames_w


def end_effector_positions(
    geometry: UsmGeometry, R_wb: ArrayLike, p_w: ArrayLike, q: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """World positions of the tail tip and the head tip (the two end-effectors)."""
    ck = chain_kinematics(geometry, R_wb, p_w, q)
    return ck.p_tail_w, ck.p_head_w


def end_effector_jacobians(
    geometry: UsmGeometry, R_wb: ArrayLike, p_w: ArrayLike, q: ArrayLike
) -> EndEffectorJacobians:
    """Tip position Jacobians w.r.t. joint angles and the floating-base twist (eq. (15.17))."""
    ck = chain_kinematics(geometry, R_wb, p_w, q)
    return EndEffectorJacobians(
        ck.p_tail_w, ck.p_head_w, ck.J_tail_q, ck.J_head_q, ck.J_tail_base, ck.J_head_base
    )


@numba.njit(cache=True, nogil=True)
def euler_step(
    R: FloatArray,
    p: FloatArray,
    q: FloatArray,
    tw: FloatArray,
    qd: FloatArray,
    h: float,
    v_c: FloatArray,
    rate: float,
    q_min: FloatArray,
    q_max: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The arithmetic of :func:`integrate_kinematics` (eq. (15.28)) on validated arrays."""
    v_w = R @ tw[:3] + v_c
    p_new = p + h * v_w
    w = h * tw[3:]
    th = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    E = np.eye(3) + K
    if th >= 1e-12:
        E = np.eye(3) + (math.sin(th) / th) * K + ((1.0 - math.cos(th)) / (th * th)) * (K @ K)
    Rn = R @ E
    # ZYX Euler angles of Rn, then the rotation with roll zero (assumption 15.2.2)
    theta = -math.asin(max(-1.0, min(1.0, Rn[2, 0])))
    psi = math.atan2(Rn[1, 0], Rn[0, 0])
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    R_new = np.array([[cp * ct, -sp, cp * st], [sp * ct, cp, sp * st], [-st, 0.0, ct]])
    q_new = q + h * np.minimum(np.maximum(qd, -rate), rate)
    q_new = np.minimum(np.maximum(q_new, q_min), q_max)
    return R_new, p_new, q_new


_NO_CURRENT = np.zeros(3)


def integrate_kinematics(
    geometry: UsmGeometry,
    state: UsmState,
    twist_b: ArrayLike,
    qdot: ArrayLike,
    dt_s: float,
    current_ned_m_s: ArrayLike | None = None,
) -> UsmState:
    """One explicit Euler step of the differential kinematics, eq. (15.28).

    Position: p += h (R_wb v_b + v_current). Attitude: R_wb <- R_wb exp(h S(omega_b)) (the exact
    exponential keeps R on SO(3)), then roll is reset to zero (assumption 15.2.2). Joints:
    q += h sat(qdot), saturated at the joint-rate limit, then clipped to the joint limits.
    """
    tw = np.asarray(twist_b, dtype=float)
    qd = np.asarray(qdot, dtype=float)
    if tw.shape != (6,) or qd.shape != (geometry.n_joints,):
        raise GeometryError(f"twist_b must be (6,) and qdot ({geometry.n_joints},)")
    h = float(dt_s)
    if not math.isfinite(h) or h < 0.0:
        raise GeometryError(f"dt_s must be finite and non-negative, got {dt_s}")
    if not (np.all(np.isfinite(tw)) and np.all(np.isfinite(qd))):
        raise GeometryError("twist_b and qdot must be finite")
    v_c = (
        _NO_CURRENT
        if current_ned_m_s is None
        else np.asarray(current_ned_m_s, dtype=float).reshape(3)
    )
    R_new, p_new, q_new = euler_step(
        np.ascontiguousarray(state.R_wb, dtype=float),
        np.asarray(state.p_w, dtype=float),
        np.asarray(state.q, dtype=float),
        tw,
        qd,
        h,
        v_c,
        float(geometry.joint_rate_limit_rad_s),
        geometry.q_min,
        geometry.q_max,
    )
    return UsmState(R_wb=R_new, p_w=p_new, q=q_new)


def _type_limit(geometry: UsmGeometry, axis: str) -> float:
    """Largest curvature a chain can wrap with joints of one type, eq. (12.3) and appendix C."""
    lengths = geometry.link_lengths_m
    pos_joint = np.cumsum(lengths)[:-1]
    idx = [k for k, a in enumerate(geometry.joint_axes) if a == axis]
    if not idx:
        return 0.0
    vertices = np.concatenate([[0.0], pos_joint[idx], [lengths.sum()]])
    chords = np.diff(vertices)
    qmax = np.minimum(-geometry.q_min[idx], geometry.q_max[idx])

    def feasible(kappa: float) -> bool:
        x = 0.5 * kappa * chords
        if np.any(x >= 1.0):
            return False
        half = np.arcsin(x)
        return bool(np.all(half[:-1] + half[1:] <= qmax))

    lo, hi = 0.0, 2.0 / float(chords.max())
    if feasible(hi):
        return hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if feasible(mid):
            lo = mid
        else:
            hi = mid
    return lo


def curvature_limits(geometry: UsmGeometry) -> tuple[float, float]:
    """(kappa_yaw_max, kappa_pitch_max) in 1/m from eq. (12.3).

    Tips and joints of one type are vertices of a polygon inscribed in a circle of curvature
    kappa; each chord subtends half-angle asin(kappa c / 2) and the joint between two chords must
    turn by the sum of their half-angles, within its limit. Joints of the other type stay at zero.
    """
    return _type_limit(geometry, "yaw"), _type_limit(geometry, "pitch")


def eelume_like_geometry(
    n_links: int = 10, joint_limit_rad: float = 0.52, joint_rate_limit_rad_s: float = 1.5
) -> UsmGeometry:
    """An Eelume-like test chain (NOT vendor data): 3.47 m for 10 links, base link 0.5 m long.

    Links of 0.33 m around a 0.5 m base link at index ``(n_links - 1) // 2``; joints alternate
    yaw, pitch, yaw, ... from the tail.
    """
    if n_links < 2:
        raise GeometryError("need at least two links")
    base = (n_links - 1) // 2
    lengths = np.full(n_links, 0.33)
    lengths[base] = 0.5
    axes = tuple("yaw" if k % 2 == 0 else "pitch" for k in range(n_links - 1))
    limits = np.full(n_links - 1, abs(float(joint_limit_rad)))
    return UsmGeometry(lengths, axes, limits, joint_rate_limit_rad_s, base)

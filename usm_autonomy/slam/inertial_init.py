"""Inertial initialisation of monocular odometry: gyro bias, gravity, velocities, scale.

Over the first keyframes of an up-to-scale visual trajectory (thesis section 7.3 / 8.2.2,
the scheme of Mur-Artal & Tardos' visual-inertial ORB-SLAM and VINS-Mono's linear alignment):

1. gyro bias: one Gauss-Newton step on ``sum ||Log((dR_ij Exp(J_bg dbg))^T R_bi^T R_bj)||^2``
   (rotation residual of Forster eq. (45) with the bias correction of eq. (44)), with a
   Gaussian prior on the bias (a tactical-grade gyro's turn-on bias is far smaller than what
   the jitter of a monocular map's rotations would make of it);
2. body rotations from the gyro: ``R_b(k+1) = R_b(k) dR_k(bg)`` chained from the first
   keyframe's visual rotation. Before bundle adjustment a monocular map's keyframe rotations
   jitter by ~0.4 deg; rotating the preintegrated ``dp`` and ``dv`` with them tilts 9.81 m/s^2
   of gravity by ~0.07 m/s^2, as much as a walking rig's acceleration, and biased the scale by
   20-45 % on the pool sequences (measured: ``tests/slam/test_slam_modes.py``);
3. linear alignment of positions and velocities with the preintegrated ``dp``, ``dv``
   (Forster eq. (38)) for the unknowns ``[v_0 .. v_n, g_w, s]``, the camera-IMU lever arm
   included (``p_wb = s p_wc - R_wb p_bc``);
4. refinement with ``|g_w|`` fixed to the known gravity.

Success criteria (all must hold, otherwise the reason is returned and initialisation is
retried on later keyframes): enough keyframes and time span, enough accelerometer excitation,
positive scale, the free gravity estimate within ``gravity_tol`` of the known magnitude, and
the scale's standard deviation from the least-squares residual below ``max_scale_rel_sigma``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from usm_autonomy.slam.preintegration import Preintegrated
from usm_autonomy.slam.so3 import log_so3, right_jacobian_inv

__all__ = [
    "InertialInitConfig",
    "InertialInit",
    "gyro_bias",
    "gyro_rotations",
    "align_visual_inertial",
]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class InertialInitConfig:
    """Success criteria of the inertial initialisation."""

    min_keyframes: int = 8
    min_span_s: float = 2.0
    min_accel_std_m_s2: float = 0.02
    gravity_m_s2: float = 9.81
    gravity_tol: float = 0.1  # relative error of the free gravity magnitude
    max_scale_rel_sigma: float = 0.05  # 1-sigma of the scale from the least-squares fit
    gyro_bias_prior_rad_s: float = 1e-4  # 1-sigma prior of the gyro bias (0: no prior)
    visual_rotation_sigma_rad: float = 5e-3  # 1-sigma of one keyframe pair's visual rotation
    gyro_rotations: bool = True  # body rotations chained from the gyro (else the visual ones)


@dataclass(frozen=True)
class InertialInit:
    """Result: scale, gravity in the visual frame, per-keyframe velocities, gyro bias."""

    scale: float
    g_w: FloatArray
    v_w: FloatArray  # (n, 3) body velocities in the (scaled) visual frame
    bg: FloatArray
    gravity_free_m_s2: float


def gyro_bias(
    R_wb: Sequence[FloatArray], pims: Sequence[Preintegrated], prior_weight: float = 0.0
) -> FloatArray:
    """Gyro bias from keyframe rotations and the preintegrated rotations between them.

    ``prior_weight`` = (rotation residual sigma / bias prior sigma)^2 pulls the estimate to 0.
    """
    H = np.zeros((3, 3))
    g = np.zeros(3)
    for k, pim in enumerate(pims):
        e = log_so3(pim.dR.T @ R_wb[k].T @ R_wb[k + 1])
        J = right_jacobian_inv(e) @ pim.dR_dbg  # d e / d bg  ~ -J, sign folded into solve
        H += J.T @ J
        g += J.T @ e
    return np.linalg.solve(H + (prior_weight + 1e-9) * np.eye(3), g)


def gyro_rotations(
    R_wb0: FloatArray, pims: Sequence[Preintegrated], bg: FloatArray
) -> list[FloatArray]:
    """Body rotations at the keyframes from the first one and the bias-corrected ``dR``."""
    out = [np.asarray(R_wb0, dtype=np.float64)]
    zero = np.zeros(3)
    for pim in pims:
        out.append(out[-1] @ pim.corrected(bg, zero)[0])
    return out


def _solve(
    p_wc: FloatArray,
    R_wb: Sequence[FloatArray],
    pims: Sequence[Preintegrated],
    bg: FloatArray,
    p_bc: FloatArray,
    g_fixed: FloatArray | None,
) -> tuple[FloatArray, FloatArray, float, float]:
    """Least squares for velocities, gravity (unless fixed), scale and the scale's 1-sigma."""
    n = len(R_wb)
    nv = 3 * n
    ng = 0 if g_fixed is not None else 3
    cols = nv + ng + 1
    A = np.zeros((6 * (n - 1), cols))
    b = np.zeros(6 * (n - 1))
    zero = np.zeros(3)
    for k, pim in enumerate(pims):
        _, dv, dp = pim.corrected(bg, zero)
        T = pim.dt_s
        Ri, Rj = R_wb[k], R_wb[k + 1]
        r = 6 * k
        # position: s (p_cj - p_ci) - v_i T - 1/2 g T^2 = R_i dp + (R_j - R_i) p_bc
        A[r : r + 3, 3 * k : 3 * k + 3] = -T * np.eye(3)
        A[r : r + 3, -1] = p_wc[k + 1] - p_wc[k]
        rhs_p = Ri @ dp + (Rj - Ri) @ p_bc
        # velocity: v_j - v_i - g T = R_i dv
        A[r + 3 : r + 6, 3 * k : 3 * k + 3] = -np.eye(3)
        A[r + 3 : r + 6, 3 * (k + 1) : 3 * (k + 1) + 3] = np.eye(3)
        rhs_v = Ri @ dv
        if g_fixed is None:
            A[r : r + 3, nv : nv + 3] = -0.5 * T * T * np.eye(3)
            A[r + 3 : r + 6, nv : nv + 3] = -T * np.eye(3)
        else:
            rhs_p = rhs_p + 0.5 * T * T * g_fixed
            rhs_v = rhs_v + T * g_fixed
        b[r : r + 3] = rhs_p
        b[r + 3 : r + 6] = rhs_v
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    g = g_fixed if g_fixed is not None else x[nv : nv + 3]
    dof = max(A.shape[0] - cols, 1)
    var = float(np.sum((A @ x - b) ** 2)) / dof
    cov_ss = float(np.linalg.pinv(A.T @ A)[-1, -1])
    sigma = float(np.sqrt(max(var * cov_ss, 0.0)))
    return x[:nv].reshape(n, 3), np.asarray(g, dtype=np.float64), float(x[-1]), sigma


def align_visual_inertial(
    t_s: Sequence[float],
    R_wb: Sequence[FloatArray],
    p_wc: FloatArray,
    pims: Sequence[Preintegrated],
    accel_m_s2: FloatArray,
    p_bc: FloatArray,
    cfg: InertialInitConfig | None = None,
) -> InertialInit | str:
    """Initialise from ``n`` keyframes (``pims[k]`` spans keyframes k -> k+1).

    ``p_wc`` (n, 3) are the up-to-scale camera positions, ``R_wb`` the body rotations and
    ``accel_m_s2`` the raw accelerometer samples of the window (excitation check). Returns the
    result, or a string saying which success criterion failed.
    """
    c = cfg or InertialInitConfig()
    n = len(R_wb)
    if n < c.min_keyframes:
        return f"{n} keyframes (< {c.min_keyframes})"
    span = float(t_s[-1] - t_s[0])
    if span < c.min_span_s:
        return f"keyframes span {span:.2f} s (< {c.min_span_s:g} s)"
    if len(pims) != n - 1 or any(p.dt_s <= 0.0 for p in pims):
        return "IMU samples missing between keyframes"
    acc_std = float(np.linalg.norm(np.std(accel_m_s2, axis=0))) if len(accel_m_s2) else 0.0
    if acc_std < c.min_accel_std_m_s2:
        return f"accelerometer excitation {acc_std:.3f} m/s^2 (< {c.min_accel_std_m_s2:g})"
    prior = 0.0
    if c.gyro_bias_prior_rad_s > 0.0:
        prior = (c.visual_rotation_sigma_rad / c.gyro_bias_prior_rad_s) ** 2
    bg = gyro_bias(R_wb, pims, prior)
    if c.gyro_rotations:
        R_wb = gyro_rotations(R_wb[0], pims, bg)
    v, g, s, _ = _solve(p_wc, R_wb, pims, bg, p_bc, None)
    g_free = float(np.linalg.norm(g))
    if not s > 0.0:
        return f"scale estimate {s:.3g} is not positive"
    if abs(g_free - c.gravity_m_s2) > c.gravity_tol * c.gravity_m_s2:
        return f"free gravity estimate {g_free:.2f} m/s^2 (known {c.gravity_m_s2:g})"
    g_dir = g / g_free
    v, g, s, sigma = _solve(p_wc, R_wb, pims, bg, p_bc, c.gravity_m_s2 * g_dir)
    if not s > 0.0:
        return f"scale estimate {s:.3g} with fixed gravity is not positive"
    if sigma > c.max_scale_rel_sigma * s:
        return f"scale not observable yet ({100 * sigma / s:.1f} % 1-sigma)"
    return InertialInit(s, g, v, bg, g_free)

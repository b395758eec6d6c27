"""Inertial and depth factors of the sliding-window bundle adjustment (thesis figure 8.2).

The visual-inertial window of :func:`usm_autonomy.slam.local_mapping.local_bundle_adjustment`
keeps, besides the camera poses ``T_cw`` of its keyframes and the points, one velocity ``v_w``
per keyframe and one gyro/accelerometer bias pair shared by the window (the biases drift by
about 1e-6 rad/s and 3e-5 m/s^2 per second on a STIM300: constant over a window of seconds).
Three factor types join the reprojection terms of eq. (7.1):

- **preintegrated IMU** between consecutive window keyframes (Forster et al. 2017, eq. 45;
  :mod:`usm_autonomy.slam.preintegration`), information = inverse preintegration covariance;
- **bias prior**: the window's biases about the previous window's estimate (a soft random
  walk across windows, sigma per parameter);
- **depth**: the map frame of the inertial modes is gravity-aligned with z down, so the
  pressure sensor's depth (eq. (4.5) and the calibration of section 4.3.3) measures the map
  z of the sensor up to a constant, fixed when the map starts: ``z_w(sensor) = D - D_0``.

The camera pose is perturbed as in the visual terms (``R_cw <- Exp(a) R_cw``,
``t_cw <- Exp(a) t_cw + d``) and mapped to the body state's tangent ``[dphi, dp]``
(``R_wb <- R_wb Exp(dphi)``, ``p_wb <- p_wb + dp``) by :func:`camera_to_body_jacobian`.
Everything here is pure NumPy on arrays; no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt

from usm_autonomy.slam.preintegration import (
    NavState,
    Preintegrated,
    preintegration_jacobians,
    preintegration_residual,
)
from usm_autonomy.slam.so3 import hat

__all__ = [
    "ViWindow",
    "body_state",
    "camera_to_body_jacobian",
    "vi_normal_equations",
    "vi_normal_equations_fast",
    "warm_up",
]

FloatArray = npt.NDArray[np.float64]


@dataclass
class ViWindow:
    """The inertial part of one window job (keyframes oldest first, ``nk`` of them).

    ``pims[k]`` integrates the IMU from keyframe k to k + 1 at the biases ``bg0``/``ba0``
    (None where the IMU had a gap); ``depth_m[k]`` is the sensor depth at keyframe k (NaN
    when there is none) and ``depth_origin_m`` the depth of the map's z = 0.
    """

    pims: list[Preintegrated | None]
    v_w: FloatArray  # (nk, 3) initial velocities
    bg0: FloatArray  # prior centre of the window's biases
    ba0: FloatArray
    g_w: FloatArray  # gravity in the map frame (z down: [0, 0, +g])
    R_bc: FloatArray  # camera-to-body rotation and camera position in the body frame
    p_bc: FloatArray
    depth_m: FloatArray  # (nk,)
    depth_origin_m: float = float("nan")
    p_b_depth: FloatArray | None = None  # pressure port in the body frame (None: the origin)
    depth_sigma_m: float = 0.01
    bias_sigma_gyro_rad_s: float = 2e-4
    bias_sigma_accel_m_s2: float = 5e-3

    def __post_init__(self) -> None:
        self.info = [None if p is None else _information(p) for p in self.pims]
        self._packed: tuple[np.ndarray, ...] | None = None

    def packed(self) -> tuple[np.ndarray, ...]:
        """The preintegrated terms as arrays for the Numba kernel (built once)."""
        if self._packed is None:
            n = len(self.pims)
            valid = np.array([p is not None for p in self.pims], dtype=np.bool_)
            dR = np.tile(np.eye(3), (n, 1, 1))
            dv, dp, T = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n)
            jac, info = np.zeros((n, 5, 3, 3)), np.zeros((n, 9, 9))
            bg0, ba0 = np.zeros(3), np.zeros(3)
            for k, (p, L) in enumerate(zip(self.pims, self.info, strict=True)):
                if p is None or L is None:
                    continue
                dR[k], dv[k], dp[k], jac[k], T[k], info[k] = p.dR, p.dv, p.dp, p.jac, p.dt_s, L
                bg0, ba0 = p.bg0, p.ba0  # one linearisation point per window
            self._packed = (valid, dR, dv, dp, jac, bg0, ba0, T, info)
        return self._packed


def _information(pim: Preintegrated) -> FloatArray:
    """Inverse of the 9x9 preintegration covariance, regularised for very short intervals."""
    cov = pim.covariance_rvp()
    cov = cov + np.eye(9) * (1e-12 + 1e-9 * float(np.trace(cov)))
    info = np.linalg.inv(cov)
    return np.asarray(0.5 * (info + info.T), dtype=np.float64)


def body_state(
    R_cw: FloatArray, t_cw: FloatArray, R_bc: FloatArray, p_bc: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """``(R_wb, p_wb)`` from a camera pose ``T_cw`` and the extrinsic ``T_bc``."""
    R_wc = R_cw.T
    R_wb = R_wc @ R_bc.T
    p_wb = -R_wc @ t_cw - R_wb @ p_bc
    return R_wb, p_wb


def camera_to_body_jacobian(R_cw: FloatArray, R_bc: FloatArray, p_bc: FloatArray) -> FloatArray:
    """d[dphi, dp] / d[a, d] (6x6): body tangent per camera-pose perturbation (first order).

    ``R_wb' = R_wb Exp(-R_bc a)`` and ``p_wb' = p_wb + R_wc [p_cb]x a - R_wc d`` with
    ``p_cb = -R_bc^T p_bc`` the body origin in the camera frame.
    """
    R_wc = R_cw.T
    p_cb = -R_bc.T @ p_bc
    M = np.zeros((6, 6))
    M[0:3, 0:3] = -R_bc
    M[3:6, 0:3] = R_wc @ hat(p_cb)
    M[3:6, 3:6] = -R_wc
    return M


def vi_normal_equations(
    win: ViWindow,
    R_cw: FloatArray,
    t_cw: FloatArray,
    v_w: FloatArray,
    bg: FloatArray,
    ba: FloatArray,
    n_fixed: int,
    want_system: bool = True,
) -> tuple[float, FloatArray | None, FloatArray | None]:
    """Cost ``0.5 sum r^T Lambda r`` of the IMU, bias-prior and depth factors, and their
    Gauss-Newton system ``(H, b)`` over ``[poses of the free keyframes (6 each), velocities
    of all keyframes (3 each), bg, ba]`` (``b = J^T Lambda r``)."""
    nk = R_cw.shape[0]
    n_free = nk - n_fixed
    o_v = 6 * n_free
    o_b = o_v + 3 * nk
    D = o_b + 6
    H = np.zeros((D, D)) if want_system else None
    b = np.zeros(D) if want_system else None
    cost = 0.0
    states = []
    Ms = []
    for k in range(nk):
        R_wb, p_wb = body_state(R_cw[k], t_cw[k], win.R_bc, win.p_bc)
        states.append(NavState(R_wb, p_wb, v_w[k], bg, ba))
        Ms.append(camera_to_body_jacobian(R_cw[k], win.R_bc, win.p_bc) if want_system else None)

    for i in range(nk - 1):
        pim, info = win.pims[i], win.info[i]
        if pim is None or info is None:
            continue
        si, sj = states[i], states[i + 1]
        r = preintegration_residual(pim, si, sj, win.g_w)
        cost += 0.5 * float(r @ info @ r)
        if H is None or b is None:
            continue
        Ji, Jj = preintegration_jacobians(pim, si, sj, win.g_w)
        rows = np.zeros((9, D))
        for k, J in ((i, Ji), (i + 1, Jj)):
            if k >= n_fixed:
                c0 = 6 * (k - n_fixed)
                M = Ms[k]
                assert M is not None
                rows[:, c0 : c0 + 6] += J[:, 0:6] @ M
            rows[:, o_v + 3 * k : o_v + 3 * k + 3] += J[:, 6:9]
            rows[:, o_b : o_b + 6] += J[:, 9:15]
        JtL = rows.T @ info
        H += JtL @ rows
        b += JtL @ r
    if H is not None:  # a velocity without IMU factors (gap) stays put: a negligible prior
        iv = np.arange(o_v, o_b)
        H[iv, iv] += 1e-6
    # bias prior (soft random walk from the previous window)
    sig = np.array([win.bias_sigma_gyro_rad_s] * 3 + [win.bias_sigma_accel_m_s2] * 3)
    rb = np.concatenate([bg - win.bg0, ba - win.ba0]) / sig
    cost += 0.5 * float(rb @ rb)
    if H is not None and b is not None:
        idx = np.arange(o_b, o_b + 6)
        H[idx, idx] += 1.0 / sig**2
        b[o_b : o_b + 6] += rb / sig
    # depth factors
    if np.isfinite(win.depth_origin_m):
        p_bd = np.zeros(3) if win.p_b_depth is None else win.p_b_depth
        w_d = 1.0 / win.depth_sigma_m**2
        for k in range(nk):
            d = float(win.depth_m[k])
            if not np.isfinite(d):
                continue
            s = states[k]
            r_d = float((s.p_w + s.R_wb @ p_bd)[2] - (d - win.depth_origin_m))
            cost += 0.5 * w_d * r_d * r_d
            if H is None or b is None or k < n_fixed:
                continue
            j_nav = np.zeros(6)
            j_nav[0:3] = -(s.R_wb @ hat(p_bd))[2]
            j_nav[5] = 1.0
            M = Ms[k]
            assert M is not None
            row = np.zeros(D)
            c0 = 6 * (k - n_fixed)
            row[c0 : c0 + 6] = j_nav @ M
            H += w_d * np.outer(row, row)
            b += w_d * r_d * row
    return cost, H, b


# ---- Numba kernel of vi_normal_equations (the Python version above is the reference) ------


@numba.njit(cache=True, nogil=True)
def _hat(w: np.ndarray) -> np.ndarray:
    K = np.zeros((3, 3))
    K[0, 1], K[0, 2] = -w[2], w[1]
    K[1, 0], K[1, 2] = w[2], -w[0]
    K[2, 0], K[2, 1] = -w[1], w[0]
    return K


@numba.njit(cache=True, nogil=True)
def _exp(w: np.ndarray) -> np.ndarray:
    th = np.sqrt(w[0] ** 2 + w[1] ** 2 + w[2] ** 2)
    K = _hat(w)
    if th < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + np.sin(th) / th * K + (1.0 - np.cos(th)) / (th * th) * K @ K


@numba.njit(cache=True, nogil=True)
def _log(R: np.ndarray) -> np.ndarray:
    c = min(1.0, max(-1.0, (R[0, 0] + R[1, 1] + R[2, 2] - 1.0) * 0.5))
    th = np.arccos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-6:
        return 0.5 * w
    if np.pi - th < 1e-4:  # axis from the symmetric part near pi
        B = 0.5 * (R + np.eye(3))
        k = np.argmax(np.diag(B))
        a = np.ascontiguousarray(B[:, k]) / np.sqrt(max(B[k, k], 1e-300))
        if a @ w < 0.0:
            a = -a
        return th * a / np.sqrt(a @ a)
    return th / (2.0 * np.sin(th)) * w


@numba.njit(cache=True, nogil=True)
def _jr(w: np.ndarray, inverse: bool) -> np.ndarray:
    th = np.sqrt(w[0] ** 2 + w[1] ** 2 + w[2] ** 2)
    K = _hat(w)
    if th < 1e-6:
        return np.eye(3) + 0.5 * K + K @ K / 12.0 if inverse else np.eye(3) - 0.5 * K + K @ K / 6.0
    if inverse:
        return np.eye(3) + 0.5 * K + (
            1.0 / (th * th) - (1.0 + np.cos(th)) / (2.0 * th * np.sin(th))
        ) * K @ K
    return np.eye(3) - (1.0 - np.cos(th)) / (th * th) * K + (th - np.sin(th)) / th**3 * K @ K


@numba.njit(cache=True, nogil=True)
def _vi_kernel(
    R_wb: np.ndarray, p_wb: np.ndarray, v: np.ndarray, bg: np.ndarray, ba: np.ndarray,
    M: np.ndarray, n_fixed: int, g: np.ndarray,
    valid: np.ndarray, dR: np.ndarray, dv: np.ndarray, dp: np.ndarray, jac: np.ndarray,
    bg0: np.ndarray, ba0: np.ndarray, T: np.ndarray, info: np.ndarray,
    prior_sig: np.ndarray, prior_c: np.ndarray,
    depth: np.ndarray, depth_origin: float, w_depth: float, p_bd: np.ndarray,
    H: np.ndarray, b: np.ndarray, want: bool,
) -> float:
    """Cost of all factors; with ``want`` adds their J^T L J and J^T L r into H, b."""
    nk = R_wb.shape[0]
    n_free = nk - n_fixed
    o_v = 6 * n_free
    o_b = o_v + 3 * nk
    D = o_b + 6
    cost = 0.0
    for i in range(nk - 1):
        if not valid[i]:
            continue
        j = i + 1
        dbg = bg - bg0
        dba = ba - ba0
        Tij = T[i]
        dRc = dR[i] @ _exp(jac[i, 0] @ dbg)
        dvc = dv[i] + jac[i, 1] @ dbg + jac[i, 2] @ dba
        dpc = dp[i] + jac[i, 3] @ dbg + jac[i, 4] @ dba
        RiT = R_wb[i].T.copy()
        eR = np.ascontiguousarray(dRc.T) @ RiT @ R_wb[j]
        rR = _log(eR)
        av = v[j] - v[i] - g * Tij
        ap = p_wb[j] - p_wb[i] - v[i] * Tij - 0.5 * g * Tij * Tij
        r = np.empty(9)
        r[0:3] = rR
        r[3:6] = RiT @ av - dvc
        r[6:9] = RiT @ ap - dpc
        L = info[i]
        cost += 0.5 * (r @ (L @ r))
        if not want:
            continue
        Jri = _jr(rR, True)
        Ji = np.zeros((9, 15))
        Jj = np.zeros((9, 15))
        Ji[0:3, 0:3] = -Jri @ np.ascontiguousarray(R_wb[j].T) @ R_wb[i]
        Jj[0:3, 0:3] = Jri
        Ji[0:3, 9:12] = -Jri @ np.ascontiguousarray(eR.T) @ _jr(jac[i, 0] @ dbg, False) @ jac[i, 0]
        Ji[3:6, 0:3] = _hat(RiT @ av)
        Ji[3:6, 6:9] = -RiT
        Jj[3:6, 6:9] = RiT
        Ji[3:6, 9:12] = -jac[i, 1]
        Ji[3:6, 12:15] = -jac[i, 2]
        Ji[6:9, 0:3] = _hat(RiT @ ap)
        Ji[6:9, 3:6] = -RiT
        Ji[6:9, 6:9] = -RiT * Tij
        Jj[6:9, 3:6] = RiT
        Ji[6:9, 9:12] = -jac[i, 3]
        Ji[6:9, 12:15] = -jac[i, 4]
        rows = np.zeros((9, D))
        for k, J in ((i, Ji), (j, Jj)):
            if k >= n_fixed:
                c0 = 6 * (k - n_fixed)
                rows[:, c0 : c0 + 6] += np.ascontiguousarray(J[:, 0:6]) @ M[k]
            rows[:, o_v + 3 * k : o_v + 3 * k + 3] += J[:, 6:9]
            rows[:, o_b : o_b + 6] += J[:, 9:15]
        JtL = np.ascontiguousarray(rows.T) @ L
        H += JtL @ rows
        b += JtL @ r
    if want:
        for q in range(o_v, o_b):
            H[q, q] += 1e-6
    for q in range(6):
        x = (bg[q] if q < 3 else ba[q - 3]) - prior_c[q]
        rb = x / prior_sig[q]
        cost += 0.5 * rb * rb
        if want:
            H[o_b + q, o_b + q] += 1.0 / prior_sig[q] ** 2
            b[o_b + q] += rb / prior_sig[q]
    if np.isfinite(depth_origin):
        for k in range(nk):
            d = depth[k]
            if not np.isfinite(d):
                continue
            z = (p_wb[k] + R_wb[k] @ p_bd)[2]
            rd = z - (d - depth_origin)
            cost += 0.5 * w_depth * rd * rd
            if not want or k < n_fixed:
                continue
            jn = np.zeros(6)
            jn[0:3] = -(R_wb[k] @ _hat(p_bd))[2]
            jn[5] = 1.0
            row = jn @ M[k]
            c0 = 6 * (k - n_fixed)
            for a_ in range(6):
                b[c0 + a_] += w_depth * rd * row[a_]
                for b_ in range(6):
                    H[c0 + a_, c0 + b_] += w_depth * row[a_] * row[b_]
    return cost


def vi_normal_equations_fast(
    win: ViWindow,
    R_cw: FloatArray,
    t_cw: FloatArray,
    v_w: FloatArray,
    bg: FloatArray,
    ba: FloatArray,
    n_fixed: int,
    want_system: bool = True,
) -> tuple[float, FloatArray | None, FloatArray | None]:
    """:func:`vi_normal_equations` in one Numba kernel (same result; used by the local BA)."""
    nk = R_cw.shape[0]
    R_wb = np.empty((nk, 3, 3))
    p_wb = np.empty((nk, 3))
    M = np.empty((nk, 6, 6))
    for k in range(nk):
        R_wb[k], p_wb[k] = body_state(R_cw[k], t_cw[k], win.R_bc, win.p_bc)
        M[k] = camera_to_body_jacobian(R_cw[k], win.R_bc, win.p_bc)
    pk = win.packed()
    D = 6 * (nk - n_fixed) + 3 * nk + 6
    H = np.zeros((D, D))
    b = np.zeros(D)
    p_bd = np.zeros(3) if win.p_b_depth is None else np.asarray(win.p_b_depth, np.float64)
    sig = np.array([win.bias_sigma_gyro_rad_s] * 3 + [win.bias_sigma_accel_m_s2] * 3)
    cost = _vi_kernel(
        R_wb, p_wb, np.ascontiguousarray(v_w, np.float64), np.asarray(bg, np.float64),
        np.asarray(ba, np.float64), M, n_fixed, np.asarray(win.g_w, np.float64), *pk,
        sig, np.concatenate([win.bg0, win.ba0]), np.asarray(win.depth_m, np.float64),
        float(win.depth_origin_m), 1.0 / win.depth_sigma_m**2, p_bd, H, b, want_system,
    )  # fmt: skip
    return float(cost), (H if want_system else None), (b if want_system else None)


def warm_up() -> None:
    """Compile (or load from the cache) the window's Numba kernels on a two-keyframe window.

    On a cold Numba cache the first visual-inertial window compiles the kernel (~20 s on a
    slow core) on the mapping thread, and the tracker waits for it once; tools and tests that
    need a prompt first window call this beforehand. (Not at the SLAM node's configure: a cold
    compile would exceed the boot step timeout.)
    """
    pim = Preintegrated()
    pim.integrate(np.zeros((2, 3)), np.tile([0.0, 0.0, -9.81], (2, 1)), np.full(2, 0.008))
    win = ViWindow([pim], np.zeros((2, 3)), np.zeros(3), np.zeros(3), np.array([0.0, 0.0, 9.81]),
                   np.eye(3), np.zeros(3), np.array([0.5, 0.5]), 0.5)
    R = np.tile(np.eye(3), (2, 1, 1))
    t = np.zeros((2, 3))
    vi_normal_equations_fast(win, R, t, win.v_w, win.bg0, win.ba0, 1, True)
    vi_normal_equations_fast(win, R, t, win.v_w, win.bg0, win.ba0, 1, False)

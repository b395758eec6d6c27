"""On-manifold IMU preintegration between keyframes (Forster et al., T-RO 2017; thesis ch. 7-8).

Measurement model (thesis eq. (4.1)): ``omega_meas = omega_b + b_g + eta_g`` and
``acc_meas = R_wb^T (a_w - g_w) + b_a + eta_a``. Between keyframes i and j the measurements
are summarised by (Forster eqs. 33-35)::

    dR_ij = prod_k Exp((omega_k - b_g) dt)
    dv_ij = sum_k dR_ik (acc_k - b_a) dt
    dp_ij = sum_k dv_ik dt + 1/2 dR_ik (acc_k - b_a) dt^2

with the first-order bias Jacobians of Forster app. B (eq. 44 gives the corrected deltas) and
the 9x9 covariance of ``[dphi, dv, dp]`` propagated from the continuous noise densities
(eqs. 62-63, discrete covariance ``sigma^2 / dt``). Residuals and their Jacobians: eq. 45 and
app. C. The sample loop is one Numba kernel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt

from usm_autonomy.slam.so3 import exp_so3, hat, log_so3, right_jacobian, right_jacobian_inv

__all__ = [
    "ImuNoise",
    "PreintegrationError",
    "Preintegrated",
    "NavState",
    "preintegration_residual",
    "preintegration_jacobians",
    "predict",
]

FloatArray = npt.NDArray[np.float64]

# Jacobian block indices in the 15-dim tangent of a NavState: [dphi, dp, dv, dbg, dba]
_PHI, _P, _V, _BG, _BA = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)


class PreintegrationError(ValueError):
    """Bad IMU input for preintegration (shapes, non-finite values, non-positive dt)."""


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time noise densities (thesis table 4.x STIM300 defaults are of this order)."""

    gyro_noise_rad_s_rthz: float = 0.15 * np.pi / 180.0 / 60.0  # 0.15 deg/sqrt(h) ARW
    accel_noise_m_s2_rthz: float = 0.06 / 60.0  # 0.06 m/s/sqrt(h) VRW
    gyro_walk_rad_s2_rthz: float = 1e-5
    accel_walk_m_s3_rthz: float = 1e-4


@numba.njit(cache=True, nogil=True)
def _integrate_kernel(
    omega: np.ndarray,
    acc: np.ndarray,
    dt: np.ndarray,
    bg: np.ndarray,
    ba: np.ndarray,
    q_g: float,
    q_a: float,
    dR: np.ndarray,
    dv: np.ndarray,
    dp: np.ndarray,
    cov: np.ndarray,
    jac: np.ndarray,
) -> None:
    """In-place update of deltas, covariance (9x9) and bias Jacobians (5 x 3x3) by N samples.

    ``jac`` holds dR/dbg, dv/dbg, dv/dba, dp/dbg, dp/dba (Forster app. B).
    """
    eye = np.eye(3)
    A = np.eye(9)
    Bg = np.zeros((9, 3))
    Ba = np.zeros((9, 3))
    for k in range(dt.shape[0]):
        h = dt[k]
        w = omega[k] - bg
        a = acc[k] - ba
        th = np.sqrt(w[0] ** 2 + w[1] ** 2 + w[2] ** 2) * h
        K = np.zeros((3, 3))
        K[0, 1] = -w[2] * h
        K[0, 2] = w[1] * h
        K[1, 0] = w[2] * h
        K[1, 2] = -w[0] * h
        K[2, 0] = -w[1] * h
        K[2, 1] = w[0] * h
        KK = K @ K
        if th < 1e-6:
            dRk = eye + K + 0.5 * KK
            Jr = eye - 0.5 * K + KK / 6.0
        else:
            dRk = eye + np.sin(th) / th * K + (1.0 - np.cos(th)) / (th * th) * KK
            Jr = eye - (1.0 - np.cos(th)) / (th * th) * K + (th - np.sin(th)) / th**3 * KK
        ax = np.zeros((3, 3))
        ax[0, 1] = -a[2]
        ax[0, 2] = a[1]
        ax[1, 0] = a[2]
        ax[1, 2] = -a[0]
        ax[2, 0] = -a[1]
        ax[2, 1] = a[0]
        Rax = dR @ ax
        # covariance, eq. (62): A Sigma A^T + B Q B^T
        A[0:3, 0:3] = dRk.T
        A[3:6, 0:3] = -Rax * h
        A[6:9, 0:3] = -0.5 * Rax * h * h
        A[6:9, 3:6] = eye * h
        Bg[0:3, :] = Jr * h
        Ba[3:6, :] = dR * h
        Ba[6:9, :] = 0.5 * dR * h * h
        cov[:, :] = A @ cov @ A.T + (q_g / h) * (Bg @ Bg.T) + (q_a / h) * (Ba @ Ba.T)
        # bias Jacobians (app. B), p before v before R (each uses the previous values)
        dRdbg = jac[0].copy()
        jac[3] = jac[3] + jac[1] * h - 0.5 * Rax @ dRdbg * h * h
        jac[4] = jac[4] + jac[2] * h - 0.5 * dR * h * h
        jac[1] = jac[1] - Rax @ dRdbg * h
        jac[2] = jac[2] - dR * h
        jac[0] = dRk.T @ dRdbg - Jr * h
        # deltas, eqs. (33-35)
        Ra = dR @ a
        dp[:] = dp + dv * h + 0.5 * Ra * h * h
        dv[:] = dv + Ra * h
        dR[:, :] = dR @ dRk


@dataclass
class NavState:
    """Rotation ``R_wb``, position ``p_w``, velocity ``v_w`` and biases of one keyframe."""

    R_wb: FloatArray
    p_w: FloatArray
    v_w: FloatArray
    bg: FloatArray
    ba: FloatArray

    def retract(self, d: npt.ArrayLike) -> NavState:
        """``R Exp(dphi)``, ``p + dp``, ``v + dv``, ``b + db`` for a 15-vector [phi p v bg ba]."""
        x = np.asarray(d, dtype=np.float64).reshape(15)
        return NavState(
            self.R_wb @ exp_so3(x[_PHI]),
            self.p_w + x[_P],
            self.v_w + x[_V],
            self.bg + x[_BG],
            self.ba + x[_BA],
        )


class Preintegrated:
    """Preintegrated measurements from keyframe i, linearised at biases ``bg0``, ``ba0``."""

    def __init__(
        self,
        bg0: npt.ArrayLike | None = None,
        ba0: npt.ArrayLike | None = None,
        noise: ImuNoise | None = None,
    ) -> None:
        self.bg0 = np.zeros(3) if bg0 is None else np.asarray(bg0, dtype=np.float64).reshape(3)
        self.ba0 = np.zeros(3) if ba0 is None else np.asarray(ba0, dtype=np.float64).reshape(3)
        self.noise = noise or ImuNoise()
        self.dR = np.eye(3)
        self.dv = np.zeros(3)
        self.dp = np.zeros(3)
        self.cov = np.zeros((9, 9))
        self.jac = np.zeros((5, 3, 3))
        self.dt_s = 0.0
        self.n_samples = 0

    @property
    def dR_dbg(self) -> FloatArray:
        return self.jac[0]

    @property
    def dv_dbg(self) -> FloatArray:
        return self.jac[1]

    @property
    def dv_dba(self) -> FloatArray:
        return self.jac[2]

    @property
    def dp_dbg(self) -> FloatArray:
        return self.jac[3]

    @property
    def dp_dba(self) -> FloatArray:
        return self.jac[4]

    def integrate(
        self, omega_rad_s: npt.ArrayLike, acc_m_s2: npt.ArrayLike, dt_s: npt.ArrayLike
    ) -> None:
        """Add N samples; sample k is held constant over ``dt_s[k]`` (Forster's assumption)."""
        w = np.ascontiguousarray(omega_rad_s, dtype=np.float64).reshape(-1, 3)
        a = np.ascontiguousarray(acc_m_s2, dtype=np.float64).reshape(-1, 3)
        h = np.ascontiguousarray(dt_s, dtype=np.float64).reshape(-1)
        if w.shape != a.shape or h.shape[0] != w.shape[0]:
            raise PreintegrationError(
                f"IMU arrays disagree: omega {w.shape}, acc {a.shape}, dt {h.shape}"
            )
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(a)) and np.all(np.isfinite(h))):
            raise PreintegrationError("IMU samples hold NaN or infinite values")
        if h.size and np.min(h) <= 0.0:
            raise PreintegrationError(f"IMU dt must be > 0, got min {np.min(h)}")
        if h.size == 0:
            return
        n = self.noise
        _integrate_kernel(
            w, a, h, self.bg0, self.ba0,
            n.gyro_noise_rad_s_rthz**2, n.accel_noise_m_s2_rthz**2,
            self.dR, self.dv, self.dp, self.cov, self.jac,
        )  # fmt: skip
        self.dt_s += float(np.sum(h))
        self.n_samples += int(h.size)

    def corrected(self, bg: npt.ArrayLike, ba: npt.ArrayLike) -> tuple[FloatArray, ...]:
        """First-order bias-corrected ``(dR, dv, dp)`` at new biases, Forster eq. (44)."""
        dbg = np.asarray(bg, dtype=np.float64).reshape(3) - self.bg0
        dba = np.asarray(ba, dtype=np.float64).reshape(3) - self.ba0
        dR = self.dR @ exp_so3(self.dR_dbg @ dbg)
        dv = self.dv + self.dv_dbg @ dbg + self.dv_dba @ dba
        dp = self.dp + self.dp_dbg @ dbg + self.dp_dba @ dba
        return dR, dv, dp

    def bias_walk_covariance(self) -> FloatArray:
        """6x6 covariance of the bias change over the interval (random walk), [bg, ba]."""
        n = self.noise
        c = np.zeros((6, 6))
        c[:3, :3] = np.eye(3) * n.gyro_walk_rad_s2_rthz**2 * self.dt_s
        c[3:, 3:] = np.eye(3) * n.accel_walk_m_s3_rthz**2 * self.dt_s
        return c

    def covariance_rvp(self) -> FloatArray:
        """9x9 covariance in residual order [r_R, r_v, r_p] (the kernel's order)."""
        return self.cov.copy()


def predict(pim: Preintegrated, si: NavState, g_w: npt.ArrayLike) -> NavState:
    """State at j from state i and the preintegrated deltas (Forster eq. 38), biases kept."""
    g = np.asarray(g_w, dtype=np.float64).reshape(3)
    dR, dv, dp = pim.corrected(si.bg, si.ba)
    T = pim.dt_s
    return NavState(
        si.R_wb @ dR,
        si.p_w + si.v_w * T + 0.5 * g * T * T + si.R_wb @ dp,
        si.v_w + g * T + si.R_wb @ dv,
        si.bg.copy(),
        si.ba.copy(),
    )


def preintegration_residual(
    pim: Preintegrated, si: NavState, sj: NavState, g_w: npt.ArrayLike
) -> FloatArray:
    """9-vector ``[r_R, r_v, r_p]`` of Forster eq. (45) at the biases of state i."""
    g = np.asarray(g_w, dtype=np.float64).reshape(3)
    T = pim.dt_s
    dR, dv, dp = pim.corrected(si.bg, si.ba)
    Ri_T = si.R_wb.T
    r_R = log_so3(dR.T @ Ri_T @ sj.R_wb)
    r_v = Ri_T @ (sj.v_w - si.v_w - g * T) - dv
    r_p = Ri_T @ (sj.p_w - si.p_w - si.v_w * T - 0.5 * g * T * T) - dp
    return np.concatenate([r_R, r_v, r_p])


def preintegration_jacobians(
    pim: Preintegrated, si: NavState, sj: NavState, g_w: npt.ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Jacobians (9x15, 9x15) of the residual w.r.t. the tangents of states i and j (app. C).

    Tangent order [dphi, dp, dv, dbg, dba] as in :meth:`NavState.retract`; the residual
    depends on the biases of state i only.
    """
    g = np.asarray(g_w, dtype=np.float64).reshape(3)
    T = pim.dt_s
    dbg = si.bg - pim.bg0
    dR, _, _ = pim.corrected(si.bg, si.ba)
    Ri_T = si.R_wb.T
    eR = dR.T @ Ri_T @ sj.R_wb
    r_R = log_so3(eR)
    Jr_inv = right_jacobian_inv(r_R)
    Ji = np.zeros((9, 15))
    Jj = np.zeros((9, 15))
    # rotation residual
    Ji[0:3, _PHI] = -Jr_inv @ sj.R_wb.T @ si.R_wb
    Jj[0:3, _PHI] = Jr_inv
    Ji[0:3, _BG] = -Jr_inv @ eR.T @ right_jacobian(pim.dR_dbg @ dbg) @ pim.dR_dbg
    # velocity residual
    Ji[3:6, _PHI] = hat(Ri_T @ (sj.v_w - si.v_w - g * T))
    Ji[3:6, _V] = -Ri_T
    Jj[3:6, _V] = Ri_T
    Ji[3:6, _BG] = -pim.dv_dbg
    Ji[3:6, _BA] = -pim.dv_dba
    # position residual
    Ji[6:9, _PHI] = hat(Ri_T @ (sj.p_w - si.p_w - si.v_w * T - 0.5 * g * T * T))
    Ji[6:9, _P] = -Ri_T
    Ji[6:9, _V] = -Ri_T * T
    Jj[6:9, _P] = Ri_T
    Ji[6:9, _BG] = -pim.dp_dbg
    Ji[6:9, _BA] = -pim.dp_dba
    return Ji, Jj

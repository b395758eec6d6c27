"""IMU preintegration against an analytic trajectory, bias correction, covariance, Gauss-Newton."""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.slam.preintegration import (
    ImuNoise,
    NavState,
    Preintegrated,
    PreintegrationError,
    predict,
    preintegration_jacobians,
    preintegration_residual,
)
from usm_autonomy.slam.so3 import exp_so3, log_so3

G_W = np.array([0.0, 0.0, -9.81])


def _euler(t: float) -> tuple[np.ndarray, np.ndarray]:
    """Angles (roll, pitch, yaw) and their rates."""
    ang = np.array([0.3 * np.sin(1.1 * t), 0.2 * np.sin(0.7 * t + 0.4), 0.5 * t + 0.3 * np.sin(t)])
    rate = np.array([0.33 * np.cos(1.1 * t), 0.14 * np.cos(0.7 * t + 0.4), 0.5 + 0.3 * np.cos(t)])
    return ang, rate


def truth(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """R_wb, p, v, omega_b, specific force f_b of a smooth analytic trajectory at time t."""
    (r, p_, y), (dr, dp_, dy) = _euler(t)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p_), np.sin(p_), np.cos(y), np.sin(y)
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    R = Rz @ Ry @ Rx
    omega = np.array([dr - dy * sp, dp_ * cr + dy * cp * sr, -dp_ * sr + dy * cp * cr])
    w = np.array([0.8, 0.5, 0.9])
    amp = np.array([2.0, 1.5, 0.4])
    pos = amp * np.sin(w * t)
    vel = amp * w * np.cos(w * t)
    acc = -amp * w * w * np.sin(w * t)
    f_b = R.T @ (acc - G_W)
    return R, pos, vel, omega, f_b


def _state(t: float, bg: np.ndarray | None = None, ba: np.ndarray | None = None) -> NavState:
    R, p, v, _, _ = truth(t)
    return NavState(R, p, v, np.zeros(3) if bg is None else bg, np.zeros(3) if ba is None else ba)


def _imu(
    t0: float,
    t1: float,
    rate_hz: float,
    bg: np.ndarray,
    ba: np.ndarray,
    rng: np.random.Generator | None = None,
    noise: ImuNoise | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples held over [t_k, t_k + dt]; taken at the midpoint (second-order accurate)."""
    n = int(round((t1 - t0) * rate_hz))
    dt = (t1 - t0) / n
    w = np.empty((n, 3))
    a = np.empty((n, 3))
    for k in range(n):
        _, _, _, om, f = truth(t0 + (k + 0.5) * dt)
        w[k], a[k] = om + bg, f + ba
    if rng is not None and noise is not None:
        w += rng.normal(size=w.shape) * noise.gyro_noise_rad_s_rthz / np.sqrt(dt)
        a += rng.normal(size=a.shape) * noise.accel_noise_m_s2_rthz / np.sqrt(dt)
    return w, a, np.full(n, dt)


def _pim(
    t0: float,
    t1: float,
    rate: float,
    bg_true: np.ndarray,
    ba_true: np.ndarray,
    bg0: np.ndarray | None = None,
    ba0: np.ndarray | None = None,
) -> Preintegrated:
    pim = Preintegrated(bg0, ba0)
    pim.integrate(*_imu(t0, t1, rate, bg_true, ba_true))
    return pim


def test_preintegration_matches_ground_truth_and_converges() -> None:
    z = np.zeros(3)
    err_R, err_vp = [], []
    for rate in (250.0, 500.0, 1000.0):
        pim = _pim(1.0, 2.0, rate, z, z)
        si, sj = _state(1.0), _state(2.0)
        r = preintegration_residual(pim, si, sj, G_W)
        err_R.append(np.abs(r[:3]).max())
        err_vp.append(np.abs(r[3:]).max())
        pred = predict(pim, si, G_W)
        tol = 0.25 / rate  # Euler step in dv/dp: first order in dt
        np.testing.assert_allclose(pred.p_w, sj.p_w, atol=tol)
        np.testing.assert_allclose(pred.v_w, sj.v_w, atol=tol)
        assert np.linalg.norm(log_so3(pred.R_wb.T @ sj.R_wb)) < 1e-6
    # rotation: exact exponential of midpoint rates -> second order; v, p: first order
    assert err_R[0] / err_R[1] > 3.5 and err_R[1] / err_R[2] > 3.5
    assert 1.8 < err_vp[0] / err_vp[1] < 2.2 and 1.8 < err_vp[1] / err_vp[2] < 2.2
    assert err_R[-1] < 1e-7 and err_vp[-1] < 3e-4


def test_bias_jacobians_match_finite_differences() -> None:
    bg0, ba0 = np.array([0.01, -0.02, 0.005]), np.array([0.05, 0.02, -0.03])
    base = _pim(0.5, 1.3, 400.0, bg0, ba0, bg0, ba0)
    eps = 1e-6
    for k in range(3):
        for which in ("g", "a"):
            d = np.zeros(3)
            d[k] = eps
            pb = _pim(
                0.5,
                1.3,
                400.0,
                bg0,
                ba0,
                bg0 + d if which == "g" else bg0,
                ba0 + d if which == "a" else ba0,
            )
            num_R = log_so3(base.dR.T @ pb.dR) / eps
            num_v = (pb.dv - base.dv) / eps
            num_p = (pb.dp - base.dp) / eps
            if which == "g":
                np.testing.assert_allclose(num_R, base.dR_dbg[:, k], atol=1e-5)
                np.testing.assert_allclose(num_v, base.dv_dbg[:, k], atol=1e-4)
                np.testing.assert_allclose(num_p, base.dp_dbg[:, k], atol=1e-4)
            else:
                np.testing.assert_allclose(num_R, 0.0, atol=1e-9)
                np.testing.assert_allclose(num_v, base.dv_dba[:, k], atol=1e-5)
                np.testing.assert_allclose(num_p, base.dp_dba[:, k], atol=1e-5)


def test_bias_correction_vs_reintegration() -> None:
    bg_true, ba_true = np.array([0.004, -0.006, 0.003]), np.array([0.04, -0.03, 0.05])
    z = np.zeros(3)
    lin = _pim(0.0, 1.0, 500.0, bg_true, ba_true, z, z)  # linearised at zero bias
    ref = _pim(0.0, 1.0, 500.0, bg_true, ba_true, bg_true, ba_true)  # re-integrated
    dR, dv, dp = lin.corrected(bg_true, ba_true)
    raw_R = np.linalg.norm(log_so3(lin.dR.T @ ref.dR))
    raw_v, raw_p = np.linalg.norm(lin.dv - ref.dv), np.linalg.norm(lin.dp - ref.dp)
    cor_R = np.linalg.norm(log_so3(dR.T @ ref.dR))
    cor_v, cor_p = np.linalg.norm(dv - ref.dv), np.linalg.norm(dp - ref.dp)
    assert cor_R < 0.01 * raw_R and cor_v < 0.02 * raw_v and cor_p < 0.02 * raw_p
    assert cor_R < 2e-5 and cor_v < 2e-4 and cor_p < 2e-4  # second order in the bias step


def test_covariance_matches_monte_carlo() -> None:
    noise = ImuNoise(gyro_noise_rad_s_rthz=2e-3, accel_noise_m_s2_rthz=2e-2)
    rng = np.random.default_rng(0)
    z = np.zeros(3)
    si, sj = _state(0.0), _state(0.5)
    res = []
    pim = None
    for _ in range(300):
        pim = Preintegrated(noise=noise)
        pim.integrate(*_imu(0.0, 0.5, 200.0, z, z, rng, noise))
        res.append(preintegration_residual(pim, si, sj, G_W))
    assert pim is not None
    emp = np.cov(np.array(res).T)
    pred = pim.covariance_rvp()
    ratio = np.diag(emp) / np.diag(pred)
    assert np.all(ratio > 0.75) and np.all(ratio < 1.3), ratio


def test_residual_jacobians_match_finite_differences() -> None:
    rng = np.random.default_rng(4)
    pim = _pim(0.2, 0.9, 300.0, np.zeros(3), np.zeros(3))
    si = _state(0.2, rng.normal(scale=0.01, size=3), rng.normal(scale=0.05, size=3))
    sj = _state(0.9).retract(rng.normal(scale=0.05, size=15))
    Ji, Jj = preintegration_jacobians(pim, si, sj, G_W)
    r0 = preintegration_residual(pim, si, sj, G_W)
    eps = 1e-6
    for J, which in ((Ji, "i"), (Jj, "j")):
        num = np.zeros((9, 15))
        for k in range(15):
            d = np.zeros(15)
            d[k] = eps
            a = si.retract(d) if which == "i" else si
            b = sj.retract(d) if which == "j" else sj
            num[:, k] = (preintegration_residual(pim, a, b, G_W) - r0) / eps
        np.testing.assert_allclose(J, num, atol=2e-5)


def test_gauss_newton_recovers_biases_and_velocities() -> None:
    """Inertial-initialisation style problem: poses known, biases and velocities unknown."""
    bg_true, ba_true = np.array([0.01, -0.008, 0.012]), np.array([0.08, -0.05, 0.06])
    t_kf = np.linspace(0.0, 3.0, 7)
    pims = [_pim(a, b, 250.0, bg_true, ba_true) for a, b in zip(t_kf[:-1], t_kf[1:], strict=True)]
    K = len(t_kf)
    R = [truth(t)[0] for t in t_kf]
    p = [truth(t)[1] for t in t_kf]
    v = np.zeros((K, 3))
    bg, ba = np.zeros(3), np.zeros(3)
    for _ in range(8):
        H = np.zeros((6 + 3 * K, 6 + 3 * K))
        g = np.zeros(6 + 3 * K)
        cost = 0.0
        for k, pim in enumerate(pims):
            si = NavState(R[k], p[k], v[k], bg, ba)
            sj = NavState(R[k + 1], p[k + 1], v[k + 1], bg, ba)
            r = preintegration_residual(pim, si, sj, G_W)
            Ji, Jj = preintegration_jacobians(pim, si, sj, G_W)
            J = np.zeros((9, 6 + 3 * K))
            J[:, 0:3], J[:, 3:6] = Ji[:, 9:12], Ji[:, 12:15]
            J[:, 6 + 3 * k : 9 + 3 * k] = Ji[:, 6:9]
            J[:, 9 + 3 * k : 12 + 3 * k] = Jj[:, 6:9]
            W = np.linalg.inv(pim.covariance_rvp() + 1e-12 * np.eye(9))
            H += J.T @ W @ J
            g += J.T @ W @ r
            cost += float(r @ W @ r)
        dx = -np.linalg.solve(H, g)
        bg, ba = bg + dx[0:3], ba + dx[3:6]
        v += dx[6:].reshape(K, 3)
        if np.linalg.norm(dx) < 1e-10:
            break
    np.testing.assert_allclose(bg, bg_true, atol=2e-5)
    np.testing.assert_allclose(ba, ba_true, atol=2e-3)
    for k, t in enumerate(t_kf):
        np.testing.assert_allclose(v[k], truth(t)[2], atol=2e-3)


def test_bad_imu_input() -> None:
    pim = Preintegrated()
    with pytest.raises(PreintegrationError, match="disagree"):
        pim.integrate(np.zeros((3, 3)), np.zeros((2, 3)), np.ones(3))
    with pytest.raises(PreintegrationError, match="dt must be > 0"):
        pim.integrate(np.zeros((2, 3)), np.zeros((2, 3)), np.array([0.01, 0.0]))
    with pytest.raises(PreintegrationError, match="NaN"):
        pim.integrate(np.full((1, 3), np.nan), np.zeros((1, 3)), np.ones(1))
    assert pim.n_samples == 0 and np.allclose(pim.dR, np.eye(3))


def test_exp_log_round_trip() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        phi = rng.normal(size=3)
        phi *= rng.uniform(0, 3.1) / np.linalg.norm(phi)
        np.testing.assert_allclose(log_so3(exp_so3(phi)), phi, atol=1e-9)
    phi = np.array([0.0, 0.0, np.pi - 1e-6])
    np.testing.assert_allclose(log_so3(exp_so3(phi)), phi, atol=1e-5)

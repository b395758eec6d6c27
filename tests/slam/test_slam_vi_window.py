"""Visual-inertial window: IMU / bias / depth factors and their use in the local BA.

A synthetic body trajectory is integrated from piecewise-constant IMU samples with the same
sample-hold model the preintegration assumes, so the factors are exact at the truth; the
camera sees random points in front of it.
"""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.slam.local_mapping import (
    BaJob,
    InertialContext,
    KeyframeObs,
    LocalMappingConfig,
    local_bundle_adjustment,
)
from usm_autonomy.slam.preintegration import Preintegrated
from usm_autonomy.slam.so3 import exp_so3
from usm_autonomy.slam.vi_factors import (
    ViWindow,
    body_state,
    vi_normal_equations,
    vi_normal_equations_fast,
)

G_W = np.array([0.0, 0.0, 9.81])  # map z down
R_BC = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # camera z = body x
P_BC = np.array([0.10, 0.02, -0.05])
CAM = (400.0, 400.0, 322.0, 241.0, 0.12)


def _trajectory(n_kf: int = 7, per_kf: int = 25, dt: float = 0.008, seed: int = 0,
                v0: tuple[float, float, float] = (0.3, 0.05, 0.02)):
    """Body states at keyframes and the IMU samples between them (true biases bg, ba)."""
    rng = np.random.default_rng(seed)
    bg = np.array([5e-5, -3e-5, 6e-5])
    ba = np.array([2e-3, -3e-3, 1.5e-3])
    R, p, v = np.eye(3), np.zeros(3), np.array(v0)
    states = [(R.copy(), p.copy(), v.copy())]
    imu = []
    t = 0.0
    for _ in range(n_kf - 1):
        ws, as_, dts = [], [], []
        for _ in range(per_kf):
            w_b = np.array([0.1 * np.sin(t), 0.15 * np.cos(0.7 * t), 0.3 * np.sin(0.5 * t)])
            a_w = np.array([0.8 * np.cos(3 * t), 0.6 * np.sin(2.3 * t), 0.3 * np.sin(2 * t)])
            f_b = R.T @ (a_w - G_W)
            ws.append(w_b + bg)
            as_.append(f_b + ba)
            dts.append(dt)
            p = p + v * dt + 0.5 * a_w * dt * dt
            v = v + a_w * dt
            R = R @ exp_so3(w_b * dt)
            t += dt
        states.append((R.copy(), p.copy(), v.copy()))
        imu.append((np.array(ws), np.array(as_), np.array(dts)))
    del rng
    return states, imu, bg, ba


def _cams(states):
    out = []
    for R_wb, p_wb, _ in states:
        R_wc = R_wb @ R_BC
        p_wc = p_wb + R_wb @ P_BC
        out.append((R_wc.T, -R_wc.T @ p_wc))
    return out


def test_body_state_inverts_the_camera_pose() -> None:
    states, _, _, _ = _trajectory(n_kf=2)
    (R_cw, t_cw), = _cams(states[1:])
    R_wb, p_wb = body_state(R_cw, t_cw, R_BC, P_BC)
    assert np.allclose(R_wb, states[1][0]) and np.allclose(p_wb, states[1][1])


def _window(states, imu, bg, ba, depth=True, depth_origin=0.3):
    pims = []
    for w, a, dt in imu:
        pim = Preintegrated(np.zeros(3), np.zeros(3))
        pim.integrate(w, a, dt)
        pims.append(pim)
    v = np.array([s[2] for s in states])
    d = np.array([s[1][2] + depth_origin for s in states])
    if not depth:
        d[:] = np.nan
    return ViWindow(pims, v, np.zeros(3), np.zeros(3), G_W, R_BC, P_BC, d,
                    depth_origin if depth else float("nan"))


def test_factors_vanish_at_the_truth_and_their_gradient_matches_finite_differences() -> None:
    states, imu, bg, ba = _trajectory()
    win = _window(states, imu, bg, ba)
    cams = _cams(states)
    R = np.array([c[0] for c in cams])
    t = np.array([c[1] for c in cams])
    v = np.array([s[2] for s in states])
    # at the truth only the bias prior (about zero) costs anything
    c_true, _, _ = vi_normal_equations(win, R, t, v, bg, ba, 1, False)
    sig = np.array([2e-4] * 3 + [5e-3] * 3)
    prior = 0.5 * float(np.sum((np.concatenate([bg, ba]) / sig) ** 2))
    assert c_true == pytest.approx(prior, rel=1e-3, abs=1e-6)
    # perturb, then compare b = J^T Lambda r with the numerical gradient of the cost
    rng = np.random.default_rng(3)
    nf = 1
    Rp, tp = R.copy(), t.copy()
    for k in range(nf, len(R)):
        dR = exp_so3(rng.normal(0, 2e-3, 3))
        Rp[k], tp[k] = dR @ R[k], dR @ t[k] + rng.normal(0, 2e-3, 3)
    vp = v + rng.normal(0, 5e-3, v.shape)
    bgp, bap = bg + 1e-4, ba - 2e-3
    cost, H, b = vi_normal_equations(win, Rp, tp, vp, bgp, bap, nf, True)
    assert H is not None and b is not None
    nk = len(R)

    def f(x: np.ndarray) -> float:
        R2, t2 = Rp.copy(), tp.copy()
        for k in range(nk - nf):
            dR = exp_so3(x[6 * k : 6 * k + 3])
            R2[nf + k] = dR @ Rp[nf + k]
            t2[nf + k] = dR @ tp[nf + k] + x[6 * k + 3 : 6 * k + 6]
        o = 6 * (nk - nf)
        v2 = vp + x[o : o + 3 * nk].reshape(nk, 3)
        bb = x[o + 3 * nk :]
        return vi_normal_equations(win, R2, t2, v2, bgp + bb[:3], bap + bb[3:], nf, False)[0]

    D = b.size
    eps = 1e-7
    grad = np.zeros(D)
    for i in range(D):
        e = np.zeros(D)
        e[i] = eps
        grad[i] = (f(e) - f(-e)) / (2 * eps)
    assert cost > 10 * c_true
    assert np.allclose(b, grad, rtol=2e-3, atol=1e-3 * np.abs(grad).max())


def _job(states, imu, depth_origin: float, scale: float, stereo: bool, seed: int = 1):
    """Keyframes seeing random points; poses and points scaled about the first keyframe."""
    rng = np.random.default_rng(seed)
    cams = _cams(states)
    fx, fy, cx, cy, bl = CAM
    R_wc0, p_wc0 = cams[0][0].T, -cams[0][0].T @ cams[0][1]
    pts_c = np.column_stack([rng.uniform(-3, 3, 300), rng.uniform(-2, 2, 300),
                             rng.uniform(3, 8, 300)])
    pts_w = pts_c @ R_wc0.T + p_wc0 + np.array([0.5, 0.0, 0.0])
    kfs = []
    for k, ((R_cw, t_cw), (_, p_wb, _)) in enumerate(zip(cams, states, strict=True)):
        pc = pts_w @ R_cw.T + t_cw
        u = fx * pc[:, 0] / pc[:, 2] + cx + rng.normal(0, 0.5, len(pc))
        vv = fy * pc[:, 1] / pc[:, 2] + cy + rng.normal(0, 0.5, len(pc))
        ur = u - fx * bl / pc[:, 2] if stereo else np.full(len(pc), np.nan)
        ok = (pc[:, 2] > 0.5) & (u > 0) & (u < 644) & (vv > 0) & (vv < 482)
        R_wc, p_wc = R_cw.T, -R_cw.T @ t_cw
        p_wc_s = p_wc0 + scale * (p_wc - p_wc0)
        kfs.append(KeyframeObs(
            k, k * 200_000_000, R_wc, p_wc_s, np.flatnonzero(ok).astype(np.int64),
            np.column_stack([u, vv])[ok], ur[ok],
            imu=None if k == 0 else imu[k - 1], v_w=np.zeros(3),
            depth_m=float(p_wb[2] + depth_origin),
        ))
    points = {j: p_wc0 + scale * (pts_w[j] - p_wc0) for j in range(len(pts_w))}
    return kfs, points, pts_w


def _scale_of(res, kfs, states) -> float:
    cams = _cams(states)
    p0 = -cams[0][0].T @ cams[0][1]
    est = np.array([res.p_wc[kf.kf_id] - p0 for kf in kfs[1:]])
    true = np.array([-c[0].T @ c[1] - p0 for c in cams[1:]])
    return float(np.sum(est * true) / np.sum(true * true))


def test_imu_factors_recover_the_metric_scale_of_a_monocular_window() -> None:
    states, imu, bg, ba = _trajectory(seed=2)
    ctx = InertialContext(G_W, R_BC, P_BC, np.zeros(3), np.zeros(3), float("nan"))
    cfg = LocalMappingConfig(max_nfev=30, threaded=False)
    kfs, points, _ = _job(states, imu, 0.0, 1.3, stereo=False)
    vis = local_bundle_adjustment(BaJob(kfs, dict(points), 2), *CAM, cfg)
    kfs, points, _ = _job(states, imu, 0.0, 1.3, stereo=False)
    vi = local_bundle_adjustment(BaJob(kfs, dict(points), 1, ctx), *CAM, cfg)
    s_vis, s_vi = _scale_of(vis, kfs, states), _scale_of(vi, kfs, states)
    assert abs(s_vis - 1.3) < 0.05  # vision alone keeps the gauge's (wrong) scale
    assert abs(s_vi - 1.0) < 0.03, s_vi
    v_true = np.array([s[2] for s in states])
    v_est = np.array([vi.v_w[kf.kf_id] for kf in kfs])
    assert np.max(np.linalg.norm(v_est - v_true, axis=1)) < 0.03
    assert vi.cost_inertial > 0.0 and vi.bg is not None and vi.ba is not None


def test_depth_factor_recovers_the_scale_of_a_descending_monocular_window() -> None:
    """No IMU: the depth readings alone give the metric scale of the vertical motion."""
    states, imu, _, _ = _trajectory(seed=4, v0=(0.3, 0.05, 0.25))
    ctx = InertialContext(G_W, R_BC, P_BC, np.zeros(3), np.zeros(3), 0.3)
    cfg = LocalMappingConfig(max_nfev=30, threaded=False, depth_sigma_m=0.002)
    kfs, points, _ = _job(states, imu, 0.3, 1.3, stereo=False)
    for kf in kfs:
        kf.imu = None
    res = local_bundle_adjustment(BaJob(kfs, dict(points), 1, ctx), *CAM, cfg)
    assert abs(_scale_of(res, kfs, states) - 1.0) < 0.03
    no_depth = LocalMappingConfig(max_nfev=30, threaded=False, depth_factors=False)
    kfs, points, _ = _job(states, imu, 0.3, 1.3, stereo=False)
    for kf in kfs:
        kf.imu = None
    res = local_bundle_adjustment(BaJob(kfs, dict(points), 1, ctx), *CAM, no_depth)
    assert res.bg is None  # nothing inertial left: a plain visual window


def test_numba_kernel_matches_the_reference_factors() -> None:
    states, imu, bg, ba = _trajectory(seed=5)
    win = _window(states, imu, bg, ba)
    win.p_b_depth = np.array([0.2, -0.1, 0.05])
    win.pims[2] = None  # an IMU gap
    win.info[2] = None
    win._packed = None
    cams = _cams(states)
    rng = np.random.default_rng(9)
    R = np.array([exp_so3(rng.normal(0, 1e-3, 3)) @ c[0] for c in cams])
    t = np.array([c[1] + rng.normal(0, 1e-3, 3) for c in cams])
    v = np.array([s[2] for s in states]) + rng.normal(0, 1e-2, (len(states), 3))
    for nf in (1, 2):
        c0, H0, b0 = vi_normal_equations(win, R, t, v, bg + 1e-4, ba, nf, True)
        c1, H1, b1 = vi_normal_equations_fast(win, R, t, v, bg + 1e-4, ba, nf, True)
        assert c1 == pytest.approx(c0, rel=1e-9)
        np.testing.assert_allclose(H1, H0, rtol=1e-8, atol=1e-8 * np.abs(H0).max())
        np.testing.assert_allclose(b1, b0, rtol=1e-8, atol=1e-8 * np.abs(b0).max())
        assert vi_normal_equations_fast(win, R, t, v, bg, ba, nf, False)[1] is None

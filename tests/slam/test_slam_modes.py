"""Mono and mono-inertial modes: two-view initialisation, inertial alignment, odometry runs."""

from __future__ import annotations

import numpy as np
import pytest
from test_slam_odometry import CAM, G_W, T0_NS, _pose, _sequence

from usm_autonomy.core.geometry import rot_to_quat
from usm_autonomy.core.messages import SlamStatus
from usm_autonomy.slam.evaluation import align_trajectory, ate
from usm_autonomy.slam.inertial_init import InertialInitConfig, align_visual_inertial
from usm_autonomy.slam.mono_init import TwoView, triangulate_views, two_view_init
from usm_autonomy.slam.odometry import OdometryConfig, StereoOdometry
from usm_autonomy.slam.preintegration import Preintegrated
from usm_autonomy.slam.so3 import exp_so3, log_so3
from usm_autonomy.slam.trajectory_io import Trajectory

K = np.array([[CAM.fx, 0.0, CAM.cx], [0.0, CAM.fy, CAM.cy], [0.0, 0.0, 1.0]])


def _project(pw: np.ndarray, R_wc: np.ndarray, p_wc: np.ndarray) -> np.ndarray:
    pc = (pw - p_wc) @ R_wc
    return np.column_stack(
        [CAM.fx * pc[:, 0] / pc[:, 2] + CAM.cx, CAM.fy * pc[:, 1] / pc[:, 2] + CAM.cy]
    )


def test_two_view_init_recovers_relative_pose() -> None:
    rng = np.random.default_rng(1)
    pw = np.column_stack(
        [rng.uniform(-2, 2, 300), rng.uniform(-1.5, 1.5, 300), rng.uniform(3, 8, 300)]
    )
    R1, p1 = exp_so3([0.02, -0.05, 0.01]), np.array([0.4, 0.05, 0.1])
    uv0 = _project(pw, np.eye(3), np.zeros(3))
    uv1 = _project(pw, R1, p1)
    tv = two_view_init(uv0, uv1, K, min_points=50, min_pixel_shift=5.0)
    assert isinstance(tv, TwoView), tv
    np.testing.assert_allclose(tv.R_10, R1.T, atol=2e-3)
    c1 = -tv.R_10.T @ tv.t_10  # camera 1 centre, unit baseline
    np.testing.assert_allclose(c1, p1 / np.linalg.norm(p1), atol=5e-3)
    # points up to the same scale as the baseline
    s = np.linalg.norm(p1)
    np.testing.assert_allclose(tv.p_c0 * s, pw[tv.index], rtol=2e-2, atol=2e-2)
    # not enough parallax -> a reason, not an exception
    reason = two_view_init(uv0, uv0 + 0.5, K, min_points=50, min_pixel_shift=5.0)
    assert isinstance(reason, str) and "parallax" in reason
    assert "tracked features" in str(two_view_init(uv0[:10], uv1[:10], K, min_points=50))


def test_triangulate_views_checks_cheirality_and_parallax() -> None:
    pw = np.array([[0.0, 0.0, 5.0], [0.5, 0.2, 4.0], [0.1, 0.1, 5.0]])
    R0, c0 = np.eye(3), np.zeros(3)
    R1, c1 = np.eye(3), np.array([0.5, 0.0, 0.0])
    uv0, uv1 = _project(pw, R0, c0), _project(pw, R1, c1)
    uv1[2] += 15.0  # inconsistent observation: reprojection check rejects it
    p, ok = triangulate_views(R0, c0, uv0, R1, c1, uv1, K)
    assert ok.tolist() == [True, True, False]
    np.testing.assert_allclose(p[:2], pw[:2], atol=1e-6)
    _, ok2 = triangulate_views(R0, c0, uv0, R1, np.array([0.001, 0, 0]), uv0, K)
    assert not ok2.any()  # no baseline: below the parallax threshold


def _imu_window(t0: float, t1: float, rate: float = 200.0):
    """Analytic gyro and specific force of the test trajectory (camera = body)."""
    ts = np.arange(t0, t1, 1.0 / rate)
    h = 1e-3
    w, a = [], []
    for t in ts:
        R0, p0 = _pose(t)
        R1, p1 = _pose(t + h)
        _, pm = _pose(t - h)
        acc = (p1 - 2 * p0 + pm) / (h * h)
        w.append(log_so3(R0.T @ R1) / h)
        a.append(R0.T @ (acc - G_W))
    return ts, np.array(w), np.array(a)


def _preintegrated(t_kf: np.ndarray) -> tuple[list[Preintegrated], np.ndarray]:
    """Preintegrated IMU between consecutive keyframe times, and all specific-force samples."""
    pims, acc = [], []
    for t0, t1 in zip(t_kf[:-1], t_kf[1:], strict=True):
        ts, w, a = _imu_window(t0, t1)
        pim = Preintegrated()
        pim.integrate(w, a, np.full(ts.size, 1.0 / 200.0))
        pims.append(pim)
        acc.append(a)
    return pims, np.vstack(acc)


def test_inertial_alignment_recovers_scale_and_gravity() -> None:
    t_kf = np.arange(0.0, 3.0, 0.25)
    R_wb = [_pose(t)[0] for t in t_kf]
    p_true = np.array([_pose(t)[1] for t in t_kf])
    s_true = 2.5
    p_vis = p_true / s_true
    pims, acc = _preintegrated(t_kf)
    res = align_visual_inertial(
        list(t_kf), R_wb, p_vis, pims, acc, np.zeros(3), InertialInitConfig()
    )
    assert not isinstance(res, str), res
    assert res.scale == pytest.approx(s_true, rel=0.02)
    np.testing.assert_allclose(res.g_w, G_W, atol=0.05)
    assert abs(res.gravity_free_m_s2 - 9.81) < 0.1
    np.testing.assert_allclose(res.bg, 0.0, atol=1e-3)
    # success criteria give reasons
    few = align_visual_inertial(list(t_kf[:3]), R_wb[:3], p_vis[:3], pims[:2], acc, np.zeros(3))
    assert isinstance(few, str) and "keyframes" in few
    still = align_visual_inertial(
        list(t_kf), R_wb, p_vis, pims, np.tile(-G_W, (50, 1)), np.zeros(3)
    )
    assert isinstance(still, str) and "excitation" in still


def _run_mode(mode: str, n: int):
    odo = StereoOdometry(CAM, OdometryConfig(mode=mode, init_min_shift_px=8.0))  # type: ignore[arg-type]
    est, gt, states, reasons = [], [], [], []
    t_last = None
    for t_ns, R, p, left, right in _sequence(n):
        t = (t_ns - T0_NS) * 1e-9
        if mode.endswith("inertial"):
            ts, w, a = _imu_window(t - 0.5 if t_last is None else t_last, t)
            for tk, wk, ak in zip(ts, w, a, strict=True):
                odo.add_imu(T0_NS + int(round(tk * 1e9)), wk, ak)
        t_last = t
        res = odo.process(t_ns, left, right)
        states.append(res.status)
        reasons.append(res.reason)
        if res.status in (SlamStatus.TRACKING, SlamStatus.INITIALISING) and (
            res.metric or mode == "mono"
        ):
            est.append((t_ns * 1e-9, res.p_mb, rot_to_quat(res.R_mb)))
            gt.append((t_ns * 1e-9, p, rot_to_quat(R)))

    def tr(rows):
        if not rows:
            return []
        return Trajectory(*(np.array([r[k] for r in rows]) for k in range(3)))

    return odo, tr(est), tr(gt), states, reasons


@pytest.mark.slow
def test_mono_mode_initialises_and_tracks_up_to_scale() -> None:
    odo, est, gt, states, reasons = _run_mode("mono", 60)
    assert states[0] is SlamStatus.NOT_INITIALISED and "reference" in reasons[0]
    assert SlamStatus.INITIALISING in states and states[-1] is SlamStatus.TRACKING
    assert SlamStatus.LOST not in states
    e_al, al = align_trajectory(est, gt, "sim3")
    assert ate(e_al, gt).rmse < 0.03
    assert odo.n_keyframes >= 3 and not odo.scale_known


@pytest.mark.slow
def test_mono_inertial_waits_while_scale_is_unobservable() -> None:
    # the test trajectory accelerates by ~0.1 m/s^2 only: the scale's least-squares sigma stays
    # above the criterion, so the mode stays initialising with the reason and emits no metric pose
    odo, est, gt, states, reasons = _run_mode("mono_inertial", 70)
    assert any("inertial init not yet possible" in r for r in reasons)
    assert not odo.scale_known and odo.inertial_result is None
    assert SlamStatus.LOST not in states and states[-1] is SlamStatus.INITIALISING
    assert len(est) == 0


def test_inertial_alignment_is_robust_to_jittered_visual_rotations() -> None:
    """A monocular map's keyframe rotations jitter by ~0.4 deg before bundle adjustment; the
    alignment takes the body rotations from the gyro (chained from the first keyframe), so the
    scale stays right, whereas rotating the IMU deltas with the jittered rotations biases it."""
    t_kf = np.arange(0.0, 3.0, 0.25)
    rng = np.random.default_rng(4)
    R_true = [_pose(t)[0] for t in t_kf]
    R_jit = [R @ exp_so3(rng.normal(0.0, 0.007, 3)) for R in R_true]
    s_true = 2.5
    p_vis = np.array([_pose(t)[1] for t in t_kf]) / s_true
    pims, acc = _preintegrated(t_kf)
    cfg = InertialInitConfig(max_scale_rel_sigma=1.0)
    res = align_visual_inertial(list(t_kf), R_jit, p_vis, pims, acc, np.zeros(3), cfg)
    assert not isinstance(res, str), res
    assert res.scale == pytest.approx(s_true, rel=0.03)
    np.testing.assert_allclose(res.bg, 0.0, atol=2e-4)  # the prior keeps the jitter out
    visual = InertialInitConfig(max_scale_rel_sigma=1.0, gyro_rotations=False)
    old = align_visual_inertial(
        list(t_kf), R_jit, p_vis, pims, acc, np.zeros(3), visual
    )
    err_old = abs(old.scale / s_true - 1.0) if not isinstance(old, str) else np.inf
    assert err_old > 2 * abs(res.scale / s_true - 1.0)


@pytest.mark.slow
def test_mono_inertial_initialises_a_map_restarted_after_a_loss_on_its_own_keyframes() -> None:
    """A monocular map lost (here after its inertial initialisation, at frame 69) restarts
    unscaled; the new map is initialised again from its own keyframes and IMU samples only,
    scaled about its first keyframe. Mixing in the lost map's keyframes gave a scale of 2.9
    instead of 1 here. The test trajectory accelerates gently: the scale criterion is relaxed."""
    init = InertialInitConfig(min_keyframes=5, max_scale_rel_sigma=1.0)
    odo = StereoOdometry(CAM, OdometryConfig(
        mode="mono_inertial", init_min_shift_px=8.0, inertial_init=init, imu_time_offset_s=0.0
    ))  # ideal IMU: no filter delay
    t_last = None
    lost_at = 100
    black = set(range(lost_at, lost_at + 3))
    known, est, gt = [], [], []
    t_restart = None
    for k, (t_ns, R, p, left, right) in enumerate(_sequence(220)):
        t = (t_ns - T0_NS) * 1e-9
        ts, w, a = _imu_window(t - 0.5 if t_last is None else t_last, t)
        for tk, wk, ak in zip(ts, w, a, strict=True):
            odo.add_imu(T0_NS + int(round(tk * 1e9)), wk, ak)
        t_last = t
        if k in black:
            left = np.zeros_like(left)
        was_lost = odo.status is SlamStatus.LOST
        res = odo.process(t_ns, left, right)
        if was_lost and res.status is SlamStatus.INITIALISING and t_restart is None:
            t_restart = t_ns
        if t_restart is not None and odo._vi_kfs:
            assert odo._vi_kfs[0][0] >= t_restart - 1_000_000_000  # the new map's keyframes only
        known.append(odo.scale_known)
        if k > lost_at + 3 and res.metric and res.status is SlamStatus.TRACKING:
            est.append((t_ns * 1e-9, res.p_mb, rot_to_quat(res.R_mb)))
            gt.append((t_ns * 1e-9, p, rot_to_quat(R)))
    assert t_restart is not None and known[lost_at - 1] and not all(known[lost_at:])
    assert known[-1], "the restarted map never got its scale"
    assert len(est) >= 10
    e = Trajectory(*(np.array([r[j] for r in est]) for j in range(3)))
    g = Trajectory(*(np.array([r[j] for r in gt]) for j in range(3)))
    _, al = align_trajectory(e, g, "sim3")
    assert al.scale == pytest.approx(1.0, rel=0.15)


@pytest.mark.slow
def test_stereo_inertial_window_estimates_velocities_and_uses_depth() -> None:
    """Stereo-inertial with an ideal IMU (no filter delay) and a depth sensor: the window's
    keyframe velocities follow the truth, the map's z = 0 is anchored to the depth readings,
    and every keyframe's depth residual is at the sensor's noise level."""
    cfg = OdometryConfig(mode="stereo_inertial", imu_time_offset_s=0.0)
    odo = StereoOdometry(CAM, cfg)
    rng = np.random.default_rng(0)
    g_dir = G_W / np.linalg.norm(G_W)
    depth0 = 12.0  # depth of the scene frame's origin
    t_last = None
    for t_ns, _, _, left, right in _sequence(80):
        t = (t_ns - T0_NS) * 1e-9
        ts, w, a = _imu_window(t - 0.5 if t_last is None else t_last, t)
        for tk, wk, ak in zip(ts, w, a, strict=True):
            tk_ns = T0_NS + int(round(tk * 1e9))
            odo.add_imu(tk_ns, wk, ak)
            odo.add_depth(tk_ns, depth0 + float(_pose(tk)[1] @ g_dir) + rng.normal(0, 0.003))
        t_last = t
        odo.process(t_ns, left, right)
    odo.mapper.join()
    assert odo.status is SlamStatus.TRACKING
    kfs = [odo.local_map.kfs[k] for k in odo.local_map.order]
    assert len(kfs) >= 4 and all(kf.v_w is not None for kf in kfs)
    # truth: the first camera's frame rotated so that gravity is +z (the map's convention)
    R_m0 = odo.keyframes[0].T_map_cam[:3, :3] @ _pose((odo.keyframes[0].t_ns - T0_NS) * 1e-9)[0].T
    errs = []
    for kf in kfs[:-1]:  # the newest keyframe's velocity is still the prediction
        t = (kf.t_ns - T0_NS) * 1e-9
        v_true = (_pose(t + 1e-3)[1] - _pose(t - 1e-3)[1]) / 2e-3
        errs.append(np.linalg.norm(kf.v_w - R_m0 @ v_true))
    assert max(errs) < 0.03, errs
    assert np.isfinite(odo._depth_origin_m)
    for kf in kfs:
        z = odo._depth_sensor_z(kf.R_wc, kf.p_wc)
        assert abs(z - (kf.depth_m - odo._depth_origin_m)) < 0.02

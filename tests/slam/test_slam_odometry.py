"""Stereo(-inertial) odometry on rendered dot-scene sequences: accuracy, states, recovery."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from usm_autonomy.core.geometry import rot_to_quat
from usm_autonomy.core.messages import SlamStatus
from usm_autonomy.slam.evaluation import align_trajectory, ate, end_pose_score, quat_to_rot_batch
from usm_autonomy.slam.local_mapping import LocalMappingConfig
from usm_autonomy.slam.odometry import OdometryConfig, StereoCamera, StereoOdometry
from usm_autonomy.slam.so3 import exp_so3, log_so3
from usm_autonomy.slam.trajectory_io import Trajectory

CAM = StereoCamera(fx=400.0, fy=400.0, cx=322.0, cy=241.0, baseline_m=0.12)
G_W = np.array([0.0, 9.81, 0.0])  # gravity in the scene frame: along the first camera's +y
T0_NS = 1_000_000_000  # sequences start at 1 s so that IMU samples precede the first frame


def _scene(seed: int = 0, n: int = 6000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    pts = np.column_stack([rng.uniform(-6, 6, n), rng.uniform(-4, 4, n), rng.uniform(2.0, 9.0, n)])
    return pts, rng.uniform(1.6, 2.6, n), rng.uniform(90, 255, n)


def _pose(t: float) -> tuple[np.ndarray, np.ndarray]:
    """R_wc, p_wc of the camera (x right, y down, z forward)."""
    p = np.array([0.3 * np.sin(0.6 * t), 0.1 * np.sin(0.4 * t), 0.3 * t])
    R = exp_so3([0.05 * np.sin(0.5 * t), 0.12 * np.sin(0.7 * t), 0.04 * t])
    return R, p


def _render(
    pts: np.ndarray,
    rad: np.ndarray,
    lum: np.ndarray,
    R_wc: np.ndarray,
    p_wc: np.ndarray,
    dx_m: float,
) -> np.ndarray:
    img = np.full((CAM.height, CAM.width), 25, np.uint8)
    pc = (pts - p_wc) @ R_wc  # R_wc^T (p - c)
    pc[:, 0] -= dx_m
    vis = pc[:, 2] > 0.3
    z = pc[vis, 2]
    u = CAM.fx * pc[vis, 0] / z + CAM.cx
    v = CAM.fy * pc[vis, 1] / z + CAM.cy
    r = rad[vis]  # fixed pixel size: the blob centre is the 3-D point at every range
    for ui, vi, ri, li in zip(u, v, r, lum[vis], strict=True):
        if -10 < ui < CAM.width + 10 and -10 < vi < CAM.height + 10:
            cv2.circle(
                img, (int(ui * 16), int(vi * 16)), int(ri * 16), int(li), -1, cv2.LINE_AA, shift=4
            )
    return cv2.GaussianBlur(img, (0, 0), 0.8)


def _sequence(n: int, rate_hz: float = 20.0):
    pts, rad, lum = _scene()
    for k in range(n):
        t = k / rate_hz
        R, p = _pose(t)
        yield (
            T0_NS + int(round(t * 1e9)),
            R,
            p,
            _render(pts, rad, lum, R, p, 0.0),
            _render(pts, rad, lum, R, p, CAM.baseline_m),
        )


def _run(n: int, mode: str, black: set[int] = frozenset(), local_ba: bool = True):  # type: ignore[assignment]
    lm = LocalMappingConfig(enabled=local_ba, threaded=False)
    odo = StereoOdometry(CAM, OdometryConfig(mode=mode, local_mapping=lm))  # type: ignore[arg-type]
    est, gt, states = [], [], []
    for k, (t_ns, R, p, left, right) in enumerate(_sequence(n)):
        if mode == "stereo_inertial":
            # gyro from the analytic pose at 200 Hz (finite differences); the accelerometer sees
            # gravity only (kinematic acceleration left out); camera = body here
            n_imu = 100 if k == 0 else 10
            for j in range(n_imu):
                ta_ns = t_ns - 5_000_000 * (n_imu - j)
                ta = (ta_ns - T0_NS) * 1e-9
                R0, _ = _pose(ta)
                R1, _ = _pose(ta + 0.005)
                odo.add_imu(ta_ns, log_so3(R0.T @ R1) / 0.005, -R0.T @ G_W)
        if k in black:
            left = np.zeros_like(left)
            right = np.zeros_like(right)
        res = odo.process(t_ns, left, right)
        states.append(res.status)
        if res.status in (SlamStatus.TRACKING, SlamStatus.INITIALISING):
            est.append((t_ns * 1e-9, res.p_mb, rot_to_quat(res.R_mb)))
            gt.append((t_ns * 1e-9, p, rot_to_quat(R)))

    def tr(rows):
        return Trajectory(
            np.array([r[0] for r in rows]),
            np.array([r[1] for r in rows]),
            np.array([r[2] for r in rows]),
        )

    return odo, tr(est), tr(gt), states


def test_stereo_odometry_accuracy_and_states() -> None:
    # the tracker alone (motion-only BA); the windowed BA is checked in the next test
    odo, est, gt, states = _run(50, "stereo", local_ba=False)
    assert states[0] is SlamStatus.INITIALISING
    assert all(s is SlamStatus.TRACKING for s in states[1:])
    assert len(est) == 50
    err = ate(est, gt)  # map frame = first camera frame = GT frame: no alignment needed
    assert err.rmse < 0.02, err
    sc = end_pose_score(est, gt)
    assert sc.drift_percent < 2.5, sc
    assert odo.n_keyframes >= 2 and len(odo.keyframes) == odo.n_keyframes
    kf_id, kf_ids, desc = odo.keyframe_orb[-1]
    assert kf_id == odo.keyframes[-1].kf_id and desc.shape == (kf_ids.size, 32)
    assert kf_ids.size > 50
    msg = odo.odometry(1)
    assert msg.frame_id == "map" and msg.q_wb.shape == (4,)
    assert odo.slam_state(1).status is SlamStatus.TRACKING


@pytest.mark.slow
def test_stereo_odometry_with_local_bundle_adjustment() -> None:
    odo, est, gt, states = _run(50, "stereo")
    assert all(s is SlamStatus.TRACKING for s in states[1:])
    assert ate(est, gt).rmse < 0.02
    # measured 3.0 % here against 2.5 % without it: the windowed BA does not improve this
    # scene (see docs/slam.md); the bound catches a broken adjustment, not a tuned one
    assert end_pose_score(est, gt).drift_percent < 4.0
    assert len(odo.mapper.seconds) >= 2 and odo.local_map.order
    assert any(odo.local_map.covisibility.values())


def test_lost_and_recovery_on_black_frames() -> None:
    odo, est, gt, states = _run(40, "stereo", black={20, 21})
    assert states[20] is SlamStatus.LOST
    assert SlamStatus.INITIALISING in states[21:24]
    assert states[-1] is SlamStatus.TRACKING


def test_stereo_inertial_gravity_aligned() -> None:
    odo, est, gt, states = _run(30, "stereo_inertial")
    assert states[-1] is SlamStatus.TRACKING
    # first body pose: map z is gravity-down; the camera's z was horizontal (R0 = I), so the
    # estimated rotation maps camera +y (down in image) onto map +z
    R_est0 = quat_to_rot_batch(est.q_wb[0])[0]
    # (0.5 s accelerometer mean over a slowly rotating pose: ~0.01 rad tilt error)
    np.testing.assert_allclose(R_est0 @ np.array([0, 1.0, 0]), [0, 0, 1.0], atol=0.02)
    # after rigid alignment the trajectory matches
    e_al, _ = align_trajectory(est, gt, "se3")
    assert ate(e_al, gt).rmse < 0.02


def _write_euroc(root, n: int) -> None:
    """A small EuRoC ASL folder of the rendered scene (camera = body, no distortion)."""
    mav = root / "mav0"
    for cam, x in (("cam0", 0.0), ("cam1", CAM.baseline_m)):
        (mav / cam / "data").mkdir(parents=True)
        (mav / cam / "sensor.yaml").write_text(
            "sensor_type: camera\nT_BS:\n  cols: 4\n  rows: 4\n  data: [1.0, 0.0, 0.0, "
            f"{x}, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]\n"
            f"resolution: [{CAM.width}, {CAM.height}]\ncamera_model: pinhole\n"
            f"intrinsics: [{CAM.fx}, {CAM.fy}, {CAM.cx}, {CAM.cy}]\n"
            "distortion_model: radial-tangential\ndistortion_coefficients: [0.0, 0.0, 0.0, 0.0]\n"
        )
    (mav / "state_groundtruth_estimate0").mkdir(parents=True)
    lines = {"cam0": ["#timestamp [ns],filename"], "cam1": ["#timestamp [ns],filename"]}
    gt = ["#timestamp, p_x, p_y, p_z, q_w, q_x, q_y, q_z"]
    for t_ns, R, p, left, right in _sequence(n):
        for cam, img in (("cam0", left), ("cam1", right)):
            cv2.imwrite(str(mav / cam / "data" / f"{t_ns}.png"), img)
            lines[cam].append(f"{t_ns},{t_ns}.png")
        q = rot_to_quat(R)
        gt.append(f"{t_ns},{p[0]},{p[1]},{p[2]},{q[0]},{q[1]},{q[2]},{q[3]}")
    for cam, ls in lines.items():
        (mav / cam / "data.csv").write_text("\n".join(ls) + "\n")
    (mav / "state_groundtruth_estimate0" / "data.csv").write_text("\n".join(gt) + "\n")


def test_cli_slam_run_and_eval_on_euroc_folder(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    import argparse

    from usm_autonomy.slam.cli import register

    _write_euroc(tmp_path / "seq", 25)
    ap = argparse.ArgumentParser()
    register(ap.add_subparsers(dest="cmd"))
    out = tmp_path / "est.txt"
    args = ap.parse_args(
        ["slam", "run", str(tmp_path / "seq"), "--out", str(out), "--mode", "stereo"]
    )
    assert args.func(args) == 0
    assert "tracked 25" in capsys.readouterr().out
    args = ap.parse_args(["slam", "eval", str(out), str(tmp_path / "seq")])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert float(text.split("ATE [m]")[1].split()[0]) < 0.02
    args = ap.parse_args(["slam", "run", str(tmp_path / "nothing"), "--out", str(out)])
    assert args.func(args) == 2
    assert "not an EuRoC ASL folder" in capsys.readouterr().err


async def test_slam_node_publishes_odometry_and_states() -> None:
    import asyncio

    from usm_autonomy.core.bus import Bus
    from usm_autonomy.core.clock import SimClock
    from usm_autonomy.core.messages import ImuSample, StereoFrame
    from usm_autonomy.core.node import NodeContext, WorkerPool
    from usm_autonomy.core.topics import IMU, KEYFRAME, MAP_POINTS, ODOMETRY, SLAM_STATE, STEREO
    from usm_autonomy.slam.node import SlamNode

    bus = Bus()
    pool = WorkerPool(1)
    node = SlamNode(NodeContext(bus, SimClock(0), pool), CAM, OdometryConfig(mode="stereo"))
    states = bus.subscribe(SLAM_STATE)
    odo_sub = bus.subscribe(ODOMETRY)
    kf_sub = bus.subscribe(KEYFRAME)
    pts_sub = bus.subscribe(MAP_POINTS)
    task = asyncio.create_task(node.run())
    try:
        for k, (t_ns, _, _, left, right) in enumerate(_sequence(6)):
            bus.publish(IMU, ImuSample(t_ns - 1000, np.zeros(3), np.array([0.0, -9.81, 0.0])))
            bus.publish(STEREO, StereoFrame(t_ns, k, left, right))
            await asyncio.wait_for(odo_sub.get(), 30.0)
        await asyncio.wait_for(node.wait_ready(), 5.0)
        # a corrupt frame (float image) must not escape the node
        bad = StereoFrame(t_ns + 50_000_000, 99, left.astype(np.float32), right)  # type: ignore[arg-type]
        assert await node.handle(bad) is None
    finally:
        task.cancel()
        pool.shutdown()
    seen = [s.status for s in states.drain()]
    assert seen[:2] == [SlamStatus.INITIALISING, SlamStatus.TRACKING]
    assert seen[-1] is SlamStatus.LOST and node.errors == 1
    assert bus.latest(ODOMETRY) is not None and node.frames == 7
    # keyframes go out with the left image and their map points (what section 16.2 votes on)
    kfs = kf_sub.drain()
    pts = pts_sub.drain()
    assert kfs and len(pts) == len(kfs)
    frames = {t: left for t, _, _, left, _ in _sequence(6)}
    for kf, mp in zip(kfs, pts, strict=True):
        assert kf.image is not None and np.array_equal(kf.image, frames[kf.t_ns])
        assert kf.T_map_cam.shape == (4, 4) and np.allclose(kf.T_map_cam[3], [0, 0, 0, 1])
        assert mp.t_ns == kf.t_ns and len(mp.ids) > 20
        assert set(mp.ids.tolist()) <= set(kf.point_ids.tolist())
        assert mp.p_m.shape == (len(mp.ids), 3) and np.all(np.isfinite(mp.p_m))
        # the points lie in front of the keyframe's camera
        R, c = kf.T_map_cam[:3, :3], kf.T_map_cam[:3, 3]
        assert np.all((mp.p_m - c) @ R[:, 2] > 0.0)

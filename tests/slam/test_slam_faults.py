"""Bad input and faults: defined states, recovery, nothing raises (issue 8, bad input)."""

from __future__ import annotations

import numpy as np
from test_slam_odometry import CAM, G_W, T0_NS, _pose, _sequence

from usm_autonomy.core.messages import SlamStatus
from usm_autonomy.slam.odometry import OdometryConfig, StereoOdometry
from usm_autonomy.slam.so3 import log_so3

N = 36
FRAMES = list(_sequence(N))


def _feed_imu(odo: StereoOdometry, t0_ns: int, t1_ns: int) -> None:
    for ta_ns in range(t0_ns, t1_ns, 5_000_000):
        ta = (ta_ns - T0_NS) * 1e-9
        R0, _ = _pose(ta)
        R1, _ = _pose(ta + 0.005)
        odo.add_imu(ta_ns, log_so3(R0.T @ R1) / 0.005, -R0.T @ G_W)


def _run(mode: str, edit, imu_gap: tuple[int, int] | None = None):  # type: ignore[no-untyped-def]
    """Run the sequence with ``edit(k, left, right) -> (t_ns offset, left, right)`` applied."""
    odo = StereoOdometry(CAM, OdometryConfig(mode=mode))  # type: ignore[arg-type]
    states, poses, est, gt = [], [], [], []
    last = T0_NS - 500_000_000
    for k, (t_ns, _R, p, left, right) in enumerate(FRAMES):
        if mode.endswith("inertial"):
            lo = last
            if imu_gap is None or not (imu_gap[0] <= k < imu_gap[1]):
                _feed_imu(odo, lo, t_ns)
            last = t_ns
        dt, left, right = edit(k, left, right)
        res = odo.process(t_ns + dt, left, right)
        states.append(res.status)
        poses.append(res.p_mb - p)
        est.append(res.p_mb)
        gt.append(p)
    _run.last = (np.array(est), np.array(gt))  # type: ignore[attr-defined]
    return odo, states, poses


def test_saturated_and_featureless_frames_lose_then_recover() -> None:
    def edit(k, left, right):  # type: ignore[no-untyped-def]
        if k == 12:
            return 0, np.full_like(left, 255), np.full_like(right, 255)
        if k == 13:
            return 0, np.full_like(left, 128), np.full_like(right, 128)
        return 0, left, right

    _, states, _ = _run("stereo", edit)
    assert states[12] is SlamStatus.LOST and states[13] is SlamStatus.LOST
    assert SlamStatus.INITIALISING in states[14:17]
    assert states[-1] is SlamStatus.TRACKING


def test_exposure_jump_keeps_or_regains_track() -> None:
    def edit(k, left, right):  # type: ignore[no-untyped-def]
        if k >= 15:  # the camera's exposure halves
            return 0, (left // 2).astype(np.uint8), (right // 2).astype(np.uint8)
        return 0, left, right

    _, states, poses = _run("stereo", edit)
    assert states[-1] is SlamStatus.TRACKING
    assert np.linalg.norm(poses[-1]) < 0.1


def test_imu_gap_falls_back_to_constant_velocity() -> None:
    odo, states, poses = _run("stereo_inertial", lambda k, a, b: (0, a, b), imu_gap=(10, 30))
    assert all(s is SlamStatus.TRACKING for s in states[1:])
    est, gt = _run.last  # type: ignore[attr-defined]
    # the map is gravity-aligned (rotated from the GT frame): compare distances, not vectors
    d_est = np.linalg.norm(est[-1] - est[1])
    d_gt = np.linalg.norm(gt[-1] - gt[1])
    assert abs(d_est - d_gt) < 0.05


def test_out_of_order_and_duplicated_timestamps_are_ignored() -> None:
    def edit(k, left, right):  # type: ignore[no-untyped-def]
        if k == 10:
            return -100_000_000, left, right  # older than frame 9: out of order
        if k == 11:
            return -50_000_000, left, right  # same stamp as frame 10 would have had
        return 0, left, right

    odo, states, _ = _run("stereo", edit)
    assert states[-1] is SlamStatus.TRACKING and SlamStatus.LOST not in states
    # duplicated IMU stamps are dropped as well
    odo.add_imu(T0_NS, np.zeros(3), np.zeros(3))
    n = len(odo._imu)
    odo.add_imu(T0_NS, np.zeros(3), np.zeros(3))
    odo.add_imu(T0_NS, np.full(3, np.nan), np.zeros(3))
    assert len(odo._imu) == n


def test_dropped_right_images_fall_back_to_mono_tracking() -> None:
    def edit(k, left, right):  # type: ignore[no-untyped-def]
        return 0, left, (None if 8 <= k < 30 else right)

    odo, states, poses = _run("stereo", edit)
    assert all(s is SlamStatus.TRACKING for s in states[1:])  # temporal points keep the map alive
    assert np.linalg.norm(poses[-1]) < 0.1

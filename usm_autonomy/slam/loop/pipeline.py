"""Offline odometry + loop closing over an EuRoC ASL folder (``slam loop run``, benchmarks).

Runs :class:`~usm_autonomy.slam.odometry.StereoOdometry` frame by frame and hands each of its
keyframes to a :class:`~usm_autonomy.slam.loop.closer.LoopCloser` (worker thread). Three
trajectories of the body frame come out:

- ``odometry``: the odometry's own poses (loop closure has no effect on them);
- ``online``: each frame corrected with the loop closer's latest ``T_map T_odom^-1`` at the
  time it was tracked (what the node publishes);
- ``final``: each frame re-expressed through its reference keyframe's final corrected pose
  (``T_map(kf) T_odom(kf)^-1 T_odom(frame)``, how ORB-SLAM saves trajectories), limited to
  the map that holds the first keyframe.

``dark`` blanks the images of a time window (a deliberately dark stretch: the tracker is
lost and must relocalise or start a new map that is merged later).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from usm_autonomy.core.geometry import rot_to_quat
from usm_autonomy.core.messages import SlamStatus
from usm_autonomy.slam.frontend import FrontendConfig, StereoRectifier
from usm_autonomy.slam.loop.closer import KeyframeInput, LoopCloser, LoopConfig
from usm_autonomy.slam.loop.keyframe import se3, se3_inv
from usm_autonomy.slam.loop.vocabulary import Vocabulary
from usm_autonomy.slam.odometry import OdometryConfig, StereoCamera, StereoOdometry
from usm_autonomy.slam.runner import RunnerError, euroc_stereo_camera, read_csv_ns
from usm_autonomy.slam.trajectory_io import Trajectory

__all__ = [
    "EurocSequence",
    "LoopRun",
    "LocalisationRun",
    "open_sequence",
    "run_with_loop",
    "run_localisation",
    "trajectory_of",
]

FloatArray = npt.NDArray[np.float64]


@dataclass
class EurocSequence:
    """A rectified stereo EuRoC folder: camera model, frame list, IMU samples."""

    root: Path
    cam: StereoCamera
    rect: StereoRectifier
    t_ns: npt.NDArray[np.int64]
    left: list[Path]
    right: list[Path | None]
    imu_t: npt.NDArray[np.int64]
    imu: FloatArray

    def images(self, k: int) -> tuple[npt.NDArray[np.uint8] | None, npt.NDArray[np.uint8] | None]:
        """Rectified grey images of frame ``k`` (None where a file is unreadable)."""
        left = cv2.imread(str(self.left[k]), cv2.IMREAD_GRAYSCALE)
        rp = self.right[k]
        right = cv2.imread(str(rp), cv2.IMREAD_GRAYSCALE) if rp is not None else None
        if left is None:
            return None, None
        if right is not None:
            return self.rect.rectify(left, right)
        return left, None


def open_sequence(root: Path) -> EurocSequence:
    """Read the calibration and file lists of an EuRoC ASL folder."""
    mav = next((c for c in (root / "mav0", root) if (c / "cam0" / "data.csv").is_file()), None)
    if mav is None:
        raise RunnerError(f"{root}: not an EuRoC ASL folder (no mav0/cam0/data.csv)")
    cam, rect = euroc_stereo_camera(mav)
    t_l, rows_l = read_csv_ns(mav / "cam0" / "data.csv", 2)
    t_r, rows_r = read_csv_ns(mav / "cam1" / "data.csv", 2)
    right_by_t = {int(t): r[0] for t, r in zip(t_r, rows_r, strict=True)}
    left = [mav / "cam0" / "data" / r[0] for r in rows_l]
    right = [
        (mav / "cam1" / "data" / right_by_t[int(t)]) if int(t) in right_by_t else None for t in t_l
    ]
    imu_t = np.zeros(0, dtype=np.int64)
    imu = np.zeros((0, 6))
    if (mav / "imu0" / "data.csv").is_file():
        imu_t, rows = read_csv_ns(mav / "imu0" / "data.csv", 7)
        imu = np.array([[float(v) for v in r[:6]] for r in rows]).reshape(-1, 6)
    return EurocSequence(root, cam, rect, t_l, left, right, imu_t, imu)


def trajectory_of(t_ns: list[int], T_wc: list[FloatArray], cam: StereoCamera) -> Trajectory:
    """Body trajectory from left-camera poses (``T_wb = T_wc T_bc^-1``)."""
    T_cb = se3_inv(se3(cam.R_bc, cam.p_bc))
    if not t_ns:
        return Trajectory(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4)))
    T = np.array([Tw @ T_cb for Tw in T_wc])
    q = np.array([rot_to_quat(Ti[:3, :3]) for Ti in T])
    return Trajectory(np.asarray(t_ns, dtype=np.float64) * 1e-9, T[:, :3, 3], q)


@dataclass
class LoopRun:
    """Everything an offline run produced."""

    odometry: Trajectory
    online: Trajectory
    final: Trajectory
    closer: LoopCloser
    frame_ms: FloatArray
    n_frames: int
    n_lost: int
    n_keyframes: int


def run_with_loop(
    seq: EurocSequence,
    vocab: Vocabulary,
    mode: str = "stereo_inertial",
    cfg: LoopConfig | None = None,
    max_frames: int = 0,
    dark: tuple[float, float] | None = None,
    n_features: int = 300,
    loop: bool = True,
) -> LoopRun:
    """Odometry with the loop closer attached; see the module docstring for the outputs."""
    odo = StereoOdometry(
        seq.cam,
        OdometryConfig(mode=mode, frontend=FrontendConfig(n_features=n_features)),  # type: ignore[arg-type]
    )
    closer = LoopCloser(seq.cam, vocab, cfg)
    n = len(seq.t_ns) if max_frames <= 0 else min(max_frames, len(seq.t_ns))
    k_imu = 0
    t_odo: list[int] = []
    T_odo: list[FloatArray] = []
    T_onl: list[FloatArray] = []
    ref: list[tuple[int, int]] = []  # (frame index in t_odo, reference kf id)
    ms: list[float] = []
    lost = 0
    was_lost = False
    t0_ns = int(seq.t_ns[0]) if n else 0
    T_bc = se3(seq.cam.R_bc, seq.cam.p_bc)
    for k in range(n):
        t_ns = int(seq.t_ns[k])
        left, right = seq.images(k)
        if left is None:
            continue
        if dark is not None and dark[0] <= (t_ns - t0_ns) * 1e-9 < dark[1]:
            left = np.zeros_like(left)
            right = None if right is None else np.zeros_like(right)
        while k_imu < len(seq.imu_t) and seq.imu_t[k_imu] <= t_ns + odo.imu_time_offset_ns:
            odo.add_imu(int(seq.imu_t[k_imu]), seq.imu[k_imu, :3], seq.imu[k_imu, 3:])
            k_imu += 1
        t_start = time.perf_counter()
        res = odo.process(t_ns, left, right)
        if res.is_keyframe and loop:
            kf = odo.keyframes[-1]
            closer.add_keyframe(
                KeyframeInput(
                    kf.kf_id,
                    t_ns,
                    kf.T_map_cam.copy(),
                    left,
                    right,
                    kf.point_ids.copy(),
                    new_segment=was_lost or res.status is SlamStatus.INITIALISING,
                )
            )
        T_wb = se3(res.R_mb, res.p_mb)
        T_wc = T_wb @ T_bc
        T_corr = closer.correct(T_wc) if loop else T_wc
        ms.append(1e3 * (time.perf_counter() - t_start))
        if res.status is SlamStatus.LOST:
            lost += 1
            was_lost = True
        elif res.status in (SlamStatus.TRACKING, SlamStatus.INITIALISING):
            if res.is_keyframe:
                was_lost = False
            if not was_lost and odo.keyframes:
                t_odo.append(t_ns)
                T_odo.append(T_wc)
                T_onl.append(T_corr)
                ref.append((len(t_odo) - 1, odo.keyframes[-1].kf_id))
    closer.wait_idle(600.0)
    closer.close()
    if closer.error is not None:
        raise closer.error
    # final trajectory through the reference keyframes, restricted to the first keyframe's map
    t_fin: list[int] = []
    T_fin: list[FloatArray] = []
    kfs = closer.keyframes
    if kfs:
        main_map = kfs[min(kfs)].map_id
        for i, kf_id in ref:
            kfo = kfs.get(kf_id)
            if kfo is None or kfo.map_id != main_map:
                continue
            t_fin.append(t_odo[i])
            T_fin.append(kfo.T_map @ se3_inv(kfo.T_odom) @ T_odo[i])
    return LoopRun(
        trajectory_of(t_odo, T_odo, seq.cam),
        trajectory_of(t_odo, T_onl, seq.cam),
        trajectory_of(t_fin, T_fin, seq.cam),
        closer,
        np.asarray(ms),
        n,
        lost,
        odo.n_keyframes,
    )


@dataclass
class LocalisationRun:
    """Localisation-mode output: map-frame trajectory and timings."""

    trajectory: Trajectory
    track_ms: FloatArray  # odometry + correction per frame
    anchor_ms: FloatArray  # anchoring per odometry keyframe
    n_frames: int
    n_anchors: int
    n_failed: int


def run_localisation(
    seq: EurocSequence,
    slam_map: LoopCloser,
    mode: str = "stereo_inertial",
    max_frames: int = 0,
    n_features: int = 300,
) -> LocalisationRun:
    """Localisation-only mode over a sequence on a loaded map (no keyframe is added)."""
    from usm_autonomy.slam.loop.localiser import MapLocaliser

    loc = MapLocaliser(slam_map)
    odo = StereoOdometry(
        seq.cam,
        OdometryConfig(mode=mode, frontend=FrontendConfig(n_features=n_features)),  # type: ignore[arg-type]
    )
    n = len(seq.t_ns) if max_frames <= 0 else min(max_frames, len(seq.t_ns))
    T_bc = se3(seq.cam.R_bc, seq.cam.p_bc)
    k_imu = 0
    t_out: list[int] = []
    T_out: list[FloatArray] = []
    track_ms: list[float] = []
    anchor_ms: list[float] = []
    for k in range(n):
        t_ns = int(seq.t_ns[k])
        left, right = seq.images(k)
        if left is None:
            continue
        while k_imu < len(seq.imu_t) and seq.imu_t[k_imu] <= t_ns + odo.imu_time_offset_ns:
            odo.add_imu(int(seq.imu_t[k_imu]), seq.imu[k_imu, :3], seq.imu[k_imu, 3:])
            k_imu += 1
        t0 = time.perf_counter()
        res = odo.process(t_ns, left, right)
        T_wc = se3(res.R_mb, res.p_mb) @ T_bc
        ok = res.status in (SlamStatus.TRACKING, SlamStatus.INITIALISING)
        T_map = loc.pose(T_wc) if ok else None
        track_ms.append(1e3 * (time.perf_counter() - t0))
        if ok and (res.is_keyframe or not loc.localised):
            t1 = time.perf_counter()
            if loc.anchor(t_ns, T_wc, left, right) is not None:
                T_map = loc.pose(T_wc)
            anchor_ms.append(1e3 * (time.perf_counter() - t1))
        if T_map is not None:
            t_out.append(t_ns)
            T_out.append(T_map)
    return LocalisationRun(
        trajectory_of(t_out, T_out, seq.cam),
        np.asarray(track_ms),
        np.asarray(anchor_ms),
        n,
        len(loc.anchors),
        loc.failures,
    )

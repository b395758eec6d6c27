"""Offline odometry over an EuRoC ASL folder: read, rectify, track, write a TUM trajectory.

Reads ``mav0/cam0``, ``mav0/cam1`` (``data.csv`` + PNGs, ``sensor.yaml`` with ``T_BS``,
pinhole intrinsics and radial-tangential distortion) and ``mav0/imu0/data.csv``. The
trajectory written is the body (IMU) pose in the odometry's map frame, one line per tracked
frame; the summary gives frame counts, state counts and per-frame timing.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from usm_autonomy.core.geometry import rot_to_quat
from usm_autonomy.core.messages import SlamStatus
from usm_autonomy.slam.frontend import FrontendConfig, StereoRectifier
from usm_autonomy.slam.local_mapping import LocalMappingConfig
from usm_autonomy.slam.odometry import OdometryConfig, StereoCamera, StereoOdometry
from usm_autonomy.slam.trajectory_io import Trajectory, write_tum

__all__ = [
    "MODES",
    "RunnerError",
    "EurocCamera",
    "RunSummary",
    "read_camera_yaml",
    "read_csv_ns",
    "run_euroc",
]

FloatArray = npt.NDArray[np.float64]

#: odometry modes (``OdometryConfig.mode``), the default first
MODES: tuple[str, ...] = ("stereo_inertial", "stereo", "mono_inertial", "mono")


class RunnerError(ValueError):
    """A dataset folder that cannot be read."""


@dataclass(frozen=True)
class EurocCamera:
    """One camera's ``sensor.yaml``: ``T_BS`` (body <- sensor), intrinsics, distortion, size."""

    T_bs: FloatArray
    K: FloatArray
    dist: FloatArray
    size_wh: tuple[int, int]


@dataclass(frozen=True)
class RunSummary:
    """What ``slam run`` prints."""

    frames: int
    tracked: int
    lost: int
    keyframes: int
    mean_ms: float
    p99_ms: float
    out: Path
    note: str = ""

    def __str__(self) -> str:
        text = (
            f"frames {self.frames}, tracked {self.tracked}, lost {self.lost}, keyframes "
            f"{self.keyframes}\nper-frame time: mean {self.mean_ms:.1f} ms, p99 "
            f"{self.p99_ms:.1f} ms\ntrajectory: {self.out}"
        )
        return text + (f"\n{self.note}" if self.note else "")


def _list_after(text: str, key: str, path: Path) -> list[float]:
    m = re.search(rf"^\s*{key}\s*:\s*\[([^\]]*)\]", text, re.MULTILINE)
    if m is None:
        raise RunnerError(f"{path}: no '{key}: [...]'")
    try:
        return [float(v) for v in m.group(1).replace("\n", " ").split(",") if v.strip()]
    except ValueError as exc:
        raise RunnerError(f"{path}: bad number in '{key}' ({exc})") from None


def read_camera_yaml(path: Path) -> EurocCamera:
    """Parse an EuRoC camera ``sensor.yaml`` (the subset every EuRoC-style file has)."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise RunnerError(f"cannot read {path} ({exc})") from None
    m = re.search(r"T_BS\s*:.*?data\s*:\s*\[([^\]]*)\]", text, re.DOTALL)
    if m is None:
        raise RunnerError(f"{path}: no T_BS data")
    vals = [float(v) for v in m.group(1).replace("\n", " ").split(",") if v.strip()]
    if len(vals) != 16:
        raise RunnerError(f"{path}: T_BS needs 16 values, got {len(vals)}")
    fx, fy, cx, cy = _list_after(text, "intrinsics", path)
    dist = _list_after(text, "distortion_coefficients", path)
    w, h = (int(v) for v in _list_after(text, "resolution", path))
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return EurocCamera(np.array(vals).reshape(4, 4), K, np.array(dist), (w, h))


def read_csv_ns(path: Path, n_cols: int) -> tuple[npt.NDArray[np.int64], list[list[str]]]:
    """Timestamps and remaining fields of an EuRoC CSV (comment lines skipped)."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise RunnerError(f"cannot read {path} ({exc})") from None
    t: list[int] = []
    rows: list[list[str]] = []
    for k, raw in enumerate(lines, start=1):
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        f = [x.strip() for x in s.split(",")]
        if len(f) < n_cols:
            raise RunnerError(f"{path}:{k}: expected {n_cols} columns, got {len(f)}")
        try:
            t.append(int(f[0]))
        except ValueError:
            raise RunnerError(f"{path}:{k}: bad timestamp {f[0]!r}") from None
        rows.append(f[1:])
    return np.asarray(t, dtype=np.int64), rows


def euroc_stereo_camera(mav: Path) -> tuple[StereoCamera, StereoRectifier]:
    """The rectified stereo camera (body extrinsic included) of an EuRoC ``mav0`` folder."""
    c0 = read_camera_yaml(mav / "cam0" / "sensor.yaml")
    c1 = read_camera_yaml(mav / "cam1" / "sensor.yaml")
    T_c1c0 = np.linalg.inv(c1.T_bs) @ c0.T_bs
    rect = StereoRectifier(c0.K, c0.dist, c1.K, c1.dist, T_c1c0[:3, :3], T_c1c0[:3, 3], c0.size_wh)
    R_b_rect = c0.T_bs[:3, :3] @ rect.R_rect0.T
    w, h = c0.size_wh
    cam = StereoCamera(rect.fx, rect.fy, rect.cx, rect.cy, rect.baseline_m, w, h, R_b_rect,
                       c0.T_bs[:3, 3].copy())
    return cam, rect


def read_depth(mav: Path) -> tuple[npt.NDArray[np.int64], FloatArray]:
    """``depth0/data.csv`` (``#timestamp [ns],depth [m],...``); empty when there is none."""
    path = mav / "depth0" / "data.csv"
    if not path.is_file():
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    t, rows = read_csv_ns(path, 2)
    return t, np.array([float(r[0]) for r in rows], dtype=np.float64)


def _mav(root: Path) -> Path:
    for cand in (root / "mav0", root):
        if (cand / "cam0" / "data.csv").is_file():
            return cand
    raise RunnerError(f"{root}: not an EuRoC ASL folder (no mav0/cam0/data.csv)")


def run_euroc(
    root: Path,
    out: Path,
    mode: str = "stereo_inertial",
    max_frames: int = 0,
    n_features: int = 200,
    local_ba: bool = True,
    threaded_ba: bool = True,
) -> RunSummary:
    """Run the odometry over a sequence and write the body trajectory (TUM) to ``out``.

    ``mode`` is one of :data:`MODES`; the mono modes use the left camera only.
    """
    import cv2

    if mode not in MODES:
        raise RunnerError(f"unknown mode {mode!r} (known: {', '.join(MODES)})")
    mono = mode.startswith("mono")

    mav = _mav(root)
    cam, rect = euroc_stereo_camera(mav)
    t_l, rows_l = read_csv_ns(mav / "cam0" / "data.csv", 2)
    t_r, rows_r = read_csv_ns(mav / "cam1" / "data.csv", 2)
    right_by_t = {int(t): r[0] for t, r in zip(t_r, rows_r, strict=True)}
    imu_t = np.zeros(0, dtype=np.int64)
    imu = np.zeros((0, 6))
    if mode.endswith("_inertial"):
        if not (mav / "imu0" / "data.csv").is_file():
            raise RunnerError(f"{mav}: {mode} needs imu0/data.csv")
        imu_t, imu_rows = read_csv_ns(mav / "imu0" / "data.csv", 7)
        imu = np.array([[float(v) for v in r[:6]] for r in imu_rows]).reshape(-1, 6)
    depth_t, depth = read_depth(mav) if mode.endswith("_inertial") else (imu_t[:0], np.zeros(0))
    odo = StereoOdometry(
        cam,
        OdometryConfig(
            mode=mode,  # type: ignore[arg-type]
            frontend=FrontendConfig(n_features=n_features),
            local_mapping=LocalMappingConfig(enabled=local_ba, threaded=threaded_ba),
        ),
    )
    k_imu = k_depth = 0
    times: list[float] = []
    poses: list[tuple[float, FloatArray, FloatArray]] = []
    lost = 0
    n = len(t_l) if max_frames <= 0 else min(max_frames, len(t_l))
    for k in range(n):
        t_ns = int(t_l[k])
        left = cv2.imread(str(mav / "cam0" / "data" / rows_l[k][0]), cv2.IMREAD_GRAYSCALE)
        if left is None:
            continue
        rname = None if mono else right_by_t.get(t_ns)
        right = (
            cv2.imread(str(mav / "cam1" / "data" / rname), cv2.IMREAD_GRAYSCALE) if rname else None
        )
        while k_imu < len(imu_t) and imu_t[k_imu] <= t_ns + odo.imu_time_offset_ns:
            odo.add_imu(int(imu_t[k_imu]), imu[k_imu, :3], imu[k_imu, 3:])
            k_imu += 1
        while k_depth < len(depth_t) and depth_t[k_depth] <= t_ns:
            odo.add_depth(int(depth_t[k_depth]), float(depth[k_depth]))
            k_depth += 1
        t0 = time.perf_counter()
        if right is not None:
            left, right = rect.rectify(left, right)
        elif not rect.identity:
            left = cv2.remap(left, *rect.map0, cv2.INTER_LINEAR)
        res = odo.process(t_ns, left, right)
        times.append(1e3 * (time.perf_counter() - t0))
        if res.status is SlamStatus.LOST:
            lost += 1
        elif res.status in (SlamStatus.TRACKING, SlamStatus.INITIALISING) and (
            res.metric or mode == "mono"
        ):
            poses.append((t_ns * 1e-9, res.p_mb, rot_to_quat(res.R_mb)))
    if not poses:
        raise RunnerError(f"{root}: no frame was tracked")
    traj = Trajectory(
        np.array([p[0] for p in poses]),
        np.array([p[1] for p in poses]),
        np.array([p[2] for p in poses]),
    )
    write_tum(out, traj)
    odo.mapper.join()
    ta = np.array(times)
    note = odo.init_note
    if odo.mapper.seconds:
        ba = 1e3 * np.array(odo.mapper.seconds)
        note = (note + "\n" if note else "") + (
            f"local BA: {ba.size} runs, mean {ba.mean():.1f} ms, max {ba.max():.1f} ms, "
            f"{odo.mapper.skipped} keyframes while busy"
        )
        if odo.inertial_rejections:
            note += f", {odo.inertial_rejections} inertial windows rejected (solved visually)"
    return RunSummary(
        n,
        len(poses),
        lost,
        odo.n_keyframes,
        float(ta.mean()),
        float(np.percentile(ta, 99)),
        out,
        note,
    )

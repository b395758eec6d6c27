"""Stereo(-inertial) visual odometry: motion-only pose optimisation on tracked map points.

Per frame (thesis section 8.1.4 / 8.2.1, with KLT tracks instead of ORB matching):

1. predict the camera pose: constant velocity (stereo) or gyro preintegration between frames
   (stereo-inertial, :mod:`usm_autonomy.slam.preintegration`); project the map points with the
   prediction to seed KLT;
2. motion-only bundle adjustment of the camera pose against fixed map points (eq. (7.1) with
   the pose as the only variable), stereo residual ``[u, v, u_r]`` or mono ``[u, v]``, Huber
   cost with ORB-SLAM's chi-square gates (7.815 stereo, 5.991 mono), four IRLS rounds with
   outlier re-classification;
3. keyframe decision (section 8.1.4: enough points, fewer than ``kf_ratio`` of the reference
   keyframe's points, or ``max_frames_between_kf``), stereo triangulation of new points and
   ORB descriptors of the keyframe's features (kept for place recognition).

State machine: ``not_initialised`` -> ``initialising`` (first stereo keyframe, and in
stereo-inertial mode gravity alignment from the accelerometer) -> ``tracking`` -> ``lost``
(too few inliers; the pose is dead-reckoned and a new local map is started on the next frame
with enough stereo points).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from usm_autonomy.core.geometry import rot_to_quat
from usm_autonomy.core.messages import Keyframe, Odometry, SlamState, SlamStatus
from usm_autonomy.slam.frontend import (
    FrontendConfig,
    StereoFeatures,
    StereoFrontend,
    orb_descriptors,
    triangulate_rectified,
)
from usm_autonomy.slam.preintegration import Preintegrated
from usm_autonomy.slam.so3 import exp_so3

__all__ = [
    "StereoCamera",
    "OdometryConfig",
    "FrameResult",
    "StereoOdometry",
    "optimise_pose",
]

FloatArray = npt.NDArray[np.float64]
Mode = Literal["stereo", "stereo_inertial"]

CHI2_STEREO = 7.815  # 95 % of chi-square with 3 DoF
CHI2_MONO = 5.991  # 2 DoF


@dataclass(frozen=True)
class StereoCamera:
    """Rectified stereo pinhole model and the body-to-left-camera extrinsic ``T_bc``."""

    fx: float
    fy: float
    cx: float
    cy: float
    baseline_m: float
    width: int = 644
    height: int = 482
    R_bc: FloatArray = field(default_factory=lambda: np.eye(3))
    p_bc: FloatArray = field(default_factory=lambda: np.zeros(3))


@dataclass(frozen=True)
class OdometryConfig:
    """Odometry parameters."""

    mode: Mode = "stereo_inertial"
    min_init_points: int = 50
    min_inliers: int = 15
    kf_min_points: int = 50
    kf_ratio: float = 0.6  # thesis 0.9 (with local BA); fewer keyframes drift less here
    min_frames_between_kf: int = 2
    max_frames_between_kf: int = 20
    max_depth_m: float = 40.0
    pixel_sigma: float = 1.0
    seed_klt: bool = True
    orb_on_keyframes: bool = True
    keyframes_kept: int = 50
    gravity_m_s2: float = 9.81
    frontend: FrontendConfig = field(default_factory=FrontendConfig)


@dataclass
class FrameResult:
    """Result of one frame: status, body pose in the map frame, counts."""

    t_ns: int
    status: SlamStatus
    R_mb: FloatArray
    p_mb: FloatArray
    n_inliers: int
    n_map_points: int
    is_keyframe: bool
    reason: str = ""


def optimise_pose(
    R_cw: FloatArray,
    t_cw: FloatArray,
    p_w: FloatArray,
    obs: FloatArray,
    cam: StereoCamera,
    pixel_sigma: float = 1.0,
    rounds: int = 4,
    iters: int = 10,
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]]:
    """Motion-only BA of ``T_cw`` against fixed points; ``obs`` (N, 3) = [u, v, u_r or NaN].

    Gauss-Newton with Huber weights (IRLS) and a left perturbation ``Exp(dtheta)``; after each
    round points above the chi-square gate are excluded (and may return), ORB-SLAM style.
    Returns ``(R_cw, t_cw, inlier_mask)``.
    """
    R, t = R_cw.copy(), t_cw.copy()
    n = p_w.shape[0]
    stereo = np.isfinite(obs[:, 2])
    chi2_gate = np.where(stereo, CHI2_STEREO, CHI2_MONO)
    inlier = np.ones(n, dtype=bool)
    fx, fy, b = cam.fx, cam.fy, cam.baseline_m
    inv_s2 = 1.0 / (pixel_sigma * pixel_sigma)
    for _ in range(rounds):
        for _ in range(iters):
            pc = p_w @ R.T + t
            X, Y, Z = pc[:, 0], pc[:, 1], np.maximum(pc[:, 2], 1e-6)
            u = fx * X / Z + cam.cx
            v = fy * Y / Z + cam.cy
            ur = u - fx * b / Z
            r = np.stack(
                [u - obs[:, 0], v - obs[:, 1], np.where(stereo, ur - obs[:, 2], 0.0)], axis=1
            )
            e2 = np.sum(r * r, axis=1) * inv_s2
            delta = np.sqrt(chi2_gate)
            e = np.sqrt(e2)
            w = np.where(e <= delta, 1.0, delta / np.maximum(e, 1e-12)) * inlier * inv_s2
            Jp = np.zeros((n, 3, 3))
            iz, iz2 = 1.0 / Z, 1.0 / (Z * Z)
            Jp[:, 0, 0] = fx * iz
            Jp[:, 0, 2] = -fx * X * iz2
            Jp[:, 1, 1] = fy * iz
            Jp[:, 1, 2] = -fy * Y * iz2
            Jp[:, 2, 0] = fx * iz
            Jp[:, 2, 2] = -fx * (X - b) * iz2
            Jp[:, 2, :] *= stereo[:, None]
            Jxi = np.zeros((n, 3, 6))  # d p_c / d [dtheta, dt] = [-[p_c]x, I]
            Jxi[:, 0, 1], Jxi[:, 0, 2] = pc[:, 2], -pc[:, 1]
            Jxi[:, 1, 0], Jxi[:, 1, 2] = -pc[:, 2], pc[:, 0]
            Jxi[:, 2, 0], Jxi[:, 2, 1] = pc[:, 1], -pc[:, 0]
            Jxi[:, 0, 3] = Jxi[:, 1, 4] = Jxi[:, 2, 5] = 1.0
            J = np.einsum("nij,njk->nik", Jp, Jxi)
            H = np.einsum("n,nji,njk->ik", w, J, J) + 1e-9 * np.eye(6)
            g = np.einsum("n,nji,nj->i", w, J, r)
            dx = -np.linalg.solve(H, g)
            dR = exp_so3(dx[:3])
            R, t = dR @ R, dR @ t + dx[3:]
            if np.linalg.norm(dx) < 1e-8:
                break
        pc = p_w @ R.T + t
        Z = np.maximum(pc[:, 2], 1e-6)
        u = fx * pc[:, 0] / Z + cam.cx
        v = fy * pc[:, 1] / Z + cam.cy
        ur = u - fx * b / Z
        r2 = (u - obs[:, 0]) ** 2 + (v - obs[:, 1]) ** 2
        r2 = r2 + np.where(stereo, (ur - obs[:, 2]) ** 2, 0.0)
        inlier = (r2 * inv_s2 < chi2_gate) & (pc[:, 2] > 0.05)
        if inlier.sum() < 6:
            break
    return _orthonormalise(R), t, inlier


def _orthonormalise(R: FloatArray) -> FloatArray:
    """Nearest rotation (SVD); keeps products of rotations from drifting off SO(3)."""
    U, _, Vt = np.linalg.svd(R)
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt))
    return U @ D @ Vt


def _gravity_aligned_rotation(f_b: FloatArray) -> FloatArray:
    """``R_mb`` with the map z axis down (NED-like): the specific force at rest maps to -z."""
    a = f_b / np.linalg.norm(f_b)
    target = np.array([0.0, 0.0, -1.0])
    v = np.cross(a, target)
    s, c = np.linalg.norm(v), float(np.dot(a, target))
    if s < 1e-9:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    return exp_so3(v / s * np.arctan2(s, c))


class StereoOdometry:
    """Stereo or stereo-inertial odometry over rectified frames and (optionally) IMU samples."""

    def __init__(
        self, cam: StereoCamera, cfg: OdometryConfig | None = None, frame_id: str = "map"
    ) -> None:
        self.cam = cam
        self.cfg = cfg or OdometryConfig()
        self.frame_id = frame_id
        self.frontend = StereoFrontend(self.cfg.frontend)
        self.status = SlamStatus.NOT_INITIALISED
        self.reason = "no frame yet"
        self._map: dict[int, FloatArray] = {}
        self._R_wc = np.eye(3)
        self._p_wc = np.zeros(3)
        self._vel_R = np.eye(3)  # constant-velocity model: last relative motion (camera)
        self._vel_p = np.zeros(3)
        self._imu: deque[tuple[int, FloatArray, FloatArray]] = deque(maxlen=4000)
        self._last_t_ns: int | None = None
        self._frames_since_kf = 0
        self._kf_points = 0
        self._v_m = np.zeros(3)
        self.n_keyframes = 0
        #: recent keyframes (pose, map-point ids) and their ORB descriptors (for loop closure)
        self.keyframes: deque[Keyframe] = deque(maxlen=self.cfg.keyframes_kept)
        self.keyframe_orb: deque[tuple[int, npt.NDArray[np.int64], npt.NDArray[np.uint8]]] = deque(
            maxlen=self.cfg.keyframes_kept
        )

    # ---- inputs -------------------------------------------------------------------------
    def add_imu(self, t_ns: int, omega_rad_s: npt.ArrayLike, acc_m_s2: npt.ArrayLike) -> None:
        """Queue one IMU sample (out-of-order or duplicated stamps are dropped)."""
        if self._imu and t_ns <= self._imu[-1][0]:
            return
        w = np.asarray(omega_rad_s, dtype=np.float64).reshape(3)
        a = np.asarray(acc_m_s2, dtype=np.float64).reshape(3)
        if np.all(np.isfinite(w)) and np.all(np.isfinite(a)):
            self._imu.append((int(t_ns), w, a))

    def _imu_between(self, t0: int, t1: int) -> tuple[FloatArray, FloatArray, FloatArray]:
        s = [x for x in self._imu if t0 <= x[0] < t1]
        if not s:
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
        ts = np.array([x[0] for x in s] + [t1], dtype=np.int64)
        dt = np.diff(ts).astype(np.float64) * 1e-9
        return np.array([x[1] for x in s]), np.array([x[2] for x in s]), dt

    # ---- helpers ------------------------------------------------------------------------
    def _body_pose(self) -> tuple[FloatArray, FloatArray]:
        R_cb = self.cam.R_bc.T
        R_wb = self._R_wc @ R_cb
        p_wb = self._p_wc - R_wb @ self.cam.p_bc
        return R_wb, p_wb

    def _triangulate_new(self, f: StereoFeatures) -> int:
        c = self.cam
        new = np.array([int(i) not in self._map for i in f.ids], dtype=bool)
        ok = new & np.isfinite(f.disparity_px)
        if not np.any(ok):
            return 0
        pc = triangulate_rectified(
            f.uv[ok], f.disparity_px[ok], c.fx, c.cx, c.cy, c.baseline_m, c.fy
        )
        good = np.isfinite(pc[:, 2]) & (pc[:, 2] > 0.05) & (pc[:, 2] < self.cfg.max_depth_m)
        pw = pc[good] @ self._R_wc.T + self._p_wc
        for fid, p in zip(f.ids[ok][good], pw, strict=True):
            self._map[int(fid)] = p
        return int(good.sum())

    def _add_keyframe(self, t_ns: int, f: StereoFeatures, left: npt.NDArray[np.uint8]) -> None:
        """Record a keyframe: pose, observed map points and (optionally) ORB descriptors."""
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self._R_wc, self._p_wc
        pids = np.array([int(i) for i in f.ids if int(i) in self._map], dtype=np.int64)
        self.keyframes.append(Keyframe(t_ns, self.n_keyframes, T, pids))
        if self.cfg.orb_on_keyframes and f.ids.size:
            idx, desc = orb_descriptors(left, f.uv)
            self.keyframe_orb.append((self.n_keyframes, f.ids[idx], desc))
        self.n_keyframes += 1

    def _result(self, t_ns: int, n_in: int, kf: bool) -> FrameResult:
        R_wb, p_wb = self._body_pose()
        return FrameResult(t_ns, self.status, R_wb, p_wb, n_in, len(self._map), kf, self.reason)

    def _start_map(self, f: StereoFeatures, t_ns: int, left: npt.NDArray[np.uint8]) -> FrameResult:
        self._map.clear()
        n = self._triangulate_new(f)
        if n < self.cfg.min_init_points:
            self._map.clear()
            if self.status is not SlamStatus.LOST:
                self.status = SlamStatus.NOT_INITIALISED
            self.reason = f"only {n} stereo points (< {self.cfg.min_init_points})"
            return self._result(t_ns, 0, False)
        self.status = SlamStatus.INITIALISING
        self.reason = f"map started with {n} points"
        self._frames_since_kf = 0
        self._kf_points = n
        self._add_keyframe(t_ns, f, left)
        return self._result(t_ns, n, True)

    # ---- main entry ---------------------------------------------------------------------
    def process(
        self, t_ns: int, left: npt.NDArray[np.uint8], right: npt.NDArray[np.uint8] | None
    ) -> FrameResult:
        """Track one rectified stereo frame; never raises on bad image content."""
        if self._last_t_ns is not None and t_ns <= self._last_t_ns:
            return self._result(t_ns, 0, False)  # out-of-order / duplicated frame: ignored
        inertial = self.cfg.mode == "stereo_inertial"
        # -- prediction
        dR_c = self._vel_R
        if inertial and self._last_t_ns is not None:
            w, a, dt = self._imu_between(self._last_t_ns, t_ns)
            if dt.size and dt.sum() > 0.5 * (t_ns - self._last_t_ns) * 1e-9:
                pim = Preintegrated()
                pim.integrate(w, a, dt)
                dR_c = self.cam.R_bc.T @ pim.dR @ self.cam.R_bc
        if self._last_t_ns is None and inertial:
            _, a, _ = self._imu_between(t_ns - 500_000_000, t_ns + 1)
            if a.shape[0] >= 5:
                R_mb = _gravity_aligned_rotation(a.mean(axis=0))
                self._R_wc = R_mb @ self.cam.R_bc
                self._p_wc = R_mb @ self.cam.p_bc
        R_pred = _orthonormalise(self._R_wc @ dR_c)
        p_pred = self._p_wc + self._R_wc @ self._vel_p
        predicted = None
        if self._map and self.cfg.seed_klt and inertial and dR_c is not self._vel_R:
            # seed KLT with the gyro-predicted rotation only (translation over one frame is
            # small; a wrong constant-velocity guess would pull tracks onto neighbouring texture)
            R_pc = R_pred
            R_cw, t_cw = R_pc.T, -R_pc.T @ self._p_wc
            predicted = {}
            for fid, pw in self._map.items():
                pc = R_cw @ pw + t_cw
                if pc[2] > 0.05:
                    predicted[fid] = (
                        self.cam.fx * pc[0] / pc[2] + self.cam.cx,
                        self.cam.fy * pc[1] / pc[2] + self.cam.cy,
                    )
        f = self.frontend.process(t_ns, left, right, predicted)
        while self._imu and self._imu[0][0] < t_ns - 1_000_000_000:
            self._imu.popleft()
        prev_R, prev_p = self._R_wc.copy(), self._p_wc.copy()
        dt_s = 0.0 if self._last_t_ns is None else (t_ns - self._last_t_ns) * 1e-9
        self._last_t_ns = t_ns
        if self.status in (SlamStatus.NOT_INITIALISED, SlamStatus.LOST) or not self._map:
            self._R_wc, self._p_wc = R_pred, p_pred
            return self._start_map(f, t_ns, left)
        # -- motion-only BA against tracked map points
        has = np.array([int(i) in self._map for i in f.ids], dtype=bool)
        ids = f.ids[has]
        res_in = 0
        if ids.size >= self.cfg.min_inliers:
            pw = np.array([self._map[int(i)] for i in ids])
            ur = f.uv[has, 0] - f.disparity_px[has]
            obs = np.column_stack([f.uv[has], ur])
            R_cw, t_cw, inl = optimise_pose(
                R_pred.T, -R_pred.T @ p_pred, pw, obs, self.cam, self.cfg.pixel_sigma
            )
            res_in = int(inl.sum())
        if res_in < self.cfg.min_inliers:
            self.status = SlamStatus.LOST
            self.reason = f"{res_in} inliers (< {self.cfg.min_inliers})"
            # dead-reckon this frame, then hold still: a velocity from a failing track is suspect
            self._R_wc, self._p_wc = R_pred, p_pred
            self._vel_R, self._vel_p = np.eye(3), np.zeros(3)
            self._map.clear()
            self.frontend.reset()
            return self._result(t_ns, res_in, False)
        self._R_wc, self._p_wc = R_cw.T, -R_cw.T @ t_cw
        outliers = ids[~inl]
        for i in outliers:
            self._map.pop(int(i), None)
        self.frontend.drop(outliers)
        alive = set(int(i) for i in f.ids)
        for i in [k for k in self._map if k not in alive]:
            del self._map[i]
        self._vel_R = _orthonormalise(prev_R.T @ self._R_wc)
        self._vel_p = prev_R.T @ (self._p_wc - prev_p)
        if dt_s > 0:
            self._v_m = (self._p_wc - prev_p) / dt_s
        self.status = SlamStatus.TRACKING
        self.reason = ""
        # -- keyframe decision (section 8.1.4 adapted to KLT tracks)
        self._frames_since_kf += 1
        kf = self._frames_since_kf >= self.cfg.min_frames_between_kf and (
            res_in < self.cfg.kf_ratio * self._kf_points
            or res_in < self.cfg.kf_min_points
            or self._frames_since_kf >= self.cfg.max_frames_between_kf
        )
        if kf:
            self._triangulate_new(f)
            self._frames_since_kf = 0
            self._kf_points = len(self._map)
            self._add_keyframe(t_ns, f, left)
        return self._result(t_ns, res_in, kf)

    # ---- bus messages -------------------------------------------------------------------
    def slam_state(self, t_ns: int) -> SlamState:
        """The current :class:`SlamState` message."""
        return SlamState(t_ns, self.status, self.reason)

    def odometry(self, t_ns: int) -> Odometry:
        """The current :class:`Odometry` message (body pose in ``frame_id``)."""
        R_wb, p_wb = self._body_pose()
        return Odometry(t_ns, self.frame_id, p_wb.copy(), rot_to_quat(R_wb), self._v_m.copy())

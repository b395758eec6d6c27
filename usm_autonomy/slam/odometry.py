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

Modes (``OdometryConfig.mode``): ``stereo``, ``stereo_inertial`` (default), ``mono`` (left
camera only, scale-ambiguous: two-view initialisation of :mod:`usm_autonomy.slam.mono_init`,
the translation normalised to a median depth of 1) and ``mono_inertial`` (the thesis's mode:
mono tracking, metric scale, gravity and gyro bias from the inertial initialisation of
:mod:`usm_autonomy.slam.inertial_init`, retried on every keyframe with the failed criterion
as the state's reason until it succeeds). New points come from stereo matches and, for
features without one (mono, or a dropped right image), from temporal triangulation between
the first keyframe that saw them and the current one.

State machine: ``not_initialised`` -> ``initialising`` (first stereo keyframe or a successful
two-view initialisation; in the inertial modes gravity alignment from the accelerometer, and
in mono-inertial mode until the inertial initialisation succeeds) -> ``tracking`` -> ``lost``
(too few inliers; the pose is dead-reckoned and a new local map is started on the next frame
with enough stereo points, or by a new two-view initialisation in the mono modes).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from usm_autonomy.core.geometry import rot_to_quat
from usm_autonomy.core.messages import Keyframe, MapPoints, Odometry, SlamState, SlamStatus
from usm_autonomy.slam.frontend import (
    FrontendConfig,
    StereoFeatures,
    StereoFrontend,
    orb_descriptors,
    triangulate_rectified,
)
from usm_autonomy.slam.inertial_init import (
    InertialInit,
    InertialInitConfig,
    align_visual_inertial,
)
from usm_autonomy.slam.local_mapping import (
    BaResult,
    InertialContext,
    KeyframeObs,
    LocalMap,
    LocalMapper,
    LocalMappingConfig,
    stereo_point_jacobian,
)
from usm_autonomy.slam.mono_init import TwoView, triangulate_views, two_view_init
from usm_autonomy.slam.preintegration import Preintegrated
from usm_autonomy.slam.so3 import exp_so3, log_so3

__all__ = [
    "StereoCamera",
    "OdometryConfig",
    "FrameResult",
    "StereoOdometry",
    "optimise_pose",
]

FloatArray = npt.NDArray[np.float64]
Mode = Literal["stereo", "stereo_inertial", "mono", "mono_inertial"]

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
    #: a stereo map starts with this many triangulated points (30: the turbid pipe_field seabed
    #: gives 30-45 in its first metres, the pool hundreds)
    min_stereo_init_points: int = 30
    min_init_points: int = 50  # two-view (mono) initialisation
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
    # the STIM300's 16 Hz 2nd-order filter delays the signal by ~14 ms; with the sample-hold
    # preintegration (a sample stands for the next 8 ms) a sample's value is the true one of
    # 18 ms before its stamp (simulator: the residual at the truth is smallest at 18 ms).
    # Hardware: calibrate (Kalibr's time offset)
    imu_time_offset_s: float = 0.018
    gravity_init_samples: int = 25  # accelerometer samples (at rest) that align the map's z
    # inertial modes: the gyro's frame-to-frame rotation as a prior of the motion-only BA
    # (1-sigma per frame; 0 = off). The gyro is far better than this over 48 ms; the sigma
    # leaves room for the camera-IMU time offset and extrinsic errors
    gyro_prior_sigma_rad: float = 2e-3
    # pressure port in the body frame (the depth factors of the visual-inertial window)
    depth_sensor_p_b: tuple[float, float, float] = (0.0, 0.0, 0.0)
    depth_window_s: float = 0.03  # depth readings within this of a keyframe are averaged
    min_parallax_deg: float = 1.0  # temporal triangulation / two-view initialisation
    init_min_shift_px: float = 20.0  # mono: median feature motion before two-view init
    frontend: FrontendConfig = field(default_factory=FrontendConfig)
    inertial_init: InertialInitConfig = field(default_factory=InertialInitConfig)
    local_mapping: LocalMappingConfig = field(default_factory=LocalMappingConfig)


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
    metric: bool = True  # False while the scale is unknown (mono; mono-inertial before init)


def optimise_pose(
    R_cw: FloatArray,
    t_cw: FloatArray,
    p_w: FloatArray,
    obs: FloatArray,
    cam: StereoCamera,
    pixel_sigma: float = 1.0,
    rounds: int = 4,
    iters: int = 10,
    min_depth: float = 0.05,
    R_prior_cw: FloatArray | None = None,
    prior_sigma_rad: float = 0.0,
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]]:
    """Motion-only BA of ``T_cw`` against fixed points; ``obs`` (N, 3) = [u, v, u_r or NaN].

    Gauss-Newton with Huber weights (IRLS) and a left perturbation ``Exp(dtheta)``; after each
    round points above the chi-square gate are excluded (and may return), ORB-SLAM style;
    points closer than ``min_depth`` (map units: a monocular map's scale is arbitrary) are
    outliers. ``R_prior_cw`` with ``prior_sigma_rad`` > 0 adds a rotation prior (the gyro's
    prediction in the inertial modes: ``|Log(R_cw R_prior^T)|^2 / sigma^2``).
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
            Jp = stereo_point_jacobian(X, Y, Z, fx, fy, b, stereo)
            Jxi = np.zeros((n, 3, 6))  # d p_c / d [dtheta, dt] = [-[p_c]x, I]
            Jxi[:, 0, 1], Jxi[:, 0, 2] = pc[:, 2], -pc[:, 1]
            Jxi[:, 1, 0], Jxi[:, 1, 2] = -pc[:, 2], pc[:, 0]
            Jxi[:, 2, 0], Jxi[:, 2, 1] = pc[:, 1], -pc[:, 0]
            Jxi[:, 0, 3] = Jxi[:, 1, 4] = Jxi[:, 2, 5] = 1.0
            J = np.einsum("nij,njk->nik", Jp, Jxi)
            H = np.einsum("n,nji,njk->ik", w, J, J) + 1e-9 * np.eye(6)
            g = np.einsum("n,nji,nj->i", w, J, r)
            if R_prior_cw is not None and prior_sigma_rad > 0.0:
                w_R = 1.0 / prior_sigma_rad**2
                H[:3, :3] += w_R * np.eye(3)
                g[:3] += w_R * log_so3(R @ R_prior_cw.T)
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
        inlier = (r2 * inv_s2 < chi2_gate) & (pc[:, 2] > min_depth)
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
    """Stereo, stereo-inertial, mono or mono-inertial odometry over rectified frames."""

    def __init__(
        self, cam: StereoCamera, cfg: OdometryConfig | None = None, frame_id: str = "map"
    ) -> None:
        self.cam = cam
        self.cfg = cfg or OdometryConfig()
        self.frame_id = frame_id
        self.frontend = StereoFrontend(self.cfg.frontend)
        self.mono = self.cfg.mode.startswith("mono")
        self.inertial = self.cfg.mode.endswith("_inertial")
        self.status = SlamStatus.NOT_INITIALISED
        self.reason = "no frame yet"
        self._K = np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])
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
        self._bg = np.zeros(3)
        self._ba = np.zeros(3)
        self._gravity_aligned = False
        self.inertial_rejections = 0  # visual-inertial windows solved again from vision alone
        #: body velocity from the visual-inertial window, propagated frame to frame by the IMU
        self._v_wb: FloatArray | None = None
        self._depth: deque[tuple[int, float]] = deque(maxlen=1000)
        #: depth-sensor reading at the map's z = 0 (NaN until the map's gravity-aligned frame
        #: is anchored: the first keyframe, or the mono-inertial initialisation)
        self._depth_origin_m = float("nan")
        #: first keyframe observation (R_wc, p_wc, uv) of features not yet in the map
        #: (the pose at that keyframe, pixel, keyframe id: the adjusted pose is used when the
        #: keyframe is still in the local map)
        self._first_obs: dict[int, tuple[FloatArray, FloatArray, FloatArray, int]] = {}
        # mono two-view initialisation: reference frame (t, ids, uv, R_wc, p_wc, image, frames)
        self._ref: tuple[int, npt.NDArray[np.int64], FloatArray, FloatArray, FloatArray,
                         npt.NDArray[np.uint8], int] | None = None  # fmt: skip
        # mono-inertial: keyframes (t, R_wb, p_wc) waiting for the inertial initialisation
        self._vi_kfs: list[tuple[int, FloatArray, FloatArray]] = []
        self._imu_hist: deque[tuple[int, FloatArray, FloatArray]] = deque(maxlen=125 * 40)
        self._map_t_ns: int | None = None
        # the inertial initialisation scales the map about this point, from this keyframe id on
        # (the first map: the origin and every keyframe; a map restarted after a loss: its
        # first keyframe)
        self._scale_origin = np.zeros(3)
        self._scale_from_kf = 0
        self.scale_known = not self.mono
        self.inertial_result: InertialInit | None = None
        self.init_note = ""
        self.n_keyframes = 0
        #: local mapping: covisibility graph / culling (``local_map``), windowed BA (``mapper``)
        self.local_map = LocalMap(self.cfg.local_mapping)
        self.mapper = LocalMapper(
            cam.fx, cam.fy, cam.cx, cam.cy, cam.baseline_m, self.cfg.local_mapping
        )
        self._epoch = 0  # bumped when the map is restarted or rescaled: stale BA results dropped
        self._job_epoch = -1
        self._n_frames = 0
        self._ba_due: int | None = None
        #: recent keyframes (pose, map-point ids) and their ORB descriptors (for loop closure)
        self.keyframes: deque[Keyframe] = deque(maxlen=self.cfg.keyframes_kept)
        self.keyframe_orb: deque[tuple[int, npt.NDArray[np.int64], npt.NDArray[np.uint8]]] = deque(
            maxlen=self.cfg.keyframes_kept
        )

    # ---- inputs -------------------------------------------------------------------------
    @property
    def imu_time_offset_ns(self) -> int:
        """Subtracted from IMU stamps: feed samples up to ``frame t_ns + this`` before a frame."""
        return int(round(self.cfg.imu_time_offset_s * 1e9))

    def add_imu(self, t_ns: int, omega_rad_s: npt.ArrayLike, acc_m_s2: npt.ArrayLike) -> None:
        """Queue one IMU sample (out-of-order or duplicated stamps are dropped).

        The stamp is moved back by ``imu_time_offset_s`` (the IMU filter's delay)."""
        t_ns = int(t_ns) - self.imu_time_offset_ns
        if self._imu and t_ns <= self._imu[-1][0]:
            return
        w = np.asarray(omega_rad_s, dtype=np.float64).reshape(3)
        a = np.asarray(acc_m_s2, dtype=np.float64).reshape(3)
        if np.all(np.isfinite(w)) and np.all(np.isfinite(a)):
            self._imu.append((int(t_ns), w, a))
            if self.mono and self.inertial and not self.scale_known:
                self._imu_hist.append((int(t_ns), w, a))

    def add_depth(self, t_ns: int, depth_m: float) -> None:
        """Queue one pressure-sensor depth (positive down; out-of-order stamps dropped)."""
        if (self._depth and t_ns <= self._depth[-1][0]) or not np.isfinite(depth_m):
            return
        self._depth.append((int(t_ns), float(depth_m)))

    def _depth_at(self, t_ns: int) -> float:
        """Mean depth reading within ``depth_window_s`` of ``t_ns`` (NaN when there is none)."""
        w = int(self.cfg.depth_window_s * 1e9)
        d = [x[1] for x in self._depth if abs(x[0] - t_ns) <= w]
        return float(np.mean(d)) if d else float("nan")

    def _depth_sensor_z(self, R_wc: FloatArray, p_wc: FloatArray) -> float:
        R_wb = R_wc @ self.cam.R_bc.T
        p_wb = p_wc - R_wb @ self.cam.p_bc
        return float((p_wb + R_wb @ np.asarray(self.cfg.depth_sensor_p_b))[2])

    def _anchor_depth(self, kf: KeyframeObs) -> None:
        """Fix the depth origin so that this keyframe's sensor z matches its reading."""
        if np.isfinite(kf.depth_m):
            self._depth_origin_m = kf.depth_m - self._depth_sensor_z(kf.R_wc, kf.p_wc)

    @property
    def _vi_ready(self) -> bool:
        """The visual-inertial window applies: inertial mode, metric and gravity-aligned."""
        return (
            self.inertial and self.scale_known and self.cfg.local_mapping.enabled
            and self.cfg.local_mapping.inertial_factors
        )

    @property
    def _g_w(self) -> FloatArray:
        """Gravity in the (z-down) map frame of the inertial modes."""
        return np.array([0.0, 0.0, self.cfg.gravity_m_s2])

    @classmethod
    def _covering(
        cls, buf: deque[tuple[int, FloatArray, FloatArray]], t0: int, t1: int
    ) -> tuple[FloatArray, FloatArray, FloatArray] | None:
        """The samples held over ``[t0, t1)`` when they cover >= 90 % of it, else None."""
        w, a, dt = cls._samples_between(buf, t0, t1)
        return (w, a, dt) if dt.size and dt.sum() > 0.9 * (t1 - t0) * 1e-9 else None

    def _propagate_velocity(
        self, v_w: FloatArray, kf: KeyframeObs, imu: tuple[FloatArray, FloatArray, FloatArray]
    ) -> FloatArray:
        """A keyframe's velocity carried over ``imu`` with the current biases (eq. 38)."""
        pim = Preintegrated(self._bg, self._ba)
        pim.integrate(*imu)
        return v_w + self._g_w * pim.dt_s + (kf.R_wc @ self.cam.R_bc.T) @ pim.dv

    def _kf_inertial(self, t_ns: int) -> tuple[
        tuple[FloatArray, FloatArray, FloatArray] | None, FloatArray | None
    ]:
        """IMU samples since the previous keyframe of the local map and a velocity guess."""
        if not self._vi_ready:
            return None, None
        prev = self.local_map.kfs[self.local_map.order[-1]] if self.local_map.order else None
        if prev is None:
            return None, self._v_m.copy()
        imu = self._covering(self._imu, prev.t_ns, t_ns)
        if imu is None or prev.v_w is None:
            return imu, self._v_m.copy()
        return imu, self._propagate_velocity(prev.v_w, prev, imu)

    @staticmethod
    def _samples_between(
        buf: deque[tuple[int, FloatArray, FloatArray]], t0: int, t1: int
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Samples held over ``[t0, t1)``: each sample holds until the next one, so the one
        before ``t0`` covers the start of the interval (clipped to ``t0``)."""
        s: list[tuple[int, FloatArray, FloatArray]] = []
        last_before: tuple[int, FloatArray, FloatArray] | None = None
        for x in buf:  # one pass: the stamps are increasing
            if x[0] < t0:
                last_before = x
            elif x[0] < t1:
                s.append(x)
            else:
                break
        starts_late = not s or s[0][0] > t0
        if last_before is not None and starts_late and t0 - last_before[0] < 50_000_000:
            s.insert(0, (t0, last_before[1], last_before[2]))  # not across a gap
        if not s:
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
        ts = np.array([x[0] for x in s] + [t1], dtype=np.int64)
        dt = np.diff(ts).astype(np.float64) * 1e-9
        return np.array([x[1] for x in s]), np.array([x[2] for x in s]), dt

    def _imu_between(self, t0: int, t1: int) -> tuple[FloatArray, FloatArray, FloatArray]:
        return self._samples_between(self._imu, t0, t1)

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
            self._first_obs.pop(int(fid), None)
        return int(good.sum())

    def _triangulate_temporal(self, f: StereoFeatures) -> int:
        """Points from the first keyframe observation and this frame (mono / no stereo match)."""
        alive = {int(i) for i in f.ids}
        for k in [k for k in self._first_obs if k not in alive]:
            del self._first_obs[k]
        rows = [k for k, i in enumerate(f.ids) if int(i) not in self._map]
        # stereo modes: temporal points only as the fallback for a frame without stereo matches
        # (dropped right image); stereo points are the better ones when they exist
        use = self.mono or not np.any(np.isfinite(f.disparity_px))
        have = [k for k in rows if use and int(f.ids[k]) in self._first_obs]
        n_new = 0
        if have:
            # the pose recorded at the first keyframe, not its adjusted pose: measured on the
            # pool, triangulating against the adjusted pose lost track more often in the mono
            # modes (mono lin3 29.8 % against 4.8 %, mono-inertial lin3 4.1 % against 0.5 %)
            obs = [self._first_obs[int(f.ids[k])] for k in have]
            R0 = np.array([o[0] for o in obs])
            p0 = np.array([o[1] for o in obs])
            uv0 = np.array([o[2] for o in obs])
            pw, ok = triangulate_views(
                R0, p0, uv0, self._R_wc, self._p_wc, f.uv[have], self._K,
                self.cfg.min_parallax_deg,
            )  # fmt: skip
            depth = (pw - self._p_wc) @ self._R_wc[:, 2]
            ok &= depth < self.cfg.max_depth_m * (1.0 if self.scale_known else 1e3)
            for k, good, p in zip(have, ok, pw, strict=True):
                if good:
                    fid = int(f.ids[k])
                    self._map[fid] = p
                    del self._first_obs[fid]
                    n_new += 1
        for k in rows:
            fid = int(f.ids[k])
            if fid not in self._first_obs and fid not in self._map:
                self._first_obs[fid] = (
                    self._R_wc.copy(), self._p_wc.copy(), f.uv[k].copy(), self.n_keyframes
                )
        return n_new

    def _add_keyframe(
        self,
        t_ns: int,
        f_ids: npt.NDArray[np.int64],
        uv: FloatArray,
        left: npt.NDArray[np.uint8],
        R_wc: FloatArray | None = None,
        p_wc: FloatArray | None = None,
        disparity_px: FloatArray | None = None,
    ) -> None:
        """Record a keyframe: pose, observed map points and (optionally) ORB descriptors."""
        T = np.eye(4)
        T[:3, :3] = self._R_wc if R_wc is None else R_wc
        T[:3, 3] = self._p_wc if p_wc is None else p_wc
        in_map = np.array([int(i) in self._map for i in f_ids], dtype=bool)
        pids = f_ids[in_map].astype(np.int64)
        self.keyframes.append(Keyframe(t_ns, self.n_keyframes, T, pids))
        if self.cfg.local_mapping.enabled:
            disp = np.full(f_ids.size, np.nan) if disparity_px is None else disparity_px
            imu, v_w = self._kf_inertial(t_ns)
            kf_obs = KeyframeObs(
                self.n_keyframes, t_ns, T[:3, :3].copy(), T[:3, 3].copy(), pids,
                uv[in_map].copy(), uv[in_map, 0] - disp[in_map], imu, v_w,
                self._depth_at(t_ns) if self.inertial else float("nan"),
            )  # fmt: skip
            self.local_map.add_keyframe(kf_obs)
            if self._vi_ready and not np.isfinite(self._depth_origin_m):
                self._anchor_depth(kf_obs)
        if self.cfg.orb_on_keyframes and f_ids.size:
            idx, desc = orb_descriptors(left, uv)
            self.keyframe_orb.append((self.n_keyframes, f_ids[idx], desc))
        self.n_keyframes += 1
        if self.mono and self.inertial and not self.scale_known:
            R_wb = T[:3, :3] @ self.cam.R_bc.T
            self._vi_kfs.append((t_ns, R_wb, T[:3, 3].copy()))

    def _local_mapping(self) -> None:
        """After a keyframe: cull points and keyframes, start the windowed adjustment."""
        lm = self.local_map
        bad = lm.points_to_cull(set(self._map))
        for pid in bad:
            self._map.pop(pid, None)
        if bad:
            self.frontend.drop(np.asarray(bad, dtype=np.int64))
            lm.forget_points(bad)
        lm.cull_keyframes()
        n_fixed = self.cfg.local_mapping.n_fixed
        ctx = None
        if self._vi_ready:
            ctx = InertialContext(
                self._g_w, self.cam.R_bc, self.cam.p_bc,
                self._bg.copy(), self._ba.copy(), self._depth_origin_m,
                p_b_depth=np.asarray(self.cfg.depth_sensor_p_b, dtype=np.float64),
            )  # fmt: skip
        job = lm.job(self._map, n_fixed, ctx)
        if job is not None and job.inertial is None and self.mono:
            job = lm.job(self._map, n_fixed + 1)  # vision alone: fix the scale gauge too
        if job is not None:
            job.mono_gauge = self.mono
        if job is not None and self.mapper.submit(job):
            self._job_epoch = self._epoch
            self._ba_due = self._n_frames + self.cfg.local_mapping.apply_after_frames

    def _apply_ba(self, res: BaResult) -> None:
        """Adopt adjusted points and poses; the current pose follows the newest keyframe."""
        if self._job_epoch != self._epoch:
            return  # the map was restarted or rescaled meanwhile
        retired = self.local_map.retired
        for pid, p in res.points.items():
            if pid in self._map:
                self._map[pid] = p
            elif pid in retired:
                retired[pid] = p
        if res.outliers:
            bad = [pid for pid in res.outliers if self._map.pop(pid, None) is not None]
            for pid in res.outliers:
                retired.pop(pid, None)
            self.frontend.drop(np.asarray(bad, dtype=np.int64))
            self.local_map.forget_points(bad)
        newest = max(res.R_wc)
        old = self.local_map.kfs.get(newest)
        if old is not None:
            R_corr = res.R_wc[newest] @ old.R_wc.T
            self._p_wc = R_corr @ (self._p_wc - old.p_wc) + res.p_wc[newest]
            self._R_wc = _orthonormalise(R_corr @ self._R_wc)
        for kf_id, R in res.R_wc.items():
            kf = self.local_map.kfs.get(kf_id)
            if kf is not None:
                kf.R_wc, kf.p_wc = R, res.p_wc[kf_id]
                if kf_id in res.v_w:
                    kf.v_w = res.v_w[kf_id]
        if res.bg is not None and res.ba is not None:
            self._bg, self._ba = res.bg.copy(), res.ba.copy()
        if res.inertial_rejected:
            self.inertial_rejections += 1
        self._v_wb = self._velocity_now(newest, res.v_w.get(newest))
        for n, kf in enumerate(self.keyframes):
            if kf.kf_id in res.R_wc:
                T = kf.T_map_cam.copy()
                T[:3, :3], T[:3, 3] = res.R_wc[kf.kf_id], res.p_wc[kf.kf_id]
                self.keyframes[n] = Keyframe(kf.t_ns, kf.kf_id, T, kf.point_ids, kf.image)

    def _velocity_now(self, kf_id: int, v_kf: FloatArray | None) -> FloatArray | None:
        """A keyframe's window velocity propagated with the IMU to the last frame (eq. 38)."""
        kf = self.local_map.kfs.get(kf_id)
        if v_kf is None or kf is None or self._last_t_ns is None:
            return None
        if kf.t_ns >= self._last_t_ns:
            return v_kf.copy()
        imu = self._covering(self._imu, kf.t_ns, self._last_t_ns)
        return None if imu is None else self._propagate_velocity(v_kf, kf, imu)

    @staticmethod
    def _median_depth(p_w: FloatArray, R_wc: FloatArray, p_wc: FloatArray) -> float:
        z = (p_w - p_wc) @ R_wc[:, 2]
        return float(np.median(z)) if z.size else 1.0

    def _reset_local_map(self) -> None:
        self.mapper.join()
        self.mapper.poll()
        self._ba_due = None
        self.local_map = LocalMap(self.cfg.local_mapping)
        self._depth_origin_m = float("nan")  # re-anchored on the new map's first keyframe
        self._v_wb = None
        self._epoch += 1

    def _result(self, t_ns: int, n_in: int, kf: bool) -> FrameResult:
        R_wb, p_wb = self._body_pose()
        return FrameResult(
            t_ns, self.status, R_wb, p_wb, n_in, len(self._map), kf, self.reason,
            self.scale_known,
        )  # fmt: skip

    def _start_map(self, f: StereoFeatures, t_ns: int, left: npt.NDArray[np.uint8]) -> FrameResult:
        self._map.clear()
        self._first_obs.clear()
        self._reset_local_map()
        n = self._triangulate_new(f)
        if n < self.cfg.min_stereo_init_points:
            self._map.clear()
            if self.status is not SlamStatus.LOST:
                self.status = SlamStatus.NOT_INITIALISED
            self.reason = f"only {n} stereo points (< {self.cfg.min_stereo_init_points})"
            return self._result(t_ns, 0, False)
        self.status = SlamStatus.INITIALISING
        self.reason = f"map started with {n} points"
        self._frames_since_kf = 0
        self._kf_points = n
        self._triangulate_temporal(f)
        self._add_keyframe(t_ns, f.ids, f.uv, left, disparity_px=f.disparity_px)
        return self._result(t_ns, n, True)

    def _start_map_mono(
        self, f: StereoFeatures, t_ns: int, left: npt.NDArray[np.uint8]
    ) -> FrameResult:
        """Two-view initialisation against a reference frame (thesis section 9.2.3)."""
        self._map.clear()
        self._first_obs.clear()
        ref = self._ref
        if ref is not None:
            pos = {int(i): k for k, i in enumerate(ref[1])}
            rows = [k for k, i in enumerate(f.ids) if int(i) in pos]
            if len(rows) < max(self.cfg.min_init_points, 0.5 * len(ref[1])):
                ref = None
        if ref is None:
            self._ref = (t_ns, f.ids.copy(), f.uv.copy(), self._R_wc.copy(), self._p_wc.copy(),
                         left, 0)  # fmt: skip
            if self.status is not SlamStatus.LOST:
                self.status = SlamStatus.NOT_INITIALISED
            self.reason = f"mono init: reference frame with {f.ids.size} features"
            return self._result(t_ns, 0, False)
        t_ref, ids_ref, uv_ref, R_ref, p_ref, img_ref, nfr = ref
        self._ref = (t_ref, ids_ref, uv_ref, R_ref, p_ref, img_ref, nfr + 1)
        uv0 = np.array([uv_ref[pos[int(f.ids[k])]] for k in rows])
        uv1 = f.uv[rows]
        tv = two_view_init(
            uv0, uv1, self._K, self.cfg.min_init_points, self.cfg.init_min_shift_px,
            self.cfg.min_parallax_deg,
        )  # fmt: skip
        if not isinstance(tv, TwoView):
            self.reason = f"mono init: {tv}"
            if self.status is not SlamStatus.LOST:
                self.status = SlamStatus.NOT_INITIALISED
            return self._result(t_ns, 0, False)
        # scale: keep the dead-reckoned baseline after a loss, else median depth 1
        dead = float(np.linalg.norm(self._p_wc - p_ref))
        if self.status is SlamStatus.LOST and dead > 1e-6:
            s = dead
        else:
            s = 1.0 / float(np.median(tv.p_c0[:, 2]))
        R_wc1 = R_ref @ tv.R_10.T
        p_wc1 = p_ref - s * (R_ref @ tv.R_10.T @ tv.t_10)
        pw = tv.p_c0 * s @ R_ref.T + p_ref
        sel = np.asarray(rows)[tv.index]
        self._reset_local_map()
        if self.inertial and self.n_keyframes > 0:
            # a map was lost: the restarted monocular map takes its scale from its own
            # inertial initialisation (the dead-reckoned baseline is only provisional: the
            # velocity of a failing track is suspect), over its own keyframes only
            self.scale_known = False
            self._vi_kfs.clear()
            self._imu_hist.clear()
            self._imu_hist.extend(x for x in self._imu if x[0] >= t_ref)
            self._scale_origin = np.asarray(p_ref, dtype=np.float64).copy()
            self._scale_from_kf = self.n_keyframes
        for k, p in zip(sel, pw, strict=True):
            self._map[int(f.ids[k])] = p
        self._add_keyframe(t_ref, ids_ref, uv_ref, img_ref, R_ref, p_ref)
        self._R_wc, self._p_wc = R_wc1, p_wc1
        n_fr = max(nfr + 1, 1)
        self._vel_R = exp_so3(log_so3(tv.R_10.T) / n_fr)
        self._vel_p = R_wc1.T @ (p_wc1 - p_ref) / n_fr
        self._ref = None
        self.status = SlamStatus.INITIALISING
        self.reason = (
            f"mono map with {len(self._map)} points, parallax {tv.median_parallax_deg:.1f} deg"
        )
        if self._map_t_ns is None:
            self._map_t_ns = t_ref
        self._frames_since_kf = 0
        self._kf_points = len(self._map)
        self._triangulate_temporal(f)
        self._add_keyframe(t_ns, f.ids, f.uv, left)
        return self._result(t_ns, len(self._map), True)

    def _try_inertial_init(self, t_ns: int) -> None:
        """Mono-inertial: scale, gravity, velocity and gyro bias from the keyframes so far."""
        kfs = self._vi_kfs[-40:]
        pims = []
        for (t0, _, _), (t1, _, _) in zip(kfs[:-1], kfs[1:], strict=True):
            imu = self._covering(self._imu_hist, t0, t1)
            pim = Preintegrated()
            if imu is not None:
                pim.integrate(*imu)
            pims.append(pim)
        gaps = [k for k, p in enumerate(pims) if p.dt_s <= 0.0]
        if gaps:  # start after the last interval without IMU samples
            kfs, pims = kfs[gaps[-1] + 1 :], pims[gaps[-1] + 1 :]
            if len(kfs) < 2:
                self.reason = "inertial init not yet possible: IMU samples missing"
                return
        acc = np.array([x[2] for x in self._imu_hist if x[0] >= kfs[0][0]]).reshape(-1, 3)
        res = align_visual_inertial(
            [k[0] * 1e-9 for k in kfs], [k[1] for k in kfs], np.array([k[2] for k in kfs]),
            pims, acc, self.cam.p_bc, self.cfg.inertial_init,
        )  # fmt: skip
        if isinstance(res, str):
            self.reason = f"inertial init not yet possible: {res}"
            return
        s = res.scale
        g_dir = res.g_w / np.linalg.norm(res.g_w)
        target = np.array([0.0, 0.0, 1.0])  # gravity along +z (map z down)
        ax = np.cross(g_dir, target)
        sn, cs = float(np.linalg.norm(ax)), float(np.dot(g_dir, target))
        R_al = np.eye(3) if sn < 1e-12 else exp_so3(ax / sn * np.arctan2(sn, cs))
        o = self._scale_origin

        def scaled(p: FloatArray) -> FloatArray:
            return o + R_al @ (s * (p - o))

        for k in self._map:
            self._map[k] = scaled(self._map[k])
        for k, (R0, p0, uv0, kf0) in list(self._first_obs.items()):
            self._first_obs[k] = (R_al @ R0, scaled(p0), uv0, kf0)
        self._R_wc = _orthonormalise(R_al @ self._R_wc)
        self._p_wc = scaled(self._p_wc)
        self._vel_p = s * self._vel_p
        self._v_m = R_al @ res.v_w[-1]
        self._bg = res.bg
        old = list(self.keyframes)
        self.keyframes.clear()
        for kf in old:
            T = kf.T_map_cam.copy()
            if kf.kf_id >= self._scale_from_kf:
                T[:3, :3] = R_al @ T[:3, :3]
                T[:3, 3] = scaled(T[:3, 3])
            self.keyframes.append(Keyframe(kf.t_ns, kf.kf_id, T, kf.point_ids, kf.image))
        self.inertial_result = res
        self.scale_known = True
        self._epoch += 1
        v_at = {int(k[0]): R_al @ v for k, v in zip(kfs, res.v_w, strict=True)}
        prev_t: int | None = None
        for kf_id in self.local_map.order:
            kf_obs = self.local_map.kfs[kf_id]
            if kf_id >= self._scale_from_kf:
                kf_obs.R_wc = R_al @ kf_obs.R_wc
                kf_obs.p_wc = scaled(kf_obs.p_wc)
            # the window's inertial state from the initialisation: velocities and the IMU
            # between the keyframes it used
            kf_obs.v_w = v_at.get(kf_obs.t_ns)
            if prev_t is not None and kf_obs.v_w is not None:
                kf_obs.imu = self._covering(self._imu_hist, prev_t, kf_obs.t_ns)
            prev_t = kf_obs.t_ns
        if self.local_map.order:
            self._anchor_depth(self.local_map.kfs[self.local_map.order[-1]])
        self._vi_kfs.clear()
        self._imu_hist.clear()
        since = 0.0 if self._map_t_ns is None else (t_ns - self._map_t_ns) * 1e-9
        self.init_note = (
            f"inertial init {since:.2f} s after the map: scale {s:.4f}, free |g| "
            f"{res.gravity_free_m_s2:.3f} m/s^2, gyro bias {np.round(res.bg, 5).tolist()} rad/s"
        )
        self.reason = self.init_note

    # ---- main entry ---------------------------------------------------------------------
    def process(
        self, t_ns: int, left: npt.NDArray[np.uint8], right: npt.NDArray[np.uint8] | None
    ) -> FrameResult:
        """Track one rectified frame (``right`` ignored in the mono modes)."""
        if self._last_t_ns is not None and t_ns <= self._last_t_ns:
            return self._result(t_ns, 0, False)  # out-of-order / duplicated frame: ignored
        if self.mono:
            right = None
        inertial = self.inertial
        self._n_frames += 1
        if self._ba_due is not None and self._n_frames >= self._ba_due:
            self._ba_due = None
            self.mapper.join()  # deterministic: adopted at a fixed frame, whatever the timing
            ba = self.mapper.poll()
            if ba is not None:
                self._apply_ba(ba)
        # -- prediction
        dR_c = self._vel_R
        frame_pim: Preintegrated | None = None
        if inertial and self._last_t_ns is not None:
            w, a, dt = self._imu_between(self._last_t_ns, t_ns)
            if dt.size and dt.sum() > 0.5 * (t_ns - self._last_t_ns) * 1e-9:
                frame_pim = Preintegrated(bg0=self._bg, ba0=self._ba)
                frame_pim.integrate(w, a, dt)
                dR_c = self.cam.R_bc.T @ frame_pim.dR @ self.cam.R_bc
        if inertial and not self.mono and not self._gravity_aligned:
            # the map's z axis is gravity (down), from the accelerometer at rest (the pool
            # sequences, like EuRoC's, start still); the map waits for enough samples. Not in
            # mono-inertial mode: its initialisation estimates gravity (measured: starting the
            # monocular map gravity-aligned delayed that initialisation on pool_rot1 from 6 s
            # to 21 s; not understood yet, the alignment should be invariant to it)
            _, a, _ = self._imu_between(t_ns - 500_000_000, t_ns + 1)
            if a.shape[0] < self.cfg.gravity_init_samples:
                self.reason = (f"waiting for IMU: {a.shape[0]} of "
                               f"{self.cfg.gravity_init_samples} samples to align gravity")
                return self._result(t_ns, 0, False)
            R_mb = _gravity_aligned_rotation(a.mean(axis=0))
            self._R_wc = R_mb @ self.cam.R_bc
            self._p_wc = R_mb @ self.cam.p_bc
            self._gravity_aligned = True
        gyro_ok = inertial and dR_c is not self._vel_R  # dR_c came from the gyro
        R_pred = _orthonormalise(self._R_wc @ dR_c)
        p_pred = self._p_wc + self._R_wc @ self._vel_p
        v_next: FloatArray | None = None
        if frame_pim is not None and self._v_wb is not None and self._vi_ready:
            # the window's velocity propagated with the IMU predicts the position (eq. 38)
            R_wb, p_wb = self._body_pose()
            g = self._g_w
            T = frame_pim.dt_s
            p_wb_j = p_wb + self._v_wb * T + 0.5 * g * T * T + R_wb @ frame_pim.dp
            v_next = self._v_wb + g * T + R_wb @ frame_pim.dv
            p_pred = p_wb_j + (R_wb @ frame_pim.dR) @ self.cam.p_bc
        predicted = None
        if self._map and self.cfg.seed_klt and inertial and dR_c is not self._vel_R:
            # seed KLT with the gyro-predicted rotation only (translation over one frame is
            # small; a wrong constant-velocity guess would pull tracks onto neighbouring texture)
            # (with the window's velocity the IMU predicts the translation too)
            p_seed = p_pred if v_next is not None else self._p_wc
            R_cw, t_cw = R_pred.T, -R_pred.T @ p_seed
            predicted = {}
            for fid, pw in self._map.items():
                pc = R_cw @ pw + t_cw
                if pc[2] > 0.05 * (1.0 if self.scale_known else 1e-3):
                    predicted[fid] = (
                        self.cam.fx * pc[0] / pc[2] + self.cam.cx,
                        self.cam.fy * pc[1] / pc[2] + self.cam.cy,
                    )
        f = self.frontend.process(t_ns, left, right, predicted)
        while self._imu and self._imu[0][0] < t_ns - 2_000_000_000:
            self._imu.popleft()
        prev_R, prev_p = self._R_wc.copy(), self._p_wc.copy()
        dt_s = 0.0 if self._last_t_ns is None else (t_ns - self._last_t_ns) * 1e-9
        self._last_t_ns = t_ns
        if self.status in (SlamStatus.NOT_INITIALISED, SlamStatus.LOST) or not self._map:
            self._R_wc, self._p_wc = R_pred, p_pred
            if self.mono:
                return self._start_map_mono(f, t_ns, left)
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
                R_pred.T, -R_pred.T @ p_pred, pw, obs, self.cam, self.cfg.pixel_sigma,
                # a monocular map's unit is arbitrary: 5 % of the points' median depth
                min_depth=0.05 if self.scale_known else 0.05 * self._median_depth(pw, R_pred,
                                                                                 p_pred),
                R_prior_cw=R_pred.T if gyro_ok else None,
                prior_sigma_rad=self.cfg.gyro_prior_sigma_rad,
            )
            res_in = int(inl.sum())
            if self.cfg.local_mapping.enabled:
                self.local_map.count_frame(ids, ids[inl])
        if res_in < self.cfg.min_inliers:
            self.status = SlamStatus.LOST
            self.reason = f"{res_in} inliers (< {self.cfg.min_inliers})"
            # dead-reckon this frame, then hold still: a velocity from a failing track is suspect
            self._R_wc, self._p_wc = R_pred, p_pred
            self._v_wb = None
            if not self.mono:
                self._vel_R, self._vel_p = np.eye(3), np.zeros(3)
            self._map.clear()
            self._first_obs.clear()
            self._ref = None
            self._epoch += 1
            self.frontend.reset()
            return self._result(t_ns, res_in, False)
        self._R_wc, self._p_wc = R_cw.T, -R_cw.T @ t_cw
        outliers = ids[~inl]
        for i in outliers:
            self._map.pop(int(i), None)
        self.frontend.drop(outliers)
        alive = set(int(i) for i in f.ids)
        for i in [k for k in self._map if k not in alive]:
            self.local_map.retire(i, self._map.pop(i))
        self._vel_R = _orthonormalise(prev_R.T @ self._R_wc)
        self._vel_p = prev_R.T @ (self._p_wc - prev_p)
        self._v_wb = v_next
        if dt_s > 0:
            self._v_m = (self._p_wc - prev_p) / dt_s
        waiting_imu = self.mono and inertial and not self.scale_known
        self.status = SlamStatus.INITIALISING if waiting_imu else SlamStatus.TRACKING
        if not waiting_imu:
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
            self._triangulate_temporal(f)
            self._frames_since_kf = 0
            self._kf_points = len(self._map)
            self._add_keyframe(t_ns, f.ids, f.uv, left, disparity_px=f.disparity_px)
            if self.cfg.local_mapping.enabled:
                self._local_mapping()
            if waiting_imu:
                self._try_inertial_init(t_ns)
        return self._result(t_ns, res_in, kf)

    # ---- bus messages -------------------------------------------------------------------
    def slam_state(self, t_ns: int) -> SlamState:
        """The current :class:`SlamState` message."""
        return SlamState(t_ns, self.status, self.reason)

    def odometry(self, t_ns: int) -> Odometry:
        """The current :class:`Odometry` message (body pose in ``frame_id``)."""
        R_wb, p_wb = self._body_pose()
        return Odometry(t_ns, self.frame_id, p_wb.copy(), rot_to_quat(R_wb), self._v_m.copy())

    def map_points(self, t_ns: int, point_ids: npt.ArrayLike) -> MapPoints:
        """The :class:`MapPoints` message of the given map points (those still in the map),
        at their current (bundle-adjusted) positions in ``frame_id``."""
        ids = [int(i) for i in np.asarray(point_ids, np.int64).reshape(-1) if int(i) in self._map]
        p = np.array([self._map[i] for i in ids], np.float64).reshape(-1, 3)
        return MapPoints(t_ns, self.frame_id, np.asarray(ids, np.int64), p)

"""Local mapping: covisibility graph, culling and a sliding-window bundle adjustment.

Thesis section 8.1.5 / figure 7.3 (ORB-SLAM's local mapping thread), adapted to KLT tracks:

- every keyframe records its observations (map-point ids, left pixels, right-image column or
  NaN); the **covisibility graph** links keyframes sharing at least ``min_covisible`` points and
  the **spanning tree** gives each new keyframe the neighbour it shares most points with;
- **map-point culling**: a point must be found (an inlier) in at least ``min_found_ratio`` of
  the frames in which it was predicted visible and, once ``cull_after_kfs`` keyframes old, be
  seen by at least ``min_kf_obs`` keyframes;
- **keyframe culling**: a window keyframe (not the newest two) whose points are at least
  ``redundancy`` seen by three other keyframes is dropped from the graph and the window;
- **local bundle adjustment** (eq. (7.1) over poses and points): the last ``window`` keyframes
  and the points they see, the oldest ``n_fixed`` poses held fixed (the gauge; two in the mono
  modes so that the scale is fixed too, figure 8.2), stereo residual ``[u, v, u_r]`` or mono
  ``[u, v]``, Huber loss; Levenberg-Marquardt with the points eliminated by the Schur
  complement (our own solver, vectorised NumPy: a few ms per iteration for a 7-keyframe window).

:class:`LocalMapper` runs the adjustment in a worker thread (NumPy/SciPy release the GIL in
their kernels) so tracking keeps its rate; the tracker applies the result on its next frame.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from usm_autonomy.slam.preintegration import ImuNoise, Preintegrated
from usm_autonomy.slam.so3 import exp_so3
from usm_autonomy.slam.vi_factors import ViWindow
from usm_autonomy.slam.vi_factors import vi_normal_equations_fast as vi_normal_equations

__all__ = [
    "LocalMappingConfig",
    "KeyframeObs",
    "LocalMap",
    "BaJob",
    "BaResult",
    "InertialContext",
    "local_bundle_adjustment",
    "LocalMapper",
]

FloatArray = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]


@dataclass(frozen=True)
class LocalMappingConfig:
    """Local-mapping parameters (window, gauge, culling thresholds, solver budget)."""

    enabled: bool = True
    window: int = 7
    n_fixed: int = 1  # the mono modes fix one more (scale gauge)
    min_covisible: int = 15
    min_found_ratio: float = 0.25
    min_kf_obs: int = 3
    cull_after_kfs: int = 3
    redundancy: float = 0.9
    max_nfev: int = 6  # Levenberg-Marquardt iterations
    cost_tolerance: float = 1e-4  # stop when an iteration lowers the cost by less (relative)
    pixel_sigma: float = 1.0
    huber_px: float = 2.0
    threaded: bool = True
    # a windowed adjustment started at frame k is adopted at frame k + apply_after_frames,
    # waiting for it if it is still running: the result never depends on thread timing, so a
    # replay reproduces the run (must be <= the odometry's min_frames_between_kf, so no
    # keyframe finds the mapper busy)
    apply_after_frames: int = 2
    # visual-inertial window (inertial modes once gravity and scale are known)
    inertial_factors: bool = True
    depth_factors: bool = True
    depth_sigma_m: float = 0.01  # per keyframe: sensor noise, lever arm and timing
    bias_sigma_gyro_rad_s: float = 2e-4  # bias prior about the previous window's estimate
    bias_sigma_accel_m_s2: float = 5e-3
    max_imu_interval_s: float = 1.0  # keyframe culling keeps inertial intervals below this
    imu_noise_scale: float = 3.0  # IMU noise densities x this in the window (model mismatch)
    # a solved window with biases beyond these bounds (far beyond a STIM300's turn-on biases of
    # ~1e-3 rad/s and ~0.02 m/s^2), or whose inertial chi2 per residual exceeds the next
    # value, is rejected and solved from vision alone
    max_gyro_bias_rad_s: float = 5e-3
    max_accel_bias_m_s2: float = 0.2
    max_inertial_chi2: float = 25.0


@dataclass
class KeyframeObs:
    """One keyframe's camera pose ``T_wc`` and observations."""

    kf_id: int
    t_ns: int
    R_wc: FloatArray
    p_wc: FloatArray
    pids: I64
    uv: FloatArray  # (M, 2)
    ur: FloatArray  # (M,) right-image column, NaN without a stereo match
    #: inertial modes: IMU samples (omega, acc, dt) since the previous keyframe of the window
    #: (None: no inertial data), velocity estimate and depth-sensor reading (NaN: none)
    imu: tuple[FloatArray, FloatArray, FloatArray] | None = None
    v_w: FloatArray | None = None
    depth_m: float = float("nan")


@dataclass(frozen=True)
class InertialContext:
    """What a visual-inertial window needs besides the keyframes (from the odometry)."""

    g_w: FloatArray  # gravity in the map frame
    R_bc: FloatArray
    p_bc: FloatArray
    bg: FloatArray  # current bias estimates (the window's prior centre)
    ba: FloatArray
    depth_origin_m: float = float("nan")  # depth of map z = 0 (NaN: no depth factors)
    noise: ImuNoise = field(default_factory=ImuNoise)
    p_b_depth: FloatArray | None = None  # pressure port in the body frame (None: origin)


@dataclass
class BaJob:
    """A snapshot for the adjustment: keyframes (oldest first), points, fixed count."""

    kfs: list[KeyframeObs]
    points: dict[int, FloatArray]
    n_fixed: int
    inertial: InertialContext | None = None
    mono_gauge: bool = False  # a monocular window: vision alone needs one more fixed pose


@dataclass
class BaResult:
    """Adjusted poses (by keyframe id) and points; cost before/after; solve time."""

    R_wc: dict[int, FloatArray]
    p_wc: dict[int, FloatArray]
    points: dict[int, FloatArray]
    cost0: float
    cost1: float
    seconds: float
    n_obs: int
    outliers: set[int] = field(default_factory=set)  # points with an observation off the gate
    #: visual-inertial windows: velocities (by keyframe id), biases, inertial cost after
    v_w: dict[int, FloatArray] = field(default_factory=dict)
    bg: FloatArray | None = None
    ba: FloatArray | None = None
    cost_inertial: float = 0.0
    inertial_rejected: str = ""  # why the inertial solution was rejected ("" = not rejected)


class LocalMap:
    """Keyframe observations, covisibility graph, spanning tree, culling statistics."""

    def __init__(self, cfg: LocalMappingConfig | None = None) -> None:
        self.cfg = cfg or LocalMappingConfig()
        self.kfs: dict[int, KeyframeObs] = {}
        self.order: list[int] = []  # active (not culled) keyframes, oldest first
        self.covisibility: dict[int, dict[int, int]] = {}
        self.parent: dict[int, int | None] = {}
        self.point_kfs: dict[int, set[int]] = {}
        self.point_born: dict[int, int] = {}  # keyframe count at creation
        self.visible: dict[int, int] = {}
        self.found: dict[int, int] = {}
        self.culled_kfs: set[int] = set()
        #: points no longer tracked but still observed by window keyframes (kept for the BA)
        self.retired: dict[int, FloatArray] = {}
        self._n_added = 0

    def add_keyframe(self, kf: KeyframeObs) -> None:
        """Insert a keyframe: observations, covisibility edges, spanning-tree parent."""
        self.kfs[kf.kf_id] = kf
        self.order.append(kf.kf_id)
        shared: dict[int, int] = {}
        for pid in kf.pids.tolist():
            seen = self.point_kfs.setdefault(pid, set())
            for other in seen:
                shared[other] = shared.get(other, 0) + 1
            seen.add(kf.kf_id)
            self.point_born.setdefault(pid, self._n_added)
        edges = {k: n for k, n in shared.items() if n >= self.cfg.min_covisible}
        self.covisibility[kf.kf_id] = dict(edges)
        for k, n in edges.items():
            self.covisibility.setdefault(k, {})[kf.kf_id] = n
        self.parent[kf.kf_id] = max(shared, key=lambda k: shared[k]) if shared else None
        self._n_added += 1
        if len(self.order) > 4 * self.cfg.window:  # forget old keyframes' observations
            self._forget(self.order.pop(0))

    def _forget(self, kf_id: int) -> None:
        kf = self.kfs.pop(kf_id)
        for pid in kf.pids.tolist():
            s = self.point_kfs.get(pid)
            if s is not None:
                s.discard(kf_id)
                if not s:
                    self.retired.pop(pid, None)

    def retire(self, pid: int, p_w: FloatArray) -> None:
        """Keep a point whose track ended: its keyframe observations still constrain the BA."""
        if len(self.point_kfs.get(pid, ())) >= 2:
            self.retired[pid] = p_w

    def count_frame(self, predicted: I64, inliers: I64) -> None:
        """Per-frame statistics for the found ratio (predicted visible vs inlier)."""
        for pid in predicted.tolist():
            self.visible[pid] = self.visible.get(pid, 0) + 1
        for pid in inliers.tolist():
            self.found[pid] = self.found.get(pid, 0) + 1

    def points_to_cull(self, live: set[int]) -> list[int]:
        """Map points failing the found-ratio or keyframe-observation test."""
        c = self.cfg
        bad = []
        for pid in live:
            vis = self.visible.get(pid, 0)
            if vis >= 4 and self.found.get(pid, 0) < c.min_found_ratio * vis:
                bad.append(pid)
                continue
            age = self._n_added - self.point_born.get(pid, self._n_added)
            if age >= c.cull_after_kfs and len(self.point_kfs.get(pid, ())) < c.min_kf_obs:
                bad.append(pid)
        return bad

    def forget_points(self, pids: list[int]) -> None:
        """Drop statistics of deleted points."""
        for pid in pids:
            self.retired.pop(pid, None)
            self.visible.pop(pid, None)
            self.found.pop(pid, None)
            self.point_born.pop(pid, None)
            self.point_kfs.pop(pid, None)

    def cull_keyframes(self) -> list[int]:
        """Window keyframes (not the newest two, not the gauge) with >= 90 % redundant points."""
        c = self.cfg
        win = self.order[-c.window :]
        out = []
        for kf_id in win[c.n_fixed + 1 : -2]:
            pids = self.kfs[kf_id].pids
            if pids.size == 0:
                continue
            red = sum(1 for p in pids.tolist() if len(self.point_kfs.get(p, ())) - 1 >= 3)
            if red >= c.redundancy * pids.size and self._imu_mergeable(kf_id):
                out.append(kf_id)
        for kf_id in out:
            self._merge_imu_into_next(kf_id)
            self.order.remove(kf_id)
            self.culled_kfs.add(kf_id)
            for k in self.covisibility.pop(kf_id, {}):
                self.covisibility.get(k, {}).pop(kf_id, None)
            for child, par in self.parent.items():
                if par == kf_id:
                    self.parent[child] = self.parent.get(kf_id)
            self._forget(kf_id)
        return out

    def _next_in_order(self, kf_id: int) -> KeyframeObs | None:
        k = self.order.index(kf_id)
        return self.kfs[self.order[k + 1]] if k + 1 < len(self.order) else None

    def _imu_mergeable(self, kf_id: int) -> bool:
        """Culling ``kf_id`` keeps the merged inertial interval short (ORB-SLAM3's rule)."""
        kf, nxt = self.kfs[kf_id], self._next_in_order(kf_id)
        if kf.imu is None or nxt is None or nxt.imu is None:
            return True
        return float(kf.imu[2].sum() + nxt.imu[2].sum()) <= self.cfg.max_imu_interval_s

    def _merge_imu_into_next(self, kf_id: int) -> None:
        kf, nxt = self.kfs[kf_id], self._next_in_order(kf_id)
        if nxt is None:
            return
        if kf.imu is None or nxt.imu is None:
            nxt.imu = None
            return
        nxt.imu = tuple(np.concatenate([a, b]) for a, b in zip(kf.imu, nxt.imu, strict=True))  # type: ignore[assignment]

    def job(
        self, points: dict[int, FloatArray], n_fixed: int,
        inertial: InertialContext | None = None,
    ) -> BaJob | None:
        """Snapshot of the window for :func:`local_bundle_adjustment` (None if too small).

        With ``inertial`` the job carries the IMU between the window's keyframes (a
        visual-inertial window) when every keyframe has a velocity estimate.
        """
        ids = self.order[-self.cfg.window :]
        if len(ids) <= n_fixed:
            return None
        kfs = [self.kfs[k] for k in ids]
        if inertial is not None and any(kf.v_w is None for kf in kfs):
            inertial = None
        pts = {}
        for kf in kfs:
            for pid in kf.pids.tolist():
                if pid in pts:
                    continue
                if pid in points:
                    pts[pid] = points[pid].copy()
                elif pid in self.retired:
                    pts[pid] = self.retired[pid].copy()
        return BaJob(kfs, pts, n_fixed, inertial)


def vi_window(job: BaJob, cfg: LocalMappingConfig) -> ViWindow | None:
    """Preintegrate the IMU between the job's keyframes at the current biases."""
    ctx = job.inertial
    if ctx is None or not cfg.inertial_factors:
        return None
    k = cfg.imu_noise_scale
    n0 = ctx.noise
    noise = ImuNoise(k * n0.gyro_noise_rad_s_rthz, k * n0.accel_noise_m_s2_rthz,
                     k * n0.gyro_walk_rad_s2_rthz, k * n0.accel_walk_m_s3_rthz)
    pims: list[Preintegrated | None] = []
    for kf in job.kfs[1:]:
        if kf.imu is None or kf.imu[2].size == 0:
            pims.append(None)
            continue
        pim = Preintegrated(ctx.bg, ctx.ba, noise)
        pim.integrate(*kf.imu)
        pims.append(pim)
    use_depth = cfg.depth_factors and np.isfinite(ctx.depth_origin_m)
    if not any(p is not None for p in pims) and not use_depth:
        return None
    v = np.array([kf.v_w for kf in job.kfs], dtype=np.float64).reshape(-1, 3)
    depth = np.array([kf.depth_m for kf in job.kfs], dtype=np.float64)
    return ViWindow(
        pims, v, ctx.bg.copy(), ctx.ba.copy(), ctx.g_w, ctx.R_bc, ctx.p_bc, depth,
        ctx.depth_origin_m if use_depth else float("nan"),
        p_b_depth=ctx.p_b_depth, depth_sigma_m=cfg.depth_sigma_m,
        bias_sigma_gyro_rad_s=cfg.bias_sigma_gyro_rad_s,
        bias_sigma_accel_m_s2=cfg.bias_sigma_accel_m_s2,
    )  # fmt: skip


def stereo_point_jacobian(
    X: FloatArray, Y: FloatArray, Z: FloatArray, fx: float, fy: float, b: float,
    stereo: npt.NDArray[np.bool_],
) -> FloatArray:
    """d [u, v, u_r] / d p_c (n, 3, 3) of the rectified stereo projection (eq. (7.1)); the
    right-image row is zero where there is no stereo observation."""
    n = X.size
    iz, iz2 = 1.0 / Z, 1.0 / (Z * Z)
    Jp = np.zeros((n, 3, 3))
    Jp[:, 0, 0] = fx * iz
    Jp[:, 0, 2] = -fx * X * iz2
    Jp[:, 1, 1] = fy * iz
    Jp[:, 1, 2] = -fy * Y * iz2
    Jp[:, 2, 0] = fx * iz
    Jp[:, 2, 2] = -fx * (X - b) * iz2
    Jp[:, 2, :] *= stereo[:, None]
    return Jp


def _project_jac(
    R: FloatArray,
    t: FloatArray,
    P: FloatArray,
    ko: I64,
    jo: I64,
    obs: FloatArray,
    stereo: npt.NDArray[np.bool_],
    cam: tuple[float, float, float, float, float],
    want_jac: bool,
) -> tuple[FloatArray, FloatArray | None, FloatArray | None]:
    """Residuals (n, 3) and their Jacobians w.r.t. the pose (n, 3, 6) and the point (n, 3, 3)."""
    fx, fy, cx, cy, b = cam
    pc = np.einsum("nij,nj->ni", R[ko], P[jo]) + t[ko]
    X, Y = pc[:, 0], pc[:, 1]
    Z = np.maximum(pc[:, 2], 1e-6)
    u = fx * X / Z + cx
    v = fy * Y / Z + cy
    ur = u - fx * b / Z
    r = np.stack([u - obs[:, 0], v - obs[:, 1], np.where(stereo, ur - obs[:, 2], 0.0)], axis=1)
    if not want_jac:
        return r, None, None
    n = ko.size
    Jp = stereo_point_jacobian(X, Y, Z, fx, fy, b, stereo)
    Jxi = np.zeros((n, 3, 6))  # d p_c / d [dtheta, dt] for R <- Exp(dtheta) R, t <- Exp() t + dt
    Jxi[:, 0, 1], Jxi[:, 0, 2] = pc[:, 2], -pc[:, 1]
    Jxi[:, 1, 0], Jxi[:, 1, 2] = -pc[:, 2], pc[:, 0]
    Jxi[:, 2, 0], Jxi[:, 2, 1] = pc[:, 1], -pc[:, 0]
    Jxi[:, 0, 3] = Jxi[:, 1, 4] = Jxi[:, 2, 5] = 1.0
    return r, np.einsum("nij,njk->nik", Jp, Jxi), np.einsum("nij,njk->nik", Jp, R[ko])


def _robust_cost(r: FloatArray, delta: float) -> tuple[float, FloatArray]:
    """Huber cost of whole residual blocks and the IRLS weights."""
    e = np.sqrt(np.sum(r * r, axis=1))
    w = np.where(e <= delta, 1.0, delta / np.maximum(e, 1e-12))
    cost = np.where(e <= delta, 0.5 * e * e, delta * (e - 0.5 * delta))
    return float(cost.sum()), w


@dataclass
class _Inertial:
    """Inertial state of a window during the solve: velocities and the shared biases."""

    win: ViWindow
    v: FloatArray
    bg: FloatArray
    ba: FloatArray


def _levenberg_marquardt(
    R: FloatArray,
    t: FloatArray,
    P: FloatArray,
    ko: I64,
    jo: I64,
    obs: FloatArray,
    stereo: npt.NDArray[np.bool_],
    camp: tuple[float, float, float, float, float],
    nf: int,
    c: LocalMappingConfig,
    vi: _Inertial | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray, float, _Inertial | None]:
    """LM iterations with Huber IRLS weights and the Schur complement on the points.

    With ``vi`` the reduced system also holds every keyframe's velocity and the window's
    biases, with the IMU, bias-prior and depth factors of :mod:`..vi_factors` (they do not
    involve the points, so the Schur complement is unchanged).
    """
    n_pts = P.shape[0]
    n_free = R.shape[0] - nf
    delta = c.huber_px
    r, _, _ = _project_jac(R, t, P, ko, jo, obs, stereo, camp, False)
    cost = _robust_cost(r / c.pixel_sigma, delta)[0]
    if vi is not None:
        cost += vi_normal_equations(vi.win, R, t, vi.v, vi.bg, vi.ba, nf, False)[0]
    lam = 1e-4
    npose = 6 * n_free
    free = ko >= nf
    kf_idx = ko - nf

    for _ in range(c.max_nfev):
        r, Jx, Jl = _project_jac(R, t, P, ko, jo, obs, stereo, camp, True)
        r, Jx, Jl = r / c.pixel_sigma, Jx / c.pixel_sigma, Jl / c.pixel_sigma  # type: ignore[operator]
        _, w = _robust_cost(r, delta)
        Hpp = np.zeros((n_free, 6, n_free, 6))
        Hpl = np.zeros((n_free, 6, n_pts, 3))
        Hll = np.zeros((n_pts, 3, 3))
        bp = np.zeros((n_free, 6))
        bl = np.zeros((n_pts, 3))
        wJl = w[:, None, None] * Jl
        np.add.at(Hll, jo, np.einsum("nji,njk->nik", wJl, Jl))
        np.add.at(bl, jo, np.einsum("nji,nj->ni", wJl, r))
        if np.any(free):
            Jxf, wf = Jx[free], w[free]
            kf_f, jo_f = kf_idx[free], jo[free]
            wJx = wf[:, None, None] * Jxf
            blk = np.einsum("nji,njk->nik", wJx, Jxf)
            for k in range(n_free):
                m = kf_f == k
                Hpp[k, :, k, :] = blk[m].sum(axis=0)
                bp[k] = np.einsum("nji,nj->i", wJx[m], r[free][m])
            np.add.at(Hpl, (kf_f, slice(None), jo_f), np.einsum("nji,njk->nik", wJx, Jl[free]))
        Hpp = Hpp.reshape(npose, npose)
        Hpl2 = Hpl.reshape(npose, n_pts, 3)
        Hll_d = Hll + (lam * (np.einsum("nii->ni", Hll) + 1e-6))[:, :, None] * np.eye(3)
        Hll_inv = np.linalg.inv(Hll_d)
        HplLi = np.einsum("anj,njk->ank", Hpl2, Hll_inv)
        # einsum, not a BLAS matmul: threaded BLAS spins badly on a loaded machine
        A = HplLi.reshape(npose, -1)
        S_v = Hpp - np.einsum("ai,bi->ab", A, Hpl2.reshape(npose, -1))
        rhs_v = -bp.reshape(-1) + np.einsum("ai,i->a", A, bl.reshape(-1))
        if vi is not None:
            _, Hi, bi = vi_normal_equations(vi.win, R, t, vi.v, vi.bg, vi.ba, nf, True)
            assert Hi is not None and bi is not None
            H_all, rhs = Hi.copy(), -bi
            H_all[:npose, :npose] += S_v
            rhs[:npose] += rhs_v
            diag = np.diag(Hi).copy()
            diag[:npose] += np.diag(Hpp)
        else:
            H_all, rhs, diag = S_v, rhs_v, np.diag(Hpp).copy()
        S = H_all + lam * np.diag(diag + 1e-6)
        try:
            dx = np.linalg.solve(S, rhs)
        except np.linalg.LinAlgError:
            break
        dxp = dx[:npose]
        dl = np.einsum("njk,nk->nj", Hll_inv, -bl - np.einsum("anj,a->nj", Hpl2, dxp))
        Rn, tn = R.copy(), t.copy()
        d = dxp.reshape(n_free, 6)
        for k in range(n_free):
            dR = exp_so3(d[k, :3])
            Rn[nf + k] = dR @ R[nf + k]
            tn[nf + k] = dR @ t[nf + k] + d[k, 3:]
        Pn = P + dl
        rn, _, _ = _project_jac(Rn, tn, Pn, ko, jo, obs, stereo, camp, False)
        cn = _robust_cost(rn / c.pixel_sigma, delta)[0]
        vin = None
        if vi is not None:
            nk = R.shape[0]
            dv = dx[npose : npose + 3 * nk].reshape(nk, 3)
            db = dx[npose + 3 * nk :]
            vin = _Inertial(vi.win, vi.v + dv, vi.bg + db[:3], vi.ba + db[3:])
            cn += vi_normal_equations(vin.win, Rn, tn, vin.v, vin.bg, vin.ba, nf, False)[0]
        if cn < cost:
            step = float(np.abs(dx).max(initial=0.0))
            converged = cost - cn < c.cost_tolerance * cost
            R, t, P, cost = Rn, tn, Pn, cn
            if vin is not None:
                vi = vin
            lam = max(lam / 3.0, 1e-7)
            if step < 1e-7 or converged:
                break
        else:
            lam *= 10.0
            if lam > 1e3:
                break
    return R, t, P, cost, vi


def local_bundle_adjustment(
    job: BaJob,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    baseline_m: float,
    cfg: LocalMappingConfig | None = None,
) -> BaResult:
    """Sliding-window BA (eq. (7.1)) of free keyframe poses and the points they observe.

    Levenberg-Marquardt with Huber IRLS weights on whole residual blocks; the point blocks are
    eliminated by the Schur complement so that only a ``6 n_free`` system is factorised.
    Points seen by a single keyframe without a stereo match are left out (depth unobservable).
    """
    c = cfg or LocalMappingConfig()
    t_start = time.perf_counter()
    nk = len(job.kfs)
    nf = min(job.n_fixed, nk)
    pid_list = list(job.points)
    col = {p: i for i, p in enumerate(pid_list)}
    kk, jj, oo = [], [], []
    for k, kf in enumerate(job.kfs):
        for p, uv, ur in zip(kf.pids.tolist(), kf.uv, kf.ur, strict=True):
            j = col.get(p)
            if j is not None:
                kk.append(k)
                jj.append(j)
                oo.append((uv[0], uv[1], ur))
    ko = np.asarray(kk, dtype=np.int64)
    jo = np.asarray(jj, dtype=np.int64)
    obs = np.asarray(oo, dtype=np.float64).reshape(-1, 3)
    stereo = np.isfinite(obs[:, 2])
    n_pts = len(pid_list)
    n_obs_pt = np.bincount(jo, minlength=n_pts)
    has_st = np.bincount(jo, weights=stereo.astype(np.float64), minlength=n_pts) > 0
    keep = (n_obs_pt[jo] >= 2) | has_st[jo]
    ko, jo, obs, stereo = ko[keep], jo[keep], obs[keep], stereo[keep]
    R = np.array([kf.R_wc.T for kf in job.kfs]).reshape(-1, 3, 3)  # R_cw
    t = np.array([-kf.R_wc.T @ kf.p_wc for kf in job.kfs]).reshape(-1, 3)
    P = np.array([job.points[p] for p in pid_list]).reshape(-1, 3)
    camp = (fx, fy, cx, cy, baseline_m)
    delta = c.huber_px
    n_free = nk - nf
    cost0 = cost = 0.0
    outliers: set[int] = set()
    win = vi_window(job, c)
    vi = None if win is None else _Inertial(win, win.v_w.copy(), win.bg0.copy(), win.ba0.copy())
    if ko.size >= 10 and n_free >= 1:
        r, _, _ = _project_jac(R, t, P, ko, jo, obs, stereo, camp, False)
        cost0 = _robust_cost(r / c.pixel_sigma, delta)[0]
        if vi is not None:
            cost0 += vi_normal_equations(win, R, t, vi.v, vi.bg, vi.ba, nf, False)[0]  # type: ignore[arg-type]
        R, t, P, _, vi = _levenberg_marquardt(R, t, P, ko, jo, obs, stereo, camp, nf, c, vi)
        # ORB-SLAM style: drop observations beyond the chi-square gate, optimise again
        r, _, _ = _project_jac(R, t, P, ko, jo, obs, stereo, camp, False)
        e2 = np.sum(r * r, axis=1) / c.pixel_sigma**2
        bad = e2 > np.where(stereo, 7.815, 5.991)
        outliers = {pid_list[j] for j in np.unique(jo[bad]).tolist()}
        ok = ~np.isin(jo, np.unique(jo[bad]))
        ko, jo, obs, stereo = ko[ok], jo[ok], obs[ok], stereo[ok]
        if ko.size >= 10:
            R, t, P, cost, vi = _levenberg_marquardt(
                R, t, P, ko, jo, obs, stereo, camp, nf, c, vi
            )
    res_R = {kf.kf_id: R[k].T for k, kf in enumerate(job.kfs)}
    res_p = {kf.kf_id: -R[k].T @ t[k] for k, kf in enumerate(job.kfs)}
    pts = {p: P[i] for i, p in enumerate(pid_list) if p not in outliers}
    res = BaResult(
        res_R, res_p, pts, cost0, cost, time.perf_counter() - t_start, int(ko.size), outliers
    )
    if vi is not None and ko.size >= 10 and n_free >= 1:
        c_in = vi_normal_equations(vi.win, R, t, vi.v, vi.bg, vi.ba, nf, False)[0]
        why = _inertial_inconsistency(vi, c_in, c)
        if why:
            # the IMU disagrees with the images (a wrong initial scale or gravity, a bad
            # track): solve the window again from vision alone and report the rejection
            vis = local_bundle_adjustment(
                BaJob(job.kfs, job.points, job.n_fixed + (1 if job.mono_gauge else 0)),
                fx, fy, cx, cy, baseline_m, cfg,
            )
            vis.inertial_rejected = why
            vis.seconds = time.perf_counter() - t_start
            return vis
        res.v_w = {kf.kf_id: vi.v[k].copy() for k, kf in enumerate(job.kfs)}
        res.bg, res.ba = vi.bg.copy(), vi.ba.copy()
        res.cost_inertial = c_in
    return res


def _inertial_inconsistency(vi: _Inertial, cost_inertial: float, c: LocalMappingConfig) -> str:
    """Why a solved visual-inertial window is not to be trusted ("" when it is)."""
    n_imu = sum(p is not None for p in vi.win.pims)
    bg, ba = float(np.linalg.norm(vi.bg)), float(np.linalg.norm(vi.ba))
    if bg > c.max_gyro_bias_rad_s or ba > c.max_accel_bias_m_s2:
        return (f"implausible biases |bg| {bg:.2e} rad/s, |ba| {ba:.3f} m/s^2 "
                f"(> {c.max_gyro_bias_rad_s:g}, {c.max_accel_bias_m_s2:g})")
    per = 2.0 * cost_inertial / max(1, 9 * n_imu)
    if per > c.max_inertial_chi2:
        return f"inertial chi2 {per:.1f} per residual (> {c.max_inertial_chi2:g})"
    return ""


@dataclass
class LocalMapper:
    """Runs :func:`local_bundle_adjustment` off the frame path (one worker thread)."""

    fx: float
    fy: float
    cx: float
    cy: float
    baseline_m: float
    cfg: LocalMappingConfig = field(default_factory=LocalMappingConfig)
    seconds: list[float] = field(default_factory=list)
    skipped: int = 0

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._result: BaResult | None = None

    @property
    def busy(self) -> bool:
        """True while an adjustment is running."""
        return self._thread is not None and self._thread.is_alive()

    def _work(self, job: BaJob) -> None:
        res = local_bundle_adjustment(
            job, self.fx, self.fy, self.cx, self.cy, self.baseline_m, self.cfg
        )
        with self._lock:
            self._result = res
            self.seconds.append(res.seconds)

    def submit(self, job: BaJob) -> bool:
        """Start an adjustment (synchronously when not threaded); False if one is running."""
        if self.busy:
            self.skipped += 1
            return False
        if not self.cfg.threaded:
            self._work(job)
            return True
        self._thread = threading.Thread(target=self._work, args=(job,), daemon=True)
        self._thread.start()
        return True

    def poll(self) -> BaResult | None:
        """The finished result, once (None while running or when nothing is pending)."""
        with self._lock:
            res, self._result = self._result, None
        return res

    def join(self, timeout_s: float | None = None) -> None:
        """Wait for a running adjustment (tests, shutdown)."""
        if self._thread is not None:
            self._thread.join(timeout_s)

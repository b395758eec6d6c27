"""Visual-inertial window: our Schur LM against GTSAM on the same windows (issue 8, item 3).

Runs the stereo-inertial odometry over a simulated pool sequence (EuRoC export), snapshots
every window job the local mapper receives, then solves each snapshot twice from the same
initial values:

- **ours**: :func:`usm_autonomy.slam.local_mapping.local_bundle_adjustment` (reprojection with
  Huber, preintegrated IMU, bias prior; depth factors off so that both solve the same problem);
- **GTSAM** (PyPI ``gtsam``, optional): ``GenericStereoFactor3D`` / ``GenericProjectionFactor``
  with the camera extrinsic as ``body_P_sensor`` and a Huber noise model, ``ImuFactor`` with the
  same (inflated) noise densities, a ``PriorFactorConstantBias`` of the same sigmas, the oldest
  pose held by a tight prior; Levenberg-Marquardt, 12 iterations (ours: up to 6 per pass, two
  passes with chi-square outlier removal in between).

Accuracy: the newest keyframe's displacement and velocity relative to the oldest (fixed) one,
in the oldest body frame, against the simulator's ground truth. Speed: wall time per window
including the graph construction (GTSAM's Python side) and our preintegration.

    .venv/bin/python benchmarks/bench_vi_window.py \
        --data /tmp/slamtab/data/full/pool_lin1 --frames 600
"""

from __future__ import annotations

import argparse
import copy
import time
from pathlib import Path

import cv2
import numpy as np

from usm_autonomy.core.geometry import quat_to_rot
from usm_autonomy.slam.local_mapping import (
    BaJob,
    LocalMappingConfig,
    local_bundle_adjustment,
    vi_window,
)
from usm_autonomy.slam.odometry import OdometryConfig, StereoOdometry
from usm_autonomy.slam.runner import euroc_stereo_camera, read_csv_ns, read_depth
from usm_autonomy.slam.vi_factors import body_state


def capture_jobs(root: Path, frames: int) -> tuple[list[BaJob], StereoOdometry]:
    """Window jobs of a stereo-inertial run (deep copies taken at submission)."""
    mav = root / "mav0"
    cam, rect = euroc_stereo_camera(mav)
    t_l, rows_l = read_csv_ns(mav / "cam0" / "data.csv", 2)
    t_r, rows_r = read_csv_ns(mav / "cam1" / "data.csv", 2)
    right = {int(t): r[0] for t, r in zip(t_r, rows_r, strict=True)}
    imu_t, imu_rows = read_csv_ns(mav / "imu0" / "data.csv", 7)
    imu = np.array([[float(v) for v in r[:6]] for r in imu_rows])
    d_t, d = read_depth(mav)
    odo = StereoOdometry(cam, OdometryConfig(local_mapping=LocalMappingConfig(threaded=False)))
    jobs: list[BaJob] = []
    submit = odo.mapper.submit

    def record(job: BaJob) -> bool:
        if job.inertial is not None:
            jobs.append(copy.deepcopy(job))
        return submit(job)

    odo.mapper.submit = record  # type: ignore[method-assign]
    ki = kd = 0
    for k in range(min(frames, len(t_l))):
        t_ns = int(t_l[k])
        while ki < len(imu_t) and imu_t[ki] <= t_ns + odo.imu_time_offset_ns:
            odo.add_imu(int(imu_t[ki]), imu[ki, :3], imu[ki, 3:])
            ki += 1
        while kd < len(d_t) and d_t[kd] <= t_ns:
            odo.add_depth(int(d_t[kd]), float(d[kd]))
            kd += 1
        left = cv2.imread(str(mav / "cam0" / "data" / rows_l[k][0]), cv2.IMREAD_GRAYSCALE)
        r_img = cv2.imread(str(mav / "cam1" / "data" / right[t_ns]), cv2.IMREAD_GRAYSCALE)
        left, r_img = rect.rectify(left, r_img)
        odo.process(t_ns, left, r_img)
    return jobs, odo


def truth(root: Path) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Ground-truth body rotation, position and velocity by timestamp."""
    gt = np.loadtxt(root / "mav0" / "state_groundtruth_estimate0" / "data.csv", delimiter=",",
                    comments="#")
    return {int(r[0]): (quat_to_rot(r[4:8]), r[1:4], r[8:11]) for r in gt}


def relative_errors(job: BaJob, R_wb: list[np.ndarray], p_wb: list[np.ndarray],
                    v_w: list[np.ndarray] | None, gt: dict) -> tuple[float, float]:
    """Newest keyframe relative to the oldest, in the oldest body frame: |dp| and |dv| errors."""
    t0, t1 = job.kfs[0].t_ns, job.kfs[-1].t_ns
    Rg0, pg0, _ = gt[t0]
    _, pg1, vg1 = gt[t1]
    d_true = Rg0.T @ (pg1 - pg0)
    d_est = R_wb[0].T @ (p_wb[-1] - p_wb[0])
    ev = float("nan")
    if v_w is not None:
        ev = float(np.linalg.norm(R_wb[0].T @ v_w[-1] - Rg0.T @ vg1))
    return float(np.linalg.norm(d_est - d_true)), ev


def solve_ours(job: BaJob, cam, cfg: LocalMappingConfig) -> tuple[float, list, list, list]:
    t = time.perf_counter()
    res = local_bundle_adjustment(copy.deepcopy(job), cam.fx, cam.fy, cam.cx, cam.cy,
                                  cam.baseline_m, cfg)
    dt = time.perf_counter() - t
    ctx = job.inertial
    R_wb, p_wb = [], []
    for kf in job.kfs:
        Rc = res.R_wc[kf.kf_id].T
        tc = -Rc @ res.p_wc[kf.kf_id]
        a, b = body_state(Rc, tc, ctx.R_bc, ctx.p_bc)
        R_wb.append(a)
        p_wb.append(b)
    return dt, R_wb, p_wb, [res.v_w[kf.kf_id] for kf in job.kfs]


def solve_gtsam(job: BaJob, cam, cfg: LocalMappingConfig, iters: int = 12):
    import gtsam
    from gtsam.symbol_shorthand import B, L, V, X

    t = time.perf_counter()
    ctx = job.inertial
    win = vi_window(job, cfg)  # same preintegration inputs (biases, samples)
    g = gtsam.NonlinearFactorGraph()
    vals = gtsam.Values()
    T_bc = gtsam.Pose3(gtsam.Rot3(ctx.R_bc), ctx.p_bc)
    Ks = gtsam.Cal3_S2Stereo(cam.fx, cam.fy, 0.0, cam.cx, cam.cy, cam.baseline_m)
    Km = gtsam.Cal3_S2(cam.fx, cam.fy, 0.0, cam.cx, cam.cy)
    hub = gtsam.noiseModel.mEstimator.Huber.Create(cfg.huber_px)
    n3 = gtsam.noiseModel.Robust.Create(hub, gtsam.noiseModel.Isotropic.Sigma(3, cfg.pixel_sigma))
    n2 = gtsam.noiseModel.Robust.Create(hub, gtsam.noiseModel.Isotropic.Sigma(2, cfg.pixel_sigma))
    # the same point selection as ours: >= 2 observations or a stereo one
    n_obs: dict[int, int] = {}
    has_st: dict[int, bool] = {}
    for kf in job.kfs:
        for p, ur in zip(kf.pids.tolist(), kf.ur, strict=True):
            if p in job.points:
                n_obs[p] = n_obs.get(p, 0) + 1
                has_st[p] = has_st.get(p, False) or bool(np.isfinite(ur))
    used = {p for p in n_obs if n_obs[p] >= 2 or has_st[p]}
    for p in used:
        vals.insert(L(p), job.points[p])
    for k, kf in enumerate(job.kfs):
        Rc = kf.R_wc.T
        R_wb, p_wb = body_state(Rc, -Rc @ kf.p_wc, ctx.R_bc, ctx.p_bc)
        vals.insert(X(k), gtsam.Pose3(gtsam.Rot3(R_wb), p_wb))
        vals.insert(V(k), win.v_w[k])
        for p, uv, ur in zip(kf.pids.tolist(), kf.uv, kf.ur, strict=True):
            if p not in used:
                continue
            if np.isfinite(ur):
                g.add(gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(uv[0], ur, uv[1]), n3,
                                                  X(k), L(p), Ks, T_bc))
            else:
                g.add(gtsam.GenericProjectionFactorCal3_S2(uv, n2, X(k), L(p), Km, T_bc))
    nf = job.n_fixed
    for k in range(nf):
        g.add(gtsam.PriorFactorPose3(X(k), vals.atPose3(X(k)),
                                     gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    bias0 = gtsam.imuBias.ConstantBias(win.ba0, win.bg0)
    vals.insert(B(0), bias0)
    g.add(gtsam.PriorFactorConstantBias(B(0), bias0, gtsam.noiseModel.Diagonal.Sigmas(
        np.array([cfg.bias_sigma_accel_m_s2] * 3 + [cfg.bias_sigma_gyro_rad_s] * 3))))
    prm = gtsam.PreintegrationParams.MakeSharedD(float(ctx.g_w[2]))
    n = ctx.noise
    s = cfg.imu_noise_scale
    prm.setAccelerometerCovariance(np.eye(3) * (s * n.accel_noise_m_s2_rthz) ** 2)
    prm.setGyroscopeCovariance(np.eye(3) * (s * n.gyro_noise_rad_s_rthz) ** 2)
    prm.setIntegrationCovariance(np.eye(3) * 1e-10)
    for k, kf in enumerate(job.kfs[1:]):
        if kf.imu is None:
            continue
        pim = gtsam.PreintegratedImuMeasurements(prm, bias0)
        for w, a, dt in zip(*kf.imu, strict=True):
            pim.integrateMeasurement(a, w, dt)
        g.add(gtsam.ImuFactor(X(k), V(k), X(k + 1), V(k + 1), B(0), pim))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(iters)
    out = gtsam.LevenbergMarquardtOptimizer(g, vals, params).optimize()
    dt = time.perf_counter() - t
    nk = len(job.kfs)
    R_wb = [out.atPose3(X(k)).rotation().matrix() for k in range(nk)]
    p_wb = [np.asarray(out.atPose3(X(k)).translation()) for k in range(nk)]
    v_w = [np.asarray(out.atVector(V(k))) for k in range(nk)]
    return dt, R_wb, p_wb, v_w


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="EuRoC export of a pool sequence")
    ap.add_argument("--frames", type=int, default=600)
    args = ap.parse_args(argv)
    jobs, odo = capture_jobs(args.data, args.frames)
    gt = truth(args.data)
    cam = odo.cam
    cfg = LocalMappingConfig(threaded=False, depth_factors=False)
    rows: dict[str, list[tuple[float, float, float]]] = {"initial": [], "ours": [], "gtsam": []}
    try:
        import gtsam  # noqa: F401
        have_gtsam = True
    except ImportError:
        have_gtsam = False
        print("gtsam not installed (pip install gtsam): ours only")
    for job in jobs:
        ctx = job.inertial
        R0, p0 = [], []
        for kf in job.kfs:
            Rc = kf.R_wc.T
            a, b = body_state(Rc, -Rc @ kf.p_wc, ctx.R_bc, ctx.p_bc)
            R0.append(a)
            p0.append(b)
        v0 = [kf.v_w for kf in job.kfs]
        rows["initial"].append((0.0, *relative_errors(job, R0, p0, v0, gt)))
        dt, R, p, v = solve_ours(job, cam, cfg)
        rows["ours"].append((dt, *relative_errors(job, R, p, v, gt)))
        if have_gtsam:
            dt, R, p, v = solve_gtsam(job, cam, cfg)
            rows["gtsam"].append((dt, *relative_errors(job, R, p, v, gt)))
    print(f"{len(jobs)} visual-inertial windows of {args.data.name}, first {args.frames} frames")
    print("solver   time ms (median / p90)   newest-vs-oldest dp error mm (median / p90)   "
          "velocity error mm/s (median / p90)")
    for name, r in rows.items():
        if not r:
            continue
        a = np.array(r)
        print(f"{name:8s} {1e3 * np.median(a[:, 0]):8.1f} / {1e3 * np.percentile(a[:, 0], 90):6.1f}"
              f"        {1e3 * np.median(a[:, 1]):8.2f} / {1e3 * np.percentile(a[:, 1], 90):6.2f}"
              f"                    {1e3 * np.nanmedian(a[:, 2]):8.1f} / "
              f"{1e3 * np.nanpercentile(a[:, 2], 90):6.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

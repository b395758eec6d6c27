"""SLAM benchmarks: per-frame front-end cost vs OpenCV ORB at 644 x 482, preintegration cost.

Run: ``.venv/bin/python benchmarks/bench_slam.py [--frames N] [--features N] [--euroc DIR]``
(``--euroc``: also time the whole odometry on an EuRoC folder, e.g. a simulator export). One core
(OpenCV threads set to 1). Both the front end and ORB (1000 features on both images) run on
the same synthetic frames in the same process, interleaved, so machine load hits both alike.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from usm_autonomy.slam.frontend import FrontendConfig, StereoFrontend
from usm_autonomy.slam.local_mapping import (
    KeyframeObs,
    LocalMap,
    LocalMappingConfig,
    local_bundle_adjustment,
)
from usm_autonomy.slam.preintegration import Preintegrated
from usm_autonomy.slam.so3 import exp_so3

H, W = 482, 644


def _canvas(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.zeros((1400, 2000), np.float32)
    for _ in range(16000):
        x, y = rng.integers(0, 2000), rng.integers(0, 1400)
        cv2.circle(img, (int(x), int(y)), int(rng.integers(2, 9)), float(rng.uniform(60, 255)), -1)
    img = cv2.GaussianBlur(img, (0, 0), 1.2) + 30
    return np.clip(img, 0, 255).astype(np.uint8)


def _frame(canvas: np.ndarray, k: int, disparity_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Camera gliding over a plane with a slow yaw (similarity warp), right image shifted."""
    ang = 0.004 * k
    c, s = np.cos(ang), np.sin(ang)
    x0, y0 = 300.0 + 4.0 * k, 300.0 + 1.5 * k
    M = np.array([[c, -s, x0], [s, c, y0]])
    Mi = cv2.invertAffineTransform(M)
    left = cv2.warpAffine(canvas, Mi, (W, H), flags=cv2.INTER_LINEAR)
    M2 = M.copy()
    M2[:, 2] += M[:, 0] * disparity_px
    right = cv2.warpAffine(canvas, cv2.invertAffineTransform(M2), (W, H), flags=cv2.INTER_LINEAR)
    return left, right


def _ba_times(runs: int, n_pts: int = 250) -> np.ndarray:
    """Seconds per windowed BA (7 keyframes, ``n_pts`` stereo points, perturbed poses)."""
    f, c, b = 400.0, (322.0, 241.0), 0.12
    out = []
    for seed in range(runs):
        rng = np.random.default_rng(seed)
        P = np.column_stack(
            [rng.uniform(-2, 2, n_pts), rng.uniform(-1.5, 1.5, n_pts), rng.uniform(1, 4, n_pts)]
        )
        lm = LocalMap()
        for k in range(7):
            R_wc = exp_so3(rng.normal(0, 0.01, 3)) if k else np.eye(3)
            p_wc = np.array([0.1 * k, 0.0, 0.0]) + (rng.normal(0, 0.01, 3) if k else 0.0)
            R_true, p_true = np.eye(3), np.array([0.1 * k, 0.0, 0.0])
            pc = (P - p_true) @ R_true
            u = f * pc[:, 0] / pc[:, 2] + c[0]
            v = f * pc[:, 1] / pc[:, 2] + c[1]
            uv = np.column_stack([u, v]) + rng.normal(0, 0.5, (n_pts, 2))
            ur = u - f * b / pc[:, 2]
            lm.add_keyframe(KeyframeObs(k, k, R_wc, p_wc, np.arange(n_pts), uv, ur))
        job = lm.job({i: P[i] + rng.normal(0, 0.02, 3) for i in range(n_pts)}, 1)
        assert job is not None
        res = local_bundle_adjustment(job, f, f, c[0], c[1], b, LocalMappingConfig())
        out.append(res.seconds)
    return np.array(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--features", type=int, default=200)
    ap.add_argument("--euroc", default=None, help="also time the full odometry on this folder")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    canvas = _canvas()
    frames = [_frame(canvas, k, 20.0) for k in range(args.frames)]
    fe = StereoFrontend(FrontendConfig(n_features=args.features))
    orb = cv2.ORB_create(nfeatures=1000, fastThreshold=20)
    fe.process(0, *frames[0])  # JIT warm-up (cached kernels load here)
    fe.reset()
    t_fe, t_orb, n_tracked = [], [], []
    parts: dict[str, list[float]] = {}
    for k, (left, right) in enumerate(frames):
        t0 = time.perf_counter()
        f = fe.process(k, left, right)
        t1 = time.perf_counter()
        orb.detectAndCompute(left, None)
        orb.detectAndCompute(right, None)
        t2 = time.perf_counter()
        t_fe.append(1e3 * (t1 - t0))
        t_orb.append(1e3 * (t2 - t1))
        n_tracked.append(int(np.isfinite(f.disparity_px).sum()))
        for key, val in f.timing_ms.items():
            parts.setdefault(key, []).append(val)
    fe_a, orb_a = np.array(t_fe), np.array(t_orb)
    mean, p99 = float(fe_a.mean()), float(np.percentile(fe_a, 99))
    orb_mean = float(orb_a.mean())

    pim_t = []
    rng = np.random.default_rng(0)
    w, a, dt = rng.normal(size=(6, 3)) * 0.1, rng.normal(size=(6, 3)), np.full(6, 1 / 125)
    Preintegrated().integrate(w, a, dt)
    for _ in range(200):
        p = Preintegrated()
        t0 = time.perf_counter()
        p.integrate(w, a, dt)
        pim_t.append(1e6 * (time.perf_counter() - t0))

    def verdict(ok: bool) -> str:
        return "PASS" if ok else "FAIL"

    print(f"front end, {args.frames} stereo frames {W}x{H}, budget {args.features} features")
    print(f"  stereo-matched features per frame: mean {np.mean(n_tracked):.0f}")
    for key, vals in parts.items():
        print(f"  {key:8s} mean {np.mean(vals):6.2f} ms")
    print(f"tracking mean      {mean:7.2f} ms   target <= 15 ms       {verdict(mean <= 15.0)}")
    print(f"tracking p99       {p99:7.2f} ms   target <= 35 ms       {verdict(p99 <= 35.0)}")
    print(f"ORB 1000 x 2 mean  {orb_mean:7.2f} ms   (same run)")
    print(
        f"ratio to ORB       {mean / orb_mean:7.2f}      target <= 0.50        "
        f"{verdict(mean <= 0.5 * orb_mean)}"
    )
    print(
        f"preintegration of 6 IMU samples (one frame at 125 Hz / 20.83 Hz): "
        f"median {np.median(pim_t):.1f} us"
    )
    ba = 1e3 * _ba_times(30)
    print(
        f"local BA, 7 keyframes x 250 stereo points: mean {ba.mean():.1f} ms, p99 "
        f"{np.percentile(ba, 99):.1f} ms   target < 48 ms (keyframe every frame at 20.83 Hz)  "
        f"{verdict(float(np.percentile(ba, 99)) < 48.0)}"
    )
    if args.euroc:
        import tempfile
        from pathlib import Path

        from usm_autonomy.slam.runner import run_euroc

        with tempfile.TemporaryDirectory() as tmp:
            summary = run_euroc(Path(args.euroc), Path(tmp) / "traj.txt", n_features=args.features)
        print(f"full odometry on {args.euroc} (stereo-inertial, incl. rectification):")
        print(
            f"  mean {summary.mean_ms:.1f} ms, p99 {summary.p99_ms:.1f} ms per frame "
            f"(real time at 20.83 Hz needs < 48 ms), tracked {summary.tracked}/{summary.frames}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

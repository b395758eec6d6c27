"""Simulator real-time factors (issue 3), single thread.

    .venv/bin/python benchmarks/bench_sim.py [--seconds S] [--scenarios a,b]
        [--right-view render,warp] [--quality]

Figures: simulated seconds per second, single thread, as wall-clock time and as the CPU time
of the simulating thread (the 'one core' figure; on a shared, loaded machine the wall-clock
figure is lower):

- full sensor simulation at 644 x 482: stereo rendering + IMU + pressure, target >= 1x;
  also with the ground-truth boxes computed for every frame (informative);
- the lower-resolution presets 'half' (322 x 241) and 'quarter' (161 x 120), target >= 4x;
- truth only (IMU, pressure and ground truth, no images), target >= 50x.

``--right-view`` names the ways of rendering the right camera to time (``camera.right_view``:
'warp' re-projects the left view, 'render' ray-casts it completely); with both, each rendering
figure is measured for both, one after the other in this process, and their ratio is printed.
``--quality`` prints how far the warped right view is from the ray-cast one on poses along the
trajectory (radiance difference, image difference, disparity agreement, ray-cast hole pixels).

The first frames load the Numba kernels from the cache; a warm-up runs before timing. The
machine's load matters: the script prints the load average next to the figures.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from usm_autonomy.sim.engine import SimEngine
from usm_autonomy.sim.scenarios import ScenarioFile, load_scenario
from usm_autonomy.sim.view_warp import view_difference


def _engine(name: str, preset: str, render: bool, right_view: str = "warp") -> SimEngine:
    scn, path = load_scenario(name)
    cam = scn.camera.model_copy(update={"preset": preset, "right_view": right_view})
    scn = scn.model_copy(update={"camera": cam})
    assert isinstance(scn, ScenarioFile)
    return SimEngine(scn, path, render=render)


def warp_quality(name: str, poses: int = 4, spacing_s: float = 1.5) -> list[dict[str, float]]:
    """Warped vs ray-cast right view of scenario ``name`` at ``poses`` poses ``spacing_s``
    apart along its trajectory (full resolution): :func:`view_difference` of the linear
    radiance, the image difference (DN), the fraction of ray-cast hole pixels and the
    gradient-energy ratio (sharpness) of the warped to the ray-cast image."""
    eng = _engine(name, "full", True)
    assert eng.renderers is not None
    left_r, right_r = eng.renderers
    fb = eng.rig.left.fx * eng.rig.baseline_m
    out: list[dict[str, float]] = []
    for k in range(poses):
        _drive(eng)
        step = eng.step(int(round(spacing_s * eng.rate_hz)))
        i = step.imu.t_s.shape[0] - 1
        t_s = float(step.imu.t_s[i])
        T0, T1 = eng.camera_poses(eng.body_pose(step.motion, i))
        left, scene = left_r.render_source(T0, t_s, seed=2 * k)
        ray_cast = right_r.render(T1, t_s, seed=2 * k + 1)
        warped, hole = right_r.render_warped(T1, t_s, left, scene, left_r.rays, T0,
                                             seed=2 * k + 1)
        q = view_difference(warped.radiance, ray_cast.radiance, warped.depth_m,
                            ray_cast.depth_m, fb)
        dn = np.abs(warped.image.astype(np.int16) - ray_cast.image.astype(np.int16))
        q["image_mean_abs_dn"] = float(dn.mean())
        q["image_p99_abs_dn"] = float(np.percentile(dn, 99))
        q["hole_fraction"] = float(hole.mean())
        q["label_agreement"] = float(np.mean(warped.label == ray_cast.label))

        def grad(img: np.ndarray) -> float:
            g = img.astype(np.float64)
            return float(np.mean(np.abs(np.diff(g, axis=1))) + np.mean(np.abs(np.diff(g, axis=0))))

        q["sharpness_ratio"] = grad(warped.image) / max(grad(ray_cast.image), 1e-12)
        q["t_s"] = t_s
        out.append(q)
    return out


def _drive(eng: SimEngine) -> None:
    if eng.platform.kind == "usm":
        nj = eng.platform.usm.geometry.n_joints  # type: ignore[union-attr]
        q = 0.3 * np.sin(np.arange(nj) + eng.t_s)
        eng.command(np.array([0.4, 0.0, 0.0, 0.0, 0.0, 0.08]), q, eng.t_s)


def realtime_factor(
    eng: SimEngine, seconds: float, boxes: bool, chunk: int | None = None
) -> tuple[float, float]:
    """(sim s per wall s, sim s per CPU s of this thread) over ``seconds`` of sim time.

    The CPU-time figure is what one dedicated core would achieve; on a shared, loaded machine
    the wall-clock figure is lower. ``chunk`` is the IMU block size (default: one camera period).
    """
    eng.warm_up()
    step = eng.step(eng.trigger_ratio)
    if eng.renderers is not None:
        seq, i = step.triggers[0]
        eng.render_stereo(seq, float(step.imu.t_s[i]), step.motion, i, boxes=boxes)
    block = chunk or eng.trigger_ratio
    n = int(round(seconds * eng.rate_hz / block))
    t0 = time.perf_counter()
    c0 = time.thread_time()
    for _ in range(n):
        _drive(eng)
        step = eng.step(block)
        if eng.renderers is not None:
            for seq, i in step.triggers:
                eng.render_stereo(seq, float(step.imu.t_s[i]), step.motion, i, boxes=boxes)
    wall = time.perf_counter() - t0
    cpu = time.thread_time() - c0
    sim = n * block / eng.rate_hz
    return sim / wall, sim / cpu


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per figure")
    ap.add_argument("--scenarios", default="pool_lin1,pipe_field")
    ap.add_argument("--right-view", default="warp",
                    help="comma-separated camera.right_view modes to time: render, warp")
    ap.add_argument("--quality", action="store_true",
                    help="also compare the warped right view with the ray-cast one")
    args = ap.parse_args()
    modes = [m for m in args.right_view.split(",") if m]
    if not modes or any(m not in ("render", "warp") for m in modes):
        ap.error(f"--right-view: expected render and/or warp, got {args.right_view!r}")
    rows: list[tuple[str, str, str, tuple[float, float], float]] = []
    quality: list[tuple[str, list[dict[str, float]]]] = []
    presets = (("full", "full 644x482: stereo + IMU + pressure", 1.0, False, 1.0),
               ("full", "full 644x482 + ground-truth boxes", 1.0, True, 1.0),
               ("half", "half 322x241: stereo + IMU + pressure", 2.0, False, 4.0),
               ("quarter", "quarter 161x120: stereo + IMU + pressure", 4.0, False, 4.0))
    for name in args.scenarios.split(","):
        engines = {m: _engine(name, "full", True, m) for m in modes}
        for preset, what, scale, boxes, target in presets:
            for m in modes:
                eng = engines[m] if preset == "full" else _engine(name, preset, True, m)
                rows.append((name, what, m, realtime_factor(eng, scale * args.seconds, boxes),
                             target))
        truth = _engine(name, "full", False)
        rows.append((name, "truth only (no images)", "-",
                     realtime_factor(truth, 20 * args.seconds, boxes=False, chunk=150), 50.0))
        if args.quality:
            quality.append((name, warp_quality(name)))
    load = os.getloadavg()
    print(f"bench_sim: one thread, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}, "
          f"{os.cpu_count()} CPUs")
    print(f"{'scenario':12s} {'what':40s} {'right':6s} {'wall':>9s} {'1 core':>9s}   target")
    by_key: dict[tuple[str, str], dict[str, float]] = {}
    for name, what, mode, (wall, cpu), target in rows:
        ok = "ok" if cpu >= target else "BELOW TARGET"
        print(f"{name:12s} {what:40s} {mode:6s} {wall:8.2f}x {cpu:8.2f}x   >= {target:g}x  {ok}")
        by_key.setdefault((name, what), {})[mode] = cpu
    if len(modes) == 2:
        print("speed-up of the warped right view (1-core figures, same process):")
        for (name, what), f in by_key.items():
            if "warp" in f and "render" in f:
                print(f"  {name:12s} {what:40s} warp / render = {f['warp'] / f['render']:.2f}")
    for name, qs in quality:
        print(f"warped vs ray-cast right view, {name} (full resolution, {len(qs)} poses):")
        for q in qs:
            print("  " + " ".join(f"{k}={v:.4g}" for k, v in q.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

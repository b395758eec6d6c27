"""Loop-closure benchmark: place recognition, loop correction, pool sequences, localisation.

Usage::

    .venv/bin/python benchmarks/bench_loop.py                       # synthetic figures only
    .venv/bin/python benchmarks/bench_loop.py --euroc MAP1 MAP2     # + pool sequences

``MAP1`` / ``MAP2`` are EuRoC folders from ``usm-autonomy sim export --scenario pool_map1``
(and ``pool_map2``). The map built on the first folder is saved and reused for localisation
mode on the second (same pool, other path).

Figures (targets from issue 10):

- place-recognition query against 1,000 keyframes (shipped vocabulary, inverted index, the
  covisibility-consistency detector): <= 5 ms;
- loop correction (PnP verification + essential-graph optimisation), 300 keyframes: <= 2 s;
- ATE odometry vs loop-closed on a synthetic revisit and on the pool sequences: <= 0.05 m;
- localisation mode per-frame time (<= the odometry's) and ATE (<= 0.03 m).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from usm_autonomy.slam.evaluation import evaluate
from usm_autonomy.slam.loop.closer import LoopCloser, LoopConfig
from usm_autonomy.slam.loop.covisibility import CovisibilityGraph
from usm_autonomy.slam.loop.database import KeyframeDatabase
from usm_autonomy.slam.loop.detector import LoopDetector
from usm_autonomy.slam.loop.map_io import load_map, save_map
from usm_autonomy.slam.loop.pipeline import open_sequence, run_localisation, run_with_loop
from usm_autonomy.slam.loop.synthetic import SYNTHETIC_CAMERA, SyntheticWorld, drifted
from usm_autonomy.slam.loop.vocabulary import load_default_vocabulary
from usm_autonomy.slam.trajectory_io import read_trajectory


def _line(name: str, value: str, target: str) -> None:
    print(f"{name:<58} {value:>22}   target {target}")


def bench_query(n_kf: int = 1000) -> None:
    """Query time of the inverted index + detector against ``n_kf`` keyframes."""
    voc = load_default_vocabulary()
    world = SyntheticWorld(n_points=60000, half_size_m=30.0, seed=4)
    db = KeyframeDatabase(voc.n_words)
    graph = CovisibilityGraph()
    rng = np.random.default_rng(0)
    vecs = []
    for i in range(n_kf):
        a = 2 * np.pi * i / n_kf
        T = world.pose_on_circle(a, radius_m=20.0 + 5.0 * np.sin(7 * a))
        f, idx = world.observe(T)
        v = voc.transform(f.desc)
        vecs.append((f.desc, v, idx))
        graph.add(i, idx)
        db.add(i, v)
    det = LoopDetector()
    q_ms, d_ms, t_ms, q_cpu, d_cpu = [], [], [], [], []
    for k in rng.integers(0, n_kf, 100):
        desc, v, idx = vecs[int(k)]
        t0 = time.perf_counter()
        vq = voc.transform(desc)
        t1, c1 = time.perf_counter(), time.thread_time()
        db.query(vq, 50)
        t2, c2 = time.perf_counter(), time.thread_time()
        det.candidates(int(k), vq, db, graph)
        t3, c3 = time.perf_counter(), time.thread_time()
        t_ms.append(1e3 * (t1 - t0))
        q_ms.append(1e3 * (t2 - t1))
        d_ms.append(1e3 * (t3 - t2))
        q_cpu.append(1e3 * (c2 - c1))
        d_cpu.append(1e3 * (c3 - c2))
    print(f"place recognition, {n_kf} keyframes, {voc.n_words} words, "
          f"{np.mean([len(x[0]) for x in vecs]):.0f} descriptors/keyframe")
    _line("  BoW transform of a keyframe (mean / p99)",
          f"{np.mean(t_ms):.2f} / {np.percentile(t_ms, 99):.2f} ms", "(info)")
    _line("  inverted-index query, wall (median / p99)",
          f"{np.median(q_ms):.2f} / {np.percentile(q_ms, 99):.2f} ms", "<= 5 ms")
    _line("  inverted-index query, thread CPU time (median)", f"{np.median(q_cpu):.2f} ms",
          "<= 5 ms")
    _line("  query + consistency checks, wall (median / p99)",
          f"{np.median(d_ms):.2f} / {np.percentile(d_ms, 99):.2f} ms", "<= 5 ms")
    _line("  query + consistency checks, thread CPU time (median)", f"{np.median(d_cpu):.2f} ms",
          "<= 5 ms")


def bench_synthetic_loop(n: int = 300) -> None:
    """A drifting lap that revisits the start: loop events, correction time, ATE."""
    world = SyntheticWorld(n_points=20000, half_size_m=12.0, seed=1)
    from usm_autonomy.slam.loop.vocabulary import Vocabulary

    voc = Vocabulary.train([world.desc[i::40] for i in range(40)], k=10, levels=3, seed=0)
    ang = np.linspace(0.0, 2 * np.pi * 1.08, n)
    T_true = [world.pose_on_circle(a, radius_m=8.0) for a in ang]
    T_odo = drifted(T_true, 0.0004, 1.0)
    lc = LoopCloser(SYNTHETIC_CAMERA, voc, LoopConfig(threaded=False))
    ins_ms = []
    for i in range(n):
        f, idx = world.observe(T_true[i])
        t0 = time.perf_counter()
        lc.insert(i, i, T_odo[i], f, idx + (10**6 if ang[i] > 1.5 * np.pi else 0))
        ins_ms.append(1e3 * (time.perf_counter() - t0))
    pt = np.array([T[:3, 3] for T in T_true])
    po = np.array([T[:3, 3] for T in T_odo])
    pm = np.array([lc.keyframes[i].T_map[:3, 3] for i in range(n)])
    loops = [e for e in lc.events if e.kind == "loop"]
    print(f"synthetic revisit, {n} keyframes on a 8 m circle, yaw drift 0.023 deg/kf")
    _line("  loops closed", str(len(loops)), ">= 1")
    if loops:
        _line("  loop correction time (verification + PGO), max",
              f"{max(e.duration_s for e in loops):.3f} s", "<= 2 s")
    _line("  keyframe insertion (detect, no loop), median",
          f"{np.median(ins_ms):.1f} ms", "(info)")
    rm = lambda p: float(np.sqrt(np.mean(np.sum((p - pt) ** 2, axis=1))))  # noqa: E731
    _line("  keyframe position RMSE odometry -> loop-closed",
          f"{rm(po):.3f} -> {rm(pm):.3f} m", "<= 0.05 m")


def _ate(traj, gt) -> float:  # noqa: ANN001
    return evaluate(traj, gt, align="se3", rpe_delta=None).ate.rmse


def bench_pool(paths: list[Path], out: Path, max_frames: int) -> None:
    """Odometry vs loop-closed ATE on the pool folders; localisation on the second."""
    voc = load_default_vocabulary()
    out.mkdir(parents=True, exist_ok=True)
    maps: list[Path] = []
    for p in paths:
        seq = open_sequence(p)
        gt = read_trajectory(next((p / "mav0").glob("state_groundtruth_estimate0/data.csv")))
        t0 = time.perf_counter()
        run = run_with_loop(seq, voc, max_frames=max_frames)
        wall = time.perf_counter() - t0
        loops = [e for e in run.closer.events if e.kind in ("loop", "merge")]
        print(f"{p.name}: {run.n_frames} frames, {run.n_keyframes} keyframes, {len(loops)} loops,"
              f" lost {run.n_lost}, wall {wall:.0f} s")
        _line("  per-frame time, tracking thread (mean)", f"{run.frame_ms.mean():.1f} ms",
              "keeps 20.83 Hz")
        _line("  ATE odometry", f"{_ate(run.odometry, gt):.3f} m", "(baseline)")
        if len(run.final) >= 3:
            _line("  ATE loop-closed (final)", f"{_ate(run.final, gt):.3f} m", "<= 0.05 m")
        if loops:
            _line("  loop correction time, max", f"{max(e.duration_s for e in loops):.2f} s",
                  "<= 2 s")
        mp = out / f"{p.name}.map.npz"
        save_map(mp, run.closer)
        maps.append(mp)
    if len(paths) >= 2:
        seq = open_sequence(paths[1])
        gt = read_trajectory(next((paths[1] / "mav0").glob("state_groundtruth_estimate0/data.csv")))
        slam_map = load_map(maps[0], seq.cam, voc)
        loc = run_localisation(seq, slam_map, max_frames=max_frames)
        print(f"localisation mode: map of {paths[0].name} ({len(slam_map.keyframes)} keyframes), "
              f"sequence {paths[1].name}")
        _line("  anchored keyframes / failed", f"{loc.n_anchors} / {loc.n_failed}", "(info)")
        _line("  per-frame time on the tracking path (mean)", f"{loc.track_ms.mean():.1f} ms",
              "<= odometry")
        if loc.anchor_ms.size:
            _line("  anchoring per keyframe (worker, mean)", f"{loc.anchor_ms.mean():.1f} ms",
                  "(info)")
        if len(loc.trajectory) >= 3:
            _line("  ATE localisation", f"{_ate(loc.trajectory, gt):.3f} m", "<= 0.03 m")
        else:
            _line("  ATE localisation", "never localised", "<= 0.03 m")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--euroc", nargs="*", default=[], help="pool_map1 [pool_map2] folders")
    ap.add_argument("--out", default="/tmp/bench_loop", help="maps and trajectories")
    ap.add_argument("--max-frames", type=int, default=0)
    ap.add_argument("--keyframes", type=int, default=1000)
    a = ap.parse_args()
    bench_query(a.keyframes)
    bench_synthetic_loop()
    if a.euroc:
        bench_pool([Path(p) for p in a.euroc], Path(a.out), a.max_frames)


if __name__ == "__main__":
    main()

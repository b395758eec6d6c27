"""Semantic labelling in the simulated pipe field (issue 9, section 16.2): detector boxes vote
map points, RANSAC fits the pipe axis, the pipe-labelled points are scored against the true
axis (target: >= 90 % within 0.5 m after RANSAC).

    .venv/bin/python benchmarks/bench_semantic.py [--frames N] [--boxes detector,truth]
        [--points depth,slam]

The vehicle surveys the pipe_field pipeline (``simgen.survey_poses``: 1.6 m above the axis,
looking 2 m ahead, 3.2 cm per frame by default, 644 x 482). Boxes: the shipped ONNX detector, or the
simulator's truth boxes for reference. Map points (``perception.semantic_eval.survey``):

- ``depth``: every frame's depth pixels at its true pose, voted per frame by the pipe
  observer's ``FrameVoter`` (what the missions without SLAM use);
- ``slam``: the stereo odometry run on the rendered stereo pairs (20 Hz stamps), its map
  points voted per keyframe by ``KeyframeVoter`` (the semantic map node's core, section 16.2
  proper). A lost track starts a new SLAM map in a new frame; each map is aligned to the
  world by its own keyframes' true camera positions (SE(3)).

The pipe bends, so the axis is fitted per 3 m stretch of the survey (RANSAC line, 0.35 m
inlier tolerance); the figure is the fraction of the RANSAC inliers within 0.5 m of the true
axis, beside the same fraction before RANSAC.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

from usm_autonomy.perception.semantic_eval import survey  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=750, help="survey frames")
    ap.add_argument("--step", type=float, default=0.032,
                    help="metres between frames (0.032: 0.64 m/s at the 20 Hz stamps)")
    ap.add_argument("--boxes", default="detector,truth",
                    help="comma-separated box sources: detector (shipped model), truth")
    ap.add_argument("--points", default="depth,slam",
                    help="comma-separated map-point sources: depth, slam")
    args = ap.parse_args()
    for pts in args.points.split(","):
        for src in args.boxes.split(","):
            r = survey(args.frames, src.strip(), pts.strip(), step_m=args.step)
            line = f"{int(r['frames'])} frames, {int(r.get('pipe_points', 0))} pipe-labelled points"
            if "keyframes" in r:
                line += (f" ({int(r['keyframes'])} keyframes in {int(r['maps'])} maps, "
                         f"{int(r['lost_frames'])} frames lost")
                if "alignment_rmse_m" in r:
                    line += f", map aligned to {r['alignment_rmse_m']:.3f} m rms"
                line += ")"
            if "within_0.5m_after" in r:
                ok = r["within_0.5m_after"] >= 0.9
                line += (f", within 0.5 m of the true axis: {100 * r['within_0.5m_before']:.1f} %"
                         f" before RANSAC, {100 * r['within_0.5m_after']:.1f} % of the "
                         f"{int(r['inliers'])} inliers after ({int(r['stretches_fitted'])} "
                         f"stretches; median {r['median_dist_after_m']:.2f} m)  target >= 90 % "
                         f"after RANSAC: {'PASS' if ok else 'FAIL'}")
            if "detector_ms_median" in r:
                line += f"; detector {r['detector_ms_median']:.1f} ms/frame"
            print(f"pipe_field survey, {pts} points, {src} boxes: {line}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Semantic labelling in the simulated pipe field (issue 9, section 16.2): the shipped ONNX
detector's boxes vote map points, RANSAC fits the pipe axis, and the pipe-labelled points are
scored against the true axis.

    .venv/bin/python benchmarks/bench_semantic.py [--frames N] [--boxes detector,truth]

The vehicle surveys the pipe_field pipeline (``simgen.survey_poses``: 1.6 m above the axis,
looking 2 m ahead, 8 cm per frame). Each frame is rendered (644 x 482, left camera); its boxes
come from the shipped detector (or, for reference, from the simulator's truth boxes), and the
frame's map points are its depth pixels (every 16th pixel, 0.2 m voxels) at the frame's true
pose, voted by :class:`usm_autonomy.inspection.pipe_observer.FrameVoter` into a
:class:`SemanticMap` exactly as the pipe observer's ``detector`` source does in a mission. The
map points are depth points at true poses, not SLAM map points (named substitution: it scores
perception, voting and RANSAC, not the odometry). The pipe bends, so the axis is fitted per
3 m stretch of the survey (RANSAC line, 0.35 m inlier tolerance), and the figure is the
fraction of the RANSAC inliers within 0.5 m of the true axis (target >= 90 %), beside the same
fraction before RANSAC.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

from usm_autonomy.perception.semantic_eval import survey  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300, help="survey frames (8 cm apart)")
    ap.add_argument("--boxes", default="detector,truth",
                    help="comma-separated box sources: detector (shipped model), truth")
    args = ap.parse_args()
    for src in args.boxes.split(","):
        r = survey(args.frames, src.strip())
        line = f"{int(r['frames'])} frames, {int(r['pipe_points'])} pipe-labelled points"
        if "within_0.5m_after" in r:
            ok = r["within_0.5m_after"] >= 0.9
            line += (f", within 0.5 m of the true axis: {100 * r['within_0.5m_before']:.1f} % "
                     f"before RANSAC, {100 * r['within_0.5m_after']:.1f} % of the "
                     f"{int(r['inliers'])} inliers after ({int(r['stretches_fitted'])} "
                     f"stretches; median {r['median_dist_after_m']:.2f} m)  target >= 90 % "
                     f"after RANSAC: {'PASS' if ok else 'FAIL'}")
        if "detector_ms_median" in r:
            line += f"; detector {r['detector_ms_median']:.1f} ms/frame"
        print(f"pipe_field survey, {src} boxes: {line}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Semantic labelling score on a simulated pipe survey (issue 9, section 16.2).

:func:`survey` flies the pipe_field survey (``simgen.survey_poses``: 1.6 m above the pipe axis,
looking 2 m ahead, 8 cm per frame), renders each frame, takes its boxes from a detector (the
shipped ONNX model) or from the simulator's truth boxes, and votes the frame's depth points
(every 16th pixel, 0.2 m voxels) at its true pose into a semantic map with
:class:`usm_autonomy.inspection.pipe_observer.FrameVoter`, as the pipe observer's ``detector``
source does in a mission. The map points are depth points at true poses, not SLAM map points
(a named substitution: it scores perception, voting and RANSAC, not the odometry). The pipe
bends, so the axis is fitted per 3 m stretch of the survey (RANSAC line, 0.35 m inlier
tolerance); the score is the fraction of the RANSAC inliers within 0.5 m of the true axis.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from usm_autonomy.inspection.pipe_observer import PIPE_CLASSES, FrameVoter
from usm_autonomy.perception.detector import DetectionSet
from usm_autonomy.perception.onnx_detector import OnnxDetector
from usm_autonomy.perception.semantic_map import fit_pipe_axis
from usm_autonomy.perception.training.simgen import survey_poses
from usm_autonomy.sim.engine import SimEngine
from usm_autonomy.sim.scenarios import load_scenario
from usm_autonomy.sim.truth import frame_boxes

__all__ = ["polyline_distance", "survey"]


def polyline_distance(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance (N,) of points ``p`` (N, 3) to the polyline ``poly`` (K, 3)."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    t = np.einsum("nkj,kj->nk", p[:, None, :] - a[None], ab) / np.maximum(
        np.einsum("kj,kj->k", ab, ab), 1e-12)
    foot = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
    d: np.ndarray = np.linalg.norm(p[:, None, :] - foot, axis=2).min(axis=1)
    return d


def survey(n_frames: int, boxes: str = "detector", stretch_m: float = 3.0) -> dict[str, float]:
    """Fly the survey with ``boxes`` from "detector" (the shipped model) or "truth"; returns
    the frame and point counts, the fractions within 0.5 m of the true axis before and after
    RANSAC, the inlier and fitted-stretch counts, the inliers' median distance and (detector)
    the median detection time."""
    scn, path = load_scenario("pipe_field")
    eng = SimEngine(scn, path, render=True)
    assert eng.renderers is not None
    cam = eng.rig.left
    K = np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])
    axis = eng.world.pipes[0].dense_ned
    det = OnnxDetector() if boxes == "detector" else None
    voter = FrameVoter(max_range_m=8.0, voxel_m=0.2)
    poses = survey_poses(eng, n_frames)
    t_det: list[float] = []
    for k, T in enumerate(poses):
        res = eng.renderers[0].render(T, 0.1 * k, seed=k)
        rgb = res.image if res.image.ndim == 3 else cv2.cvtColor(res.image, cv2.COLOR_GRAY2RGB)
        if det is not None:
            t0 = time.perf_counter()
            dets = det.detect(np.asarray(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), np.uint8))
            t_det.append(time.perf_counter() - t0)
        else:
            b, c, _ = frame_boxes(eng.world, cam, T, res.depth_m, res.label,
                                  scn.truth.min_box_px)
            dets = DetectionSet(np.asarray(b, np.float64).reshape(-1, 4),
                                np.asarray(c, np.int64), np.ones(len(c)))
        voter.add_frame(k, res.depth_m, T, K, dets)
    _, pts, label, cert = voter.map.labels()
    pipe = pts[np.isin(label, PIPE_CLASSES) & (cert >= voter.min_certainty)]
    out = {"frames": float(n_frames), "pipe_points": float(len(pipe))}
    if len(pipe) == 0:
        return out
    d_before = polyline_distance(pipe, axis)
    # stretches of the survey: each point belongs to the survey position nearest to it
    cam_xy = np.array([T[:2, 3] for T in poses])
    s_cam = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(cam_xy, axis=0), axis=1))])
    nearest = np.argmin(np.linalg.norm(pipe[:, None, :2] - cam_xy[None], axis=2), axis=1)
    stretch = (s_cam[nearest] // stretch_m).astype(int)
    kept = np.zeros(len(pipe), bool)
    rng = np.random.default_rng(0)
    n_fit = 0
    for s in np.unique(stretch):
        m = np.flatnonzero(stretch == s)
        if len(m) < 10:
            continue
        try:
            ax = fit_pipe_axis(pipe[m], rng, inlier_tol_m=0.35)
        except ValueError:
            continue
        kept[m[ax.inliers]] = True
        n_fit += 1
    d_after = d_before[kept]
    out.update({
        "within_0.5m_before": float(np.mean(d_before < 0.5)),
        "within_0.5m_after": float(np.mean(d_after < 0.5)) if len(d_after) else 0.0,
        "inliers": float(kept.sum()),
        "stretches_fitted": float(n_fit),
        "median_dist_after_m": float(np.median(d_after)) if len(d_after) else float("nan"),
    })
    if t_det:
        out["detector_ms_median"] = 1e3 * float(np.median(t_det))
    return out

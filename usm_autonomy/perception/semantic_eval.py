"""Semantic labelling score on a simulated pipe survey (issue 9, section 16.2).

:func:`survey` flies the pipe_field survey (``simgen.survey_poses``: 1.6 m above the pipe axis,
looking 2 m ahead, ``step_m`` apart), renders each frame and takes its boxes from a detector
(the shipped ONNX model) or from the simulator's truth boxes. The map points are either the
frame's depth pixels (every 16th, 0.2 m voxels) at its true pose, voted per frame by
:class:`usm_autonomy.inspection.pipe_observer.FrameVoter` as the pipe observer does in the
missions without SLAM, or the stereo odometry's map points on the rendered stereo pairs, voted
per keyframe by :class:`usm_autonomy.perception.keyframe_voting.KeyframeVoter` as the semantic
map node does (section 16.2 proper; each SLAM map is aligned to the world by its keyframes'
true camera positions). The pipe bends, so the axis is fitted per 3 m stretch of the survey (RANSAC
line, 0.35 m inlier tolerance); the score is the fraction of the RANSAC inliers within 0.5 m of
the true axis.
"""

from __future__ import annotations

import time
from typing import Any

import cv2
import numpy as np

from usm_autonomy.core.messages import SlamStatus
from usm_autonomy.inspection.pipe_observer import FrameVoter
from usm_autonomy.perception.detector import PIPE_CLASSES, DetectionSet
from usm_autonomy.perception.keyframe_voting import KeyframeVoter
from usm_autonomy.perception.onnx_detector import OnnxDetector
from usm_autonomy.perception.semantic_map import fit_pipe_axis
from usm_autonomy.perception.training.simgen import survey_poses
from usm_autonomy.sim.engine import SimEngine
from usm_autonomy.sim.scenarios import load_scenario
from usm_autonomy.sim.truth import frame_boxes
from usm_autonomy.slam.evaluation import umeyama
from usm_autonomy.slam.local_mapping import LocalMappingConfig
from usm_autonomy.slam.odometry import OdometryConfig, StereoCamera, StereoOdometry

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


def _score(pipe: np.ndarray, axis: np.ndarray, cam_xy: np.ndarray,
           stretch_m: float) -> dict[str, float]:
    """Fractions of ``pipe`` points within 0.5 m of the true ``axis`` before and after RANSAC
    per ``stretch_m`` of the survey (a point belongs to the survey position nearest to it)."""
    out = {"pipe_points": float(len(pipe))}
    if len(pipe) == 0:
        return out
    d_before = polyline_distance(pipe, axis)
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
    return out


def _boxes(det: OnnxDetector | None, eng: SimEngine, T: np.ndarray, res: Any,
           t_det: list[float]) -> DetectionSet:
    """The frame's boxes: the detector's on its image (timed into ``t_det``), or the truth."""
    if det is not None:
        rgb = res.image if res.image.ndim == 3 else cv2.cvtColor(res.image, cv2.COLOR_GRAY2RGB)
        t0 = time.perf_counter()
        d = det.detect(np.asarray(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), np.uint8))
        t_det.append(time.perf_counter() - t0)
        return d
    b, c, _ = frame_boxes(eng.world, eng.rig.left, T, res.depth_m, res.label,
                          eng.scn.truth.min_box_px)
    return DetectionSet(np.asarray(b, np.float64).reshape(-1, 4), np.asarray(c, np.int64),
                        np.ones(len(c)))


def survey(n_frames: int, boxes: str = "detector", points: str = "depth",
           stretch_m: float = 3.0, step_m: float = 0.08) -> dict[str, float]:
    """Fly ``n_frames`` of the survey, ``step_m`` apart, with ``boxes`` from "detector" (the
    shipped model) or "truth" and map points from "depth" or "slam" (module doc; the stereo
    frames get 20 Hz stamps; a lost track starts a new SLAM map, and each map is aligned to the
    world by SE(3) Umeyama on its keyframes' camera positions). Returns the frame and point
    counts, the fractions within 0.5 m of the true axis before and after RANSAC, the inlier and
    fitted-stretch counts, the inliers' median distance, (detector) the median detection time
    and (slam) keyframes, maps, lost frames and the alignment residual."""
    if boxes not in ("detector", "truth") or points not in ("depth", "slam"):
        raise ValueError(f"boxes must be detector/truth and points depth/slam, got "
                         f"{boxes!r}, {points!r}")
    scn, path = load_scenario("pipe_field")
    eng = SimEngine(scn, path, render=True)
    assert eng.renderers is not None
    cam = eng.rig.left
    K = np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])
    axis = eng.world.pipes[0].dense_ned
    det = OnnxDetector() if boxes == "detector" else None
    poses = survey_poses(eng, n_frames, step_m=step_m)
    depth_voter = FrameVoter(max_range_m=8.0, voxel_m=0.2)
    # SLAM: one semantic map per map the odometry builds (a lost track starts a new map in a
    # new frame); each is aligned to the world by its own keyframes
    segments: list[tuple[KeyframeVoter, list[np.ndarray], list[np.ndarray]]] = []
    odo = None
    if points == "slam":
        odo = StereoOdometry(
            StereoCamera(cam.fx, cam.fy, cam.cx, cam.cy, eng.rig.baseline_m, cam.width,
                         cam.height),
            OdometryConfig(mode="stereo", local_mapping=LocalMappingConfig(threaded=False)))
        T_c0_c1 = np.linalg.inv(eng.rig.T_b_c0) @ eng.rig.T_b_c1
    t_det: list[float] = []
    n_lost = 0
    for k, T in enumerate(poses):
        res = eng.renderers[0].render(T, 0.1 * k, seed=k)
        if odo is None:
            depth_voter.add_frame(k, res.depth_m, T, K, _boxes(det, eng, T, res, t_det))
            continue
        right = eng.renderers[1].render(T @ T_c0_c1, 0.1 * k, seed=k + 100_000)
        grey = [np.asarray(cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) if im.ndim == 3 else im,
                           np.uint8) for im in (res.image, right.image)]
        r = odo.process(k * 50_000_000, grey[0], grey[1])
        n_lost += r.status is SlamStatus.LOST
        if r.status is SlamStatus.INITIALISING or not segments:
            segments.append((KeyframeVoter(K, (cam.height, cam.width), keep_keyframes=12),
                             [], []))
        if r.is_keyframe and odo.keyframes:
            voter, kf_map, kf_world = segments[-1]
            kf = odo.keyframes[-1]
            mp = odo.map_points(kf.t_ns, kf.point_ids)
            voter.add_points(mp.ids, mp.p_m)
            voter.add_keyframe(kf.kf_id, kf.T_map_cam, kf.point_ids,
                               _boxes(det, eng, T, res, t_det))
            kf_map.append(kf.T_map_cam[:3, 3].copy())
            kf_world.append(T[:3, 3].copy())
    out: dict[str, float] = {"frames": float(n_frames)}
    cam_xy = np.array([T[:2, 3] for T in poses])
    if odo is None:
        pipe = depth_voter.map.labelled_points(PIPE_CLASSES, depth_voter.min_certainty)[1]
    else:
        odo.mapper.join()
        if segments:  # the current map's points at their final (bundle-adjusted) positions
            last = segments[-1][0]
            mp = odo.map_points(0, last.map.labels()[0])
            last.add_points(mp.ids, mp.p_m)
        parts, res2 = [], []
        for voter, kf_map, kf_world in segments:
            if len(kf_map) < 3:
                continue
            src, dst = np.array(kf_map), np.array(kf_world)
            R, t, _ = umeyama(src, dst)
            res2.append(np.sum((src @ R.T + t - dst) ** 2, axis=1))
            parts.append(voter.pipe_points() @ R.T + t)
        out.update({"keyframes": float(sum(len(sg[1]) for sg in segments)),
                    "maps": float(len(segments)), "lost_frames": float(n_lost)})
        if not parts:
            return out
        out["alignment_rmse_m"] = float(np.sqrt(np.mean(np.concatenate(res2))))
        pipe = np.concatenate(parts)
    out.update(_score(pipe, axis, cam_xy, stretch_m))
    if t_det:
        out["detector_ms_median"] = 1e3 * float(np.median(t_det))
    return out

"""Semantic map voting (section 16.2) and the RANSAC pipe-axis fit on a synthetic pipe field."""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.perception.detector import DetectionSet
from usm_autonomy.perception.semantic_map import SemanticMap, fit_pipe_axis, project_points

K = np.array([[400.0, 0, 322], [0, 400.0, 241], [0, 0, 1]])
HW = (482, 644)
AXIS_C = np.array([0.0, 0.0, 5.0])  # pipe axis through this point, map frame z down
AXIS_D = np.array([np.cos(0.6), np.sin(0.6), 0.0])  # diagonal in the images
RADIUS = 0.2


def _down_camera(x: float, y: float, alt_m: float = 3.0) -> np.ndarray:
    """Camera at (x, y, 5 - alt) looking along +z (down): x_cam = x_map, y_cam = y_map."""
    T = np.eye(4)
    T[:3, 3] = [x, y, 5.0 - alt_m]
    return T


def _scene(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = rng.uniform(-8, 8, 400)
    phi = rng.uniform(np.pi / 2, 3 * np.pi / 2, 400)  # upper half of the shell (z < axis)
    n1 = np.array([-AXIS_D[1], AXIS_D[0], 0.0])
    n2 = np.array([0.0, 0.0, 1.0])
    pipe = AXIS_C + np.outer(t, AXIS_D) + RADIUS * (np.outer(np.cos(phi), n1)
                                                     + np.outer(np.sin(phi), n2))
    pipe += rng.normal(0, 0.02, pipe.shape)
    sea = np.column_stack([rng.uniform(-9, 9, 1500), rng.uniform(-9, 9, 1500),
                           5.0 + RADIUS + rng.normal(0, 0.05, 1500)])
    pts = np.vstack([pipe, sea])
    is_pipe = np.r_[np.ones(len(pipe), bool), np.zeros(len(sea), bool)]
    return pts, is_pipe, np.arange(len(pts), dtype=np.int64)


def _boxes_for(T: np.ndarray, pipe_pts: np.ndarray, rng: np.random.Generator) -> DetectionSet:
    uv, z = project_points(pipe_pts, T, K)
    ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < HW[1]) & (uv[:, 1] >= 0) & (uv[:, 1] < HW[0])
    if ok.sum() < 5:
        return DetectionSet.empty()
    lo, hi = uv[ok].min(axis=0) - 15, uv[ok].max(axis=0) + 15  # loose box, as a detector gives
    boxes = [np.r_[lo, hi]]
    scores = [0.9]
    if rng.random() < 0.3:  # a false positive on the seabed
        u, v = rng.uniform(0, 500), rng.uniform(0, 350)
        boxes.append(np.array([u, v, u + 120, v + 120]))
        scores.append(0.4)
    return DetectionSet(np.clip(np.array(boxes), 0, [HW[1], HW[0], HW[1], HW[0]]),
                        np.zeros(len(boxes), np.int64), np.array(scores))


def _axis_dist(p: np.ndarray) -> np.ndarray:
    r = p - AXIS_C
    return np.linalg.norm(r - np.outer(r @ AXIS_D, AXIS_D), axis=1)


def test_votes_once_per_keyframe_and_retroactively() -> None:
    sm = SemanticMap(n_classes=3)
    dets = DetectionSet(np.array([[300.0, 200, 350, 280], [300, 200, 340, 260]]),
                        np.array([0, 2]), np.array([0.9, 0.5]))
    T = _down_camera(0.0, 0.0)
    sm.add_keyframe(1, T, K, HW, dets)
    sm.upsert_points([10, 11], [[0.0, 0.0, 5.0], [-1.0, -1.0, 5.0]])  # centre pixel; outside
    assert sm.vote(1, [10, 11]) == 2
    assert sm.vote(1, [10, 11]) == 0  # the same keyframe votes once per point
    assert list(sm.counters(10)) == [1.0, 0.0, 1.0, 0.0]  # pipe and dock boxes both hold it
    assert list(sm.counters(11)) == [0.0, 0.0, 0.0, 1.0]  # no class
    # a point created later by another keyframe, visible in keyframe 1: voted retroactively
    sm.add_keyframe(2, _down_camera(0.1, 0.0), K, HW, DetectionSet.empty())
    sm.upsert_points([12], [[0.05, 0.1, 5.0]])
    assert sm.vote_retroactively([12]) == 2
    assert list(sm.counters(12)) == [1.0, 0.0, 1.0, 1.0]
    ids, p, label, cert = sm.labels()
    assert dict(zip(ids.tolist(), label.tolist(), strict=True))[11] == -1
    assert cert[list(ids).index(12)] == pytest.approx(100 / 3)
    msg = sm.to_message(5)
    assert msg.labels is not None and msg.certainty is not None and len(msg.ids) == 3
    with pytest.raises(KeyError):
        sm.vote(99, [10])
    with pytest.raises(ValueError, match="class id"):
        sm.add_keyframe(3, T, K, HW, DetectionSet(np.zeros((1, 4)), np.array([5]), np.ones(1)))


def test_confidence_weighting() -> None:
    sm = SemanticMap(n_classes=3, confidence_weighting=True)
    sm.add_keyframe(1, _down_camera(0, 0), K, HW,
                    DetectionSet(np.array([[0.0, 0, 644, 482]]), np.array([1]), np.array([0.3])))
    sm.upsert_points([1], [[0.0, 0.0, 5.0]])
    sm.vote(1, [1])
    assert sm.counters(1)[1] == pytest.approx(0.3)


def test_pipe_field_labelling_and_ransac_axis() -> None:
    rng = np.random.default_rng(7)
    pts, is_pipe, ids = _scene(rng)
    sm = SemanticMap()
    kf = 0
    # the vehicle flies along the pipe; each keyframe sees new points, old keyframes vote too
    for k, s in enumerate(np.linspace(-7, 7, 15)):
        c = AXIS_C + s * AXIS_D
        T = _down_camera(c[0] + rng.normal(0, 0.3), c[1] + rng.normal(0, 0.3))
        sm.add_keyframe(kf, T, K, HW, _boxes_for(T, pts[is_pipe], rng))
        uv, z = project_points(pts, T, K)
        seen = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < 644) & (uv[:, 1] >= 0) & (uv[:, 1] < 482)
        new = seen & (rng.random(len(pts)) < 0.7) if k else seen
        sm.upsert_points(ids[new], pts[new])
        sm.vote(kf, ids[seen])
        sm.vote_retroactively(ids[new])
        kf += 1
    out_ids, p, label, cert = sm.labels()
    pipe_lab = label == 0
    assert pipe_lab.sum() > 100
    d_before = _axis_dist(p[pipe_lab])
    axis = fit_pipe_axis(p[pipe_lab], np.random.default_rng(0), inlier_tol_m=0.35)
    d_after = _axis_dist(p[pipe_lab][axis.inliers])
    frac = float(np.mean(d_after < 0.5))
    assert frac >= 0.9
    assert np.mean(d_before < 0.5) < frac  # the loose boxes labelled seabed points too
    assert abs(float(axis.direction @ AXIS_D)) > 0.99
    assert axis.direction_sigma_rad < 0.05
    assert len(axis.polyline_m) >= 4
    assert np.all(_axis_dist(axis.polyline_m) < 0.3)
    assert np.all(axis.sigma_m > 0) and axis.rmse_m < 0.35


def test_cylinder_fit_recovers_the_radius() -> None:
    rng = np.random.default_rng(3)
    pts, is_pipe, _ = _scene(rng)
    outliers = rng.uniform(-5, 5, (60, 3)) + AXIS_C
    axis = fit_pipe_axis(np.vstack([pts[is_pipe], outliers]), rng, inlier_tol_m=0.08,
                         radius_m=RADIUS)
    assert axis.inliers[: is_pipe.sum()].mean() > 0.9
    assert axis.inliers[is_pipe.sum():].mean() < 0.2
    assert abs(float(axis.direction @ AXIS_D)) > 0.99
    with pytest.raises(ValueError, match="at least"):
        fit_pipe_axis(np.zeros((3, 3)), rng)

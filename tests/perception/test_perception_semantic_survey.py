"""Semantic labelling end to end in the simulated pipe field: rendered frames, the shipped
detector's boxes, depth map points voted per frame, RANSAC per stretch, scored against the true
pipe axis (issue 9 target: >= 90 % of the pipe-labelled points within 0.5 m after RANSAC)."""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.perception.semantic_eval import polyline_distance, survey


def test_polyline_distance() -> None:
    poly = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 10.0, 0.0]])
    p = np.array([[5.0, 2.0, 0.0], [12.0, 5.0, 0.0], [-3.0, 0.0, 4.0], [10.0, 0.0, 1.0]])
    assert np.allclose(polyline_distance(p, poly), [2.0, 2.0, 5.0, 1.0])


@pytest.mark.slow
def test_detector_labels_the_pipe_in_the_simulated_field() -> None:
    r = survey(120, "detector")  # 9.6 m of pipe; shorter surveys end with points seen by few frames
    assert r["pipe_points"] >= 100
    assert r["stretches_fitted"] >= 2
    assert r["within_0.5m_after"] >= 0.9
    assert r["within_0.5m_after"] >= r["within_0.5m_before"]  # RANSAC drops outliers


@pytest.mark.slow
def test_slam_map_points_are_labelled_along_the_pipe() -> None:
    # the stereo odometry on the rendered pairs, its keyframes voted by the semantic map core;
    # 9.6 m of pipe
    r = survey(300, "detector", "slam", step_m=0.032)
    assert r["keyframes"] >= 30 and r["alignment_rmse_m"] < 0.3
    assert r["pipe_points"] >= 50
    assert r["within_0.5m_after"] >= 0.9

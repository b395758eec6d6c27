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

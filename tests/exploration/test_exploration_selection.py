"""Eq. (14.11) goal selection and the three strategies."""

from __future__ import annotations

import math

import numpy as np
import pytest

from usm_autonomy.exploration.frontiers import Candidates
from usm_autonomy.exploration.selection import (
    STRATEGIES,
    CostWeights,
    SelectionError,
    candidate_costs,
    select_goal,
    weights_for,
    wrap_angle,
)


def _cands() -> Candidates:
    # C1 close behind-left, C2 ahead-right with a large gain, C3 straight ahead, poor gain
    p = np.array([[-2.0, 2.0, 10.0], [8.0, 3.0, 10.0], [9.0, 0.0, 14.0]])
    return Candidates(p, p.copy(), np.array([10, 10, 10]), np.array([0.2, 0.9, 0.1]),
                      np.arange(3), 3)


def test_strategies_pick_as_figure_14_9() -> None:
    c = _cands()
    p_r = np.array([0.0, 0.0, 10.0])
    assert select_goal(c, p_r, 0.0, weights_for("nearest")).index == 0
    assert select_goal(c, p_r, 0.0, weights_for("information_gain")).index == 1
    sel = select_goal(c, p_r, 0.0, weights_for("combined"))
    assert sel is not None and sel.index == 1
    assert sel.distance_m == pytest.approx(math.hypot(8.0, 3.0))
    assert sel.yaw_change_rad == pytest.approx(math.atan2(3.0, 8.0))
    assert sel.info_gain == pytest.approx(0.9)


def test_cost_terms_and_weights() -> None:
    c = _cands()
    w = CostWeights(w_l=1.0, w_d=2.0, w_theta=3.0, w_i=4.0)
    cost, dist, dd, dyaw = candidate_costs(c, [0.0, 0.0, 10.0], math.pi, w)
    assert dd.tolist() == [0.0, 0.0, 4.0]
    assert dyaw[2] == pytest.approx(math.pi)  # heading south, candidate due north
    assert np.allclose(cost, dist + 2 * dd + 3 * dyaw - 4 * c.info_gain)
    # free heading: no yaw term
    _, _, _, dyaw_nan = candidate_costs(c, [0.0, 0.0, 10.0], float("nan"), w)
    assert np.all(dyaw_nan == 0.0)
    assert select_goal(Candidates.empty(), [0, 0, 0], 0.0, w) is None


def test_bad_input() -> None:
    with pytest.raises(SelectionError, match="unknown strategy"):
        weights_for("random")
    with pytest.raises(SelectionError, match=">= 0"):
        CostWeights(w_l=-1.0)
    with pytest.raises(SelectionError, match="at least one"):
        CostWeights(w_l=0.0)
    with pytest.raises(SelectionError, match="finite 3-vector"):
        candidate_costs(_cands(), [0.0, np.nan, 0.0], 0.0, CostWeights())
    assert set(STRATEGIES) == {"nearest", "information_gain", "combined"}
    custom = CostWeights(w_l=2.0)
    assert weights_for("combined", custom) is custom
    assert np.allclose(wrap_angle([3 * math.pi, -3 * math.pi / 2]), [-math.pi, math.pi / 2])

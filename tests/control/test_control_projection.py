"""Newton projection onto the path with line search (appendix E)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from usm_autonomy.control.path import ROW_POS, SplinePath
from usm_autonomy.control.projection import (
    end_effector_window,
    project_global,
    project_point,
)
from usm_autonomy.control.scenarios import hairpin


def _circle(radius: float = 2.0) -> SplinePath:
    a = np.linspace(0.0, 2.0 * math.pi, 24, endpoint=False)
    return SplinePath(np.c_[radius * np.cos(a), radius * np.sin(a), np.zeros(24)], closed=True)


def _brute(path: SplinePath, p: np.ndarray, lo: float, hi: float) -> float:
    s = np.linspace(lo, hi, 40001)
    d = np.linalg.norm(path.evaluate_many(s)[:, ROW_POS] - p, axis=1)
    return float(s[np.argmin(d)])


def test_newton_matches_brute_force_and_is_orthogonal() -> None:
    path = hairpin(0.5)
    rng = np.random.default_rng(3)
    for _ in range(12):
        s_true = rng.uniform(0.5, path.length_m - 0.5)
        pt = path.evaluate(s_true)
        p = pt.position + rng.uniform(-0.3, 0.3) * pt.u + rng.uniform(-0.3, 0.3) * pt.v
        res = project_point(path, p, s_true + rng.uniform(-0.4, 0.4))
        assert res.converged and not res.at_bound
        assert res.s_m == pytest.approx(_brute(path, p, s_true - 1.0, s_true + 1.0), abs=2e-4)
        r = p - path.position(res.s_m)
        assert abs(float(r @ path.tangent(res.s_m))) < 1e-7  # f'(s) = 0 at the projection
        assert res.iterations <= 10


def test_warm_start_crosses_the_seam_of_a_closed_path() -> None:
    c = _circle(2.0)
    ang = -0.3
    p = np.array([2.5 * math.cos(ang), 2.5 * math.sin(ang), 0.2])
    res = project_point(c, p, 0.3)  # start just after the seam, answer just before it
    assert res.converged
    assert c.wrap(res.s_m) == pytest.approx(c.length_m + ang * 2.0, abs=5e-3)
    assert res.distance_m == pytest.approx(math.hypot(0.5, 0.2), abs=1e-3)


def test_end_of_open_path_and_extrapolation() -> None:
    line = SplinePath([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    res = project_point(line, np.array([12.0, 1.0, 0.0]), 9.0)
    assert res.s_m == pytest.approx(10.0) and res.at_bound  # remark E.4: stop at the end
    res = project_point(line, np.array([12.0, 1.0, 0.0]), 9.0, s_hi=20.0)
    assert res.s_m == pytest.approx(12.0, abs=1e-9) and res.distance_m == pytest.approx(1.0)
    res = project_point(line, np.array([-2.0, 1.0, 0.0]), 1.0, s_lo=-5.0)
    assert res.s_m == pytest.approx(-2.0, abs=1e-9)


def test_gradient_fallback_at_the_centre_of_curvature() -> None:
    # Remark E.2: at the centre every point is a minimiser; the search must still terminate
    # with a finite parameter at distance R (f'' <= 0 there, so the gradient step is used).
    c = _circle(2.0)
    res = project_point(c, np.zeros(3), 1.0)
    assert math.isfinite(res.s_m) and res.distance_m == pytest.approx(2.0, abs=1e-3)
    res = project_point(c, np.array([0.3, 0.0, 0.0]), 6.0)  # beyond the centre: f'' < 0
    assert res.converged and res.distance_m == pytest.approx(1.7, abs=1e-3)


def test_window_resolves_the_figure_15_4_ambiguity() -> None:
    path = hairpin(0.5)  # straights 4 m apart at y = 0 and y = 4
    p = np.array([2.0, 1.6, 0.0])  # nearer the first straight (1.6 m) than the second (2.4 m)
    glob = project_global(path, p)
    assert path.position(glob.s_m)[1] == pytest.approx(0.0, abs=0.02)  # spline, not a ruler
    # A tip belonging to a base on the return straight must project onto that straight.
    s_base = path.length_m - 3.0
    lo, hi = end_effector_window(s_base, 1.0, 0.5)
    assert (lo, hi) == pytest.approx((s_base + 0.5, s_base + 1.5))
    res = project_global(path, p, lo, hi)
    assert path.position(res.s_m)[1] == pytest.approx(4.0, abs=0.02)
    assert lo <= res.s_m <= hi
    assert end_effector_window(5.0, -2.0, 0.5) == pytest.approx((2.0, 4.0))


def test_global_projection_on_closed_path_and_bad_input() -> None:
    c = _circle(2.0)
    p = np.array([0.0, -3.0, 0.0])
    res = project_global(c, p)
    np.testing.assert_allclose(c.position(res.s_m), [0.0, -2.0, 0.0], atol=2e-3)
    with pytest.raises(ValueError, match="finite"):
        project_point(c, np.array([np.nan, 0.0, 0.0]), 0.0)
    with pytest.raises(ValueError, match="empty"):
        project_point(c, p, 0.0, 2.0, 1.0)

"""Smoothing pieces: fillets, the C2 spline, definition 12.1, allowance, shortcuts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from usm_autonomy.planning.smoothing import (
    CurvatureLimits,
    SmoothingError,
    allowance,
    dedupe,
    densify,
    feasibility,
    fillet,
    shortcut,
    spline_through,
)


def test_fillet_rounds_corners_with_the_radius() -> None:
    poly = np.array([[0.0, 0, 0], [20.0, 0, 0], [20.0, 20.0, 0]])
    f = fillet(poly, 4.0, 0.1)
    centre = np.array([16.0, 4.0, 0.0])
    arc = f[(f[:, 0] > 16.0 + 1e-6) & (f[:, 1] < 4.0 - 1e-6)]
    assert arc.shape[0] > 10
    assert np.allclose(np.linalg.norm(arc - centre, axis=1), 4.0, atol=1e-9)
    assert np.allclose(f[0], poly[0]) and np.allclose(f[-1], poly[-1])
    sp = spline_through(densify(f, 1.0))
    rep = feasibility(sp, CurvatureLimits(0.3, 0.3))
    assert rep.feasible and rep.kappa_max_per_m == pytest.approx(0.25, rel=0.3)


def test_spline_feasibility_on_a_circle() -> None:
    th = np.linspace(0, math.pi, 40)
    r = 3.0
    pts = np.stack([r * np.cos(th), r * np.sin(th), 0.1 * th], axis=1)
    sp = spline_through(pts)
    ok = feasibility(sp, CurvatureLimits(0.4, 0.4))
    # natural end conditions (zero curvature at the ends) make it overshoot inside a little
    assert ok.feasible and ok.kappa_yaw_max_per_m == pytest.approx(1 / r, rel=0.25)
    bad = feasibility(sp, CurvatureLimits(0.2, 0.2))
    assert not bad.feasible and "horizontal curvature" in bad.reason
    tors = feasibility(sp, CurvatureLimits(1.0, 1.0, k_torsion_per_m=1e-4))
    assert not tors.feasible and "torsion" in tors.reason
    with pytest.raises(SmoothingError):
        spline_through([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]])


def test_allowance_and_shortcut() -> None:
    poly = np.array([[0.0, 0, 0], [10.0, 0, 0], [10.0, 10.0, 0]])
    sp = spline_through(poly)
    _, _, alpha, near = allowance(sp, poly)
    assert alpha.max() > 0.5 and np.all(alpha >= 0)
    sp2 = spline_through(densify(poly, 0.5))
    _, _, alpha2, _ = allowance(sp2, poly)
    assert alpha2.max() < alpha.max()  # dense knots hug the piecewise path
    zig = np.array([[0.0, 0, 0], [1, 0.1, 0], [2, 0, 0], [3, 0.1, 0], [4, 0, 0]])
    assert shortcut(zig, lambda a, b: True).shape == (2, 3)
    kept = shortcut(zig, lambda a, b: abs(a[0] - b[0]) <= 2.0)
    assert kept.shape == (3, 3) and np.allclose(kept[-1], zig[-1])
    d = dedupe([[0, 0, 0], [0, 0, 0.001], [1, 0, 0], [1.0, 0, 0.0005]])
    assert d.shape == (2, 3) and np.allclose(d[-1], [1.0, 0, 0.0005])

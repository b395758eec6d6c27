"""Arc-length natural cubic spline, Frenet / rotation-minimising / level frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from usm_autonomy.control.path import ROW_POS, ROW_SCALARS, ROW_TAN, PathError, SplinePath
from usm_autonomy.control.scenarios import hairpin, helix


def _circle(radius: float = 2.0, n: int = 16) -> SplinePath:
    a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    return SplinePath(np.c_[radius * np.cos(a), radius * np.sin(a), np.zeros(n)], closed=True)


def _helix_points(r: float, c: float, turns: float, n: int) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * math.pi * turns, n)
    return np.c_[r * np.cos(a), r * np.sin(a), c * a]


def test_straight_line_is_arc_length_parameterised() -> None:
    p = SplinePath([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0]])
    assert p.length_m == pytest.approx(5.0, abs=1e-12)
    np.testing.assert_allclose(p.position(2.5), [1.5, 2.0, 0.0], atol=1e-12)
    assert p.curvature(1.0) == pytest.approx(0.0, abs=1e-12)
    # Open paths continue along their end tangents (remark E.4).
    np.testing.assert_allclose(p.position(-1.0), [-0.6, -0.8, 0.0], atol=1e-12)
    np.testing.assert_allclose(p.position(6.0), [3.6, 4.8, 0.0], atol=1e-12)


def test_unit_speed_and_chord_consistency() -> None:
    p = hairpin(0.5)
    s = np.linspace(0.0, p.length_m, 4001)
    rows = p.evaluate_many(s)
    chord = np.linalg.norm(np.diff(rows[:, ROW_POS], axis=0), axis=1)
    np.testing.assert_allclose(chord / np.diff(s), 1.0, atol=2e-5)
    np.testing.assert_allclose(np.linalg.norm(rows[:, ROW_TAN], axis=1), 1.0, atol=1e-12)


def test_closed_circle_length_and_curvature() -> None:
    p = _circle(2.0, 16)
    assert p.closed
    assert p.length_m == pytest.approx(2.0 * math.pi * 2.0, rel=2e-4)
    s, rows = p.sample()
    np.testing.assert_allclose(rows[:, ROW_SCALARS, 0], 0.5, rtol=0.02)
    # Periodic: position, tangent and curvature vector continue across the seam.
    a, b = p.evaluate(p.length_m - 1e-9), p.evaluate(0.0)
    np.testing.assert_allclose(a.position, b.position, atol=1e-8)
    np.testing.assert_allclose(a.tangent, b.tangent, atol=1e-7)
    np.testing.assert_allclose(a.curvature_vector, b.curvature_vector, atol=1e-6)
    np.testing.assert_allclose(p.position(p.length_m + 1.0), p.position(1.0), atol=1e-9)


def test_helix_curvature_and_torsion() -> None:
    r, c = 2.5, 0.8
    p = SplinePath(_helix_points(r, c, 2.0, 49))
    s, rows = p.sample()
    mid = (s > 4.0) & (s < p.length_m - 4.0)
    kappa = r / (r * r + c * c)
    tau = c / (r * r + c * c)
    np.testing.assert_allclose(rows[mid, ROW_SCALARS, 0], kappa, rtol=0.03)
    np.testing.assert_allclose(rows[mid, ROW_SCALARS, 1], tau, rtol=0.1)


def test_c2_continuity_at_waypoints() -> None:
    p = hairpin(0.5)
    _, rows = p.sample(0.0005)
    # No jumps in the curvature vector anywhere (C2): 0.5 mm apart, samples differ little,
    # including across the waypoints (knots) where the cubic pieces meet.
    assert float(np.abs(np.diff(rows[:, 2], axis=0)).max()) < 5e-3
    assert float(np.abs(np.diff(rows[:, ROW_TAN], axis=0)).max()) < 1e-3


def test_rmaf_is_rotation_minimising_and_orthonormal() -> None:
    p = SplinePath(_helix_points(2.5, 0.8, 1.5, 37))
    h = 1e-4
    for s in (3.0, 7.5, 12.0):
        u_plus, u_minus = p.evaluate(s + h).u, p.evaluate(s - h).u
        pt = p.evaluate(s)
        du = (u_plus - u_minus) / (2.0 * h)
        assert abs(float(du @ pt.v)) < 1e-6  # no rotation about the tangent, eq. (15.10)
        F = pt.rmaf
        np.testing.assert_allclose(F.T @ F, np.eye(3), atol=1e-9)
        assert np.linalg.det(F) == pytest.approx(1.0)
        w = p.frame_angular_rate(s)
        np.testing.assert_allclose(w, pt.curvature * p.frenet_frame(s)[:, 2], atol=1e-9)


def test_rmaf_starts_level_and_closes_on_loops() -> None:
    p = SplinePath(_helix_points(2.0, 0.5, 0.8, 16))
    u0 = p.evaluate(0.0).u
    assert abs(u0[2]) < 1e-12 and abs(float(u0 @ p.tangent(0.0))) < 1e-12
    # A closed 3-D loop: the holonomy is spread along the loop so the frame closes.
    a = np.linspace(0.0, 2.0 * math.pi, 12, endpoint=False)
    loop = SplinePath(np.c_[3 * np.cos(a), 2 * np.sin(a), 0.8 * np.sin(2 * a)], closed=True)
    assert loop.frame_roll_rate != 0.0
    np.testing.assert_allclose(loop.rmaf_frame(loop.length_m - 1e-9), loop.rmaf_frame(0.0),
                               atol=1e-6)


def test_frenet_frame_and_fallback_on_straight() -> None:
    c = _circle(2.0)
    F = c.frenet_frame(1.0)
    pt = c.evaluate(1.0)
    np.testing.assert_allclose(F[:, 1], -pt.position / np.linalg.norm(pt.position), atol=0.02)
    line = SplinePath([[0, 0, 0], [1, 0, 0]])
    F = line.frenet_frame(0.5)
    assert np.all(np.isfinite(F)) and np.linalg.det(F) == pytest.approx(1.0)


def test_curvature_components_split_yaw_and_pitch() -> None:
    k_h, k_v = hairpin(0.5).curvature_components()
    assert np.abs(k_v).max() < 1e-9 and k_h.max() > 0.45  # starboard turn, level
    k_h, k_v = helix().curvature_components()
    assert np.abs(k_v).max() > 0.02  # level lead-in bends up into the climb
    hx = helix()
    slope_mid = math.asin(-hx.tangent(0.6 * hx.length_m)[2])
    assert slope_mid == pytest.approx(math.atan(0.8 / 2.5), abs=0.02)  # climbing
    assert hx.max_slope_rad() >= slope_mid


@pytest.mark.parametrize(
    ("points", "kwargs", "match"),
    [
        ([[0.0, 0.0, 0.0]], {}, ">= 2 waypoints"),
        ([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], {"closed": True}, ">= 3 waypoints"),
        ([[0.0, 0.0, 0.0], [1.0, np.nan, 0.0]], {}, "NaN"),
        ([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]], {}, "repeated"),
        ([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 0.0]], {}, "closed=True"),
        ([[0.0, 0.0], [1.0, 0.0]], {}, r"\(n, 3\)"),
        ("abc", {}, "numeric"),
    ],
)
def test_bad_waypoints_are_refused(points: object, kwargs: dict, match: str) -> None:
    with pytest.raises(PathError, match=match):
        SplinePath(points, **kwargs)  # type: ignore[arg-type]

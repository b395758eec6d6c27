"""Base-link guidance: eqs. (15.2)-(15.4), (15.13), ILOS."""

from __future__ import annotations

import math

import numpy as np
import pytest

from usm_autonomy.control.guidance import (
    GuidanceParams,
    GuidanceState,
    base_guidance,
    euler_rates_to_body,
    los_angles,
    path_speed,
    wrap_angle,
)
from usm_autonomy.control.kinematics import rotation_zyx
from usm_autonomy.control.path import SplinePath


def _circle(radius: float = 2.0) -> SplinePath:
    a = np.linspace(0.0, 2.0 * math.pi, 24, endpoint=False)
    return SplinePath(np.c_[radius * np.sin(a), radius * (1 - np.cos(a)), np.zeros(24)],
                      closed=True)


def test_los_angles_point_back_to_the_path() -> None:
    psi, theta = los_angles(0.0, 1.0, 0.0, 1.0)  # 1 m to starboard
    assert psi == pytest.approx(-math.pi / 4) and theta == pytest.approx(0.0)
    psi, theta = los_angles(0.0, 0.0, 2.0, 2.0)  # 2 m below (v axis down on a level path)
    assert theta == pytest.approx(math.pi / 4)  # climb back
    psi, _ = los_angles(0.0, 1.0, 0.0, 1.0, y_int=1.0)  # ILOS adds the integral term
    assert psi == pytest.approx(-math.atan(2.0))


def test_path_speed_eq_15_3() -> None:
    assert path_speed(0.0, 0.0, 0.0, 0.5, 0.8) == pytest.approx(0.8)
    assert path_speed(0.3, 0.0, 0.0, 0.5, 0.8) > 0.8  # vehicle ahead: the frame catches up
    assert path_speed(-0.3, 0.0, 0.0, 0.5, 0.8) < 0.8
    # Off the path the frame moves at the along-track component of the LOS velocity.
    y = 1.0
    assert path_speed(0.0, y, 0.0, 1.0, 1.0) == pytest.approx(1.0 / math.sqrt(2.0))


def test_euler_rate_mapping_inverts_eq_2_7() -> None:
    phi, theta = 0.1, 0.3
    p, q, r = euler_rates_to_body(phi, theta, 0.2, -0.1, 0.4)
    sf, cf, tt, ct = math.sin(phi), math.cos(phi), math.tan(theta), math.cos(theta)
    assert p + q * sf * tt + r * cf * tt == pytest.approx(0.2)
    assert q * cf - r * sf == pytest.approx(-0.1)
    assert (q * sf + r * cf) / ct == pytest.approx(0.4)
    assert wrap_angle(3 * math.pi) == pytest.approx(-math.pi)


def test_on_path_feed_forward_equals_curvature_times_speed() -> None:
    c = _circle(2.0)
    params = GuidanceParams(speed_m_s=0.6, lookahead_m=0.5, k_p_att=2.0)
    st = GuidanceState(s_m=1.0)
    pt = c.evaluate(1.0)
    psi = math.atan2(pt.tangent[1], pt.tangent[0])
    out = base_guidance(c, params, st, rotation_zyx(0.0, 0.0, psi), pt.position, 0.0)
    np.testing.assert_allclose(out.error_path_m, 0.0, atol=1e-9)
    assert out.twist_b[5] == pytest.approx(0.6 * 0.5, rel=0.02)  # r = kappa U, eq. (15.5)
    np.testing.assert_allclose(out.twist_b[:3], [0.6, 0.0, 0.0])
    assert out.s_dot_m_s == pytest.approx(0.6)
    assert st.s_dot_m_s == pytest.approx(0.6)
    # The path parameter is propagated with the previous rate on the next call.
    base_guidance(c, params, st, rotation_zyx(0.0, 0.0, psi), pt.position, 0.5)
    assert st.s_m == pytest.approx(1.3)


def test_velocity_modes_and_rate_saturation() -> None:
    line = SplinePath([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    R = rotation_zyx(0.0, 0.0, 0.0)
    p = np.array([2.0, 1.0, 0.0])  # 1 m to starboard
    surge = base_guidance(line, GuidanceParams(lookahead_m=1.0), GuidanceState(2.0), R, p, 0.0)
    assert surge.twist_b[1] == 0.0 and surge.twist_b[5] < 0.0  # turn to port
    assert surge.psi_d_rad == pytest.approx(-math.pi / 4)
    assert abs(surge.twist_b[5]) <= 1.5 + 1e-12
    los = base_guidance(
        line, GuidanceParams(lookahead_m=1.0, velocity_mode="los"), GuidanceState(2.0), R, p, 0.0
    )
    np.testing.assert_allclose(los.twist_b[:3], 0.5 * np.array([1.0, -1.0, 0.0]) / math.sqrt(2))
    slow = base_guidance(
        line, GuidanceParams(lookahead_m=1.0, max_body_rate_rad_s=0.1), GuidanceState(2.0), R, p,
        0.0,
    )
    assert np.linalg.norm(slow.twist_b[3:]) == pytest.approx(0.1)


def test_ilos_integrates_and_is_clamped() -> None:
    line = SplinePath([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0]])
    params = GuidanceParams(law="ilos", ilos_gain=0.5, lookahead_m=0.5, ilos_max_crab_rad=0.5)
    st = GuidanceState(0.0)
    R, p = np.eye(3), np.array([0.0, 0.3, 0.0])
    for _ in range(2000):
        base_guidance(line, params, st, R, p, 0.05)
        p = np.array([st.s_m, 0.3, 0.0])
    lim = 0.5 * math.tan(0.5) / 0.5
    assert st.y_int_m == pytest.approx(lim)  # anti-windup clamp reached, not exceeded
    st_los = GuidanceState(0.0)
    base_guidance(line, GuidanceParams(), st_los, R, p, 0.05)
    base_guidance(line, GuidanceParams(), st_los, R, p, 0.05)
    assert st_los.y_int_m == 0.0


@pytest.mark.parametrize(
    "kwargs",
    [{"law": "pid"}, {"velocity_mode": "drift"}, {"lookahead_m": 0.0}, {"speed_m_s": math.nan},
     {"ilos_gain": -1.0}, {"ilos_max_crab_rad": 2.0}],
)
def test_bad_guidance_parameters(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        GuidanceParams(**kwargs)

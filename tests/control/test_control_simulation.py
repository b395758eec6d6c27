"""Section 15.4 simulation tests in the kinematic closed loop, against the issue's targets.

Targets (accuracy, not timing): hairpin kappa = 0.5 at u = 0.5 m/s: steady-state base
cross-track <= 0.05 m and end-effector error <= 0.10 m; straight line from a 2 m offset with
overshoot < 0.1 m; 0.2 m/s cross current: proportional LOS leaves a steady offset, ILOS brings
it to <= 0.05 m.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest

from usm_autonomy.control.kinematics import eelume_like_geometry
from usm_autonomy.control.law import ControlParams
from usm_autonomy.control.modes import ControlMode
from usm_autonomy.control.scenarios import SimulationResult, run_scenario, with_guidance

G = eelume_like_geometry()


@cache
def _run(case: str, law: str = "los") -> SimulationResult:
    return run_scenario(case, with_guidance(ControlParams(), law=law), G)


def _sane(r: SimulationResult) -> None:
    log = r.log
    assert r.outputs_finite
    assert np.abs(log.qdot_cmd).max() <= G.joint_rate_limit_rad_s + 1e-9
    assert np.all(log.q <= G.q_max + 1e-12) and np.all(log.q >= G.q_min - 1e-12)


def _tips_ss(r: SimulationResult) -> float:
    m = r.metrics
    return max(m.head.ss_distance_max, m.tail.ss_distance_max)


def test_straight_line_converges_from_2_m_without_overshoot() -> None:
    r = _run("line")
    _sane(r)
    m = r.metrics
    assert m.base.cross.max == pytest.approx(2.0, abs=1e-6)  # it did start 2 m off
    assert m.overshoot_m < 0.1
    assert m.base.cross.ss_max < 0.01 and _tips_ss(r) < 0.02
    assert m.full_body_ss_max_m < 0.02  # the whole chain straightens on the line
    assert r.final_mode is ControlMode.DP_FULL_BODY  # reached the end of the 10 m line


@pytest.mark.parametrize(("case", "kappa"), [("hairpin05", 0.5), ("hairpin033", 1.0 / 3.0)])
def test_hairpins_meet_the_accuracy_targets(case: str, kappa: float) -> None:
    r = _run(case)
    _sane(r)
    k_max = r.scenario.path.max_curvature()
    assert kappa <= k_max <= 1.3 * kappa  # a spline hairpin with curvature ripple (fig. 15.11)
    m = r.metrics
    assert m.base.cross.ss_max <= 0.05
    assert m.base.vertical.ss_max <= 0.05
    assert _tips_ss(r) <= 0.10
    assert m.peak_yaw_rate_rad_s == pytest.approx(0.5 * k_max, rel=0.2)
    assert r.final_mode is ControlMode.DP_FULL_BODY


def test_helix_exercises_pitch_and_torsion() -> None:
    r = _run("helix")
    _sane(r)
    path = r.scenario.path
    s, rows = path.sample()
    mid = (s > 0.4 * path.length_m) & (s < 0.8 * path.length_m)
    # Torsion along the helix body: c / (R^2 + c^2) for R = 2.5 m, c = 0.8 m/rad.
    np.testing.assert_allclose(np.abs(rows[mid, 5, 1]), 0.8 / (2.5**2 + 0.8**2), rtol=0.2)
    climb = r.log.p_base[0, 2] - r.log.p_base[-1, 2]
    assert climb > 5.0  # the base climbed with the path (NED z decreased)
    pitch_joints = np.array(G.joint_axes) == "pitch"
    assert np.abs(r.log.q[:, pitch_joints]).max() > 0.02  # vertical bending was needed
    m = r.metrics
    assert m.base.cross.ss_max <= 0.05 and m.base.vertical.ss_max <= 0.05
    assert _tips_ss(r) <= 0.10


def test_cross_current_los_offset_and_ilos_removes_it() -> None:
    los, ilos = _run("current", "los"), _run("current", "ilos")
    _sane(los)
    _sane(ilos)
    # Proportional LOS: a steady offset downstream (current towards +east = starboard).
    assert los.metrics.base.cross.ss_bias > 0.1
    assert los.metrics.base.cross.ss_max - los.metrics.base.cross.ss_mean < 0.01  # steady
    # ILOS: offset driven to zero.
    assert abs(ilos.metrics.base.cross.ss_bias) <= 0.05
    assert ilos.metrics.base.cross.ss_max <= 0.05
    # The base crabs into the current: heading offset ~ asin(0.2 / 0.5).
    assert abs(ilos.metrics.base.yaw.ss_bias) == pytest.approx(math.asin(0.4), abs=0.05)

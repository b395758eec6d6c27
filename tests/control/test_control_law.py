"""ControlLaw: path refusal, input faults, stale odometry, modes and outcomes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from usm_autonomy.control.kinematics import (
    UsmGeometry,
    UsmState,
    eelume_like_geometry,
    integrate_kinematics,
    rotation_zyx,
)
from usm_autonomy.control.law import ControlInputError, ControlLaw, ControlParams
from usm_autonomy.control.modes import ControlMode, HoldReference, Outcome
from usm_autonomy.control.path import PathError, SplinePath
from usm_autonomy.control.scenarios import hairpin

G = eelume_like_geometry()
LINE = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]]


def _law(**kw: float) -> ControlLaw:
    law = ControlLaw(G, ControlParams(**kw))  # type: ignore[arg-type]
    law.set_path(LINE)
    return law


def _zero(out: object) -> bool:
    return bool(np.all(out.twist_b == 0.0) and np.all(out.qdot == 0.0))  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("points", "match"),
    [
        ([[0.0, 0.0, 0.0]], ">= 2 waypoints"),
        ([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], "repeated"),
        ([[0.0, 0.0, 0.0], [math.nan, 1.0, 0.0]], "NaN"),
        ([[0.0, 0.0, 0.0], [0.5, 0.0, 10.0]], "slope"),
    ],
)
def test_bad_paths_are_refused(points: list, match: str) -> None:
    law = ControlLaw(G)
    with pytest.raises(PathError, match=match):
        law.set_path(points)
    assert law.mode is ControlMode.DP_FULL_BODY and law.path is None


def test_curvature_beyond_the_usm_limit_is_refused() -> None:
    # The lead's 10 x 0.6 m, +-0.52 rad chain cannot wrap a 0.5 1/m hairpin (eq. 12.3) ...
    lead = UsmGeometry([0.6] * 10, tuple("yaw" if k % 2 == 0 else "pitch" for k in range(9)),
                       0.52)
    with pytest.raises(PathError, match=r"horizontal \(yaw\) curvature .*\(eq\. 12\.3\)"):
        ControlLaw(lead).set_path(hairpin(0.5))
    ControlLaw(lead).set_path(hairpin(0.25))
    # ... while the 3.5 m test chain can.
    assert ControlLaw(G).set_path(hairpin(0.5)).length_m > 15.0


def test_move_step_outputs_and_diagnostics() -> None:
    law = _law()
    assert law.mode is ControlMode.MOVE_FULL_BODY
    out = law.step(0.0, np.eye(3), np.array([1.0, 0.3, 0.0]), np.zeros(G.n_joints))
    assert out.mode is ControlMode.MOVE_FULL_BODY
    assert out.twist_b.shape == (6,) and out.qdot.shape == (G.n_joints,)
    d = out.diagnostics
    assert d.s_base_m == pytest.approx(1.0, abs=1e-6)
    assert d.base_error_m[1] == pytest.approx(0.3, abs=1e-9)
    assert d.s_head_m == pytest.approx(1.0 + G.head_offset_m, abs=1e-6)
    assert d.s_tail_m == pytest.approx(1.0 - G.tail_offset_m, abs=1e-6)
    assert out.twist_b[5] < 0.0  # turn to port, towards the path


def test_stale_odometry_stops_until_a_new_objective() -> None:
    law = _law(max_odometry_age_s=0.2)
    R, p, q = np.eye(3), np.zeros(3), np.zeros(G.n_joints)
    assert law.step(0.0, R, p, q, pose_t_s=0.0).mode is ControlMode.MOVE_FULL_BODY
    out = law.step(1.0, R, p, q, pose_t_s=0.5)
    assert out.mode is ControlMode.STOPPING and _zero(out)
    assert out.diagnostics.outcome is Outcome.STALE_ODOMETRY
    assert "0.500 s old" in out.diagnostics.reason
    out = law.step(1.01, R, p, q, pose_t_s=1.01)  # fresh again: still stopped
    assert out.mode is ControlMode.STOPPING and _zero(out)
    law.hold()
    out = law.step(1.02, R, p, q, pose_t_s=1.02)
    assert out.mode is ControlMode.DP_FULL_BODY


@pytest.mark.parametrize(
    ("R", "p", "q", "t", "match"),
    [
        (np.eye(3), np.array([math.nan, 0.0, 0.0]), None, 0.1, "non-finite pose"),
        (np.eye(3), np.zeros(3), np.full(9, math.inf), 0.1, "non-finite pose"),
        (2.0 * np.eye(3), np.zeros(3), None, 0.1, "not a rotation"),
        (np.diag([1.0, 1.0, -1.0]), np.zeros(3), None, 0.1, "not a rotation"),
        (np.eye(3), np.zeros(3), None, math.nan, "non-finite time"),
        (np.eye(3), np.zeros(3), None, -1.0, "backwards"),
    ],
)
def test_invalid_input_stops_with_a_reason(R, p, q, t, match) -> None:  # type: ignore[no-untyped-def]
    law = _law()
    law.step(0.0, np.eye(3), np.zeros(3), np.zeros(G.n_joints))
    out = law.step(t, R, p, np.zeros(G.n_joints) if q is None else q)
    assert out.mode is ControlMode.STOPPING and _zero(out)
    assert out.diagnostics.outcome is Outcome.INVALID_INPUT
    assert match in out.diagnostics.reason
    assert np.all(np.isfinite(out.twist_b)) and np.all(np.isfinite(out.qdot))


def test_wrong_shapes_raise() -> None:
    law = _law()
    with pytest.raises(ControlInputError, match="q \\(9,\\)"):
        law.step(0.0, np.eye(3), np.zeros(3), np.zeros(4))
    with pytest.raises(ControlInputError, match="numeric"):
        law.step(0.0, np.eye(3), np.zeros(3), ["a"] * 9)


def test_objective_unattainable_when_the_deviation_persists() -> None:
    law = _law(max_deviation_m=0.3, deviation_grace_s=1.0)
    R, p, q = np.eye(3), np.zeros(3), np.zeros(G.n_joints)
    t = 0.0
    out = law.step(t, R, p, q)
    while out.mode is ControlMode.MOVE_FULL_BODY and t < 10.0:
        t += 0.01
        out = law.step(t, R, p, q)  # the vehicle never moves: the path frame runs away
    assert out.mode is ControlMode.STOPPING and _zero(out)
    assert out.diagnostics.outcome is Outcome.OBJECTIVE_UNATTAINABLE
    assert "base link" in out.diagnostics.reason
    assert "for more than 1.0 s" in out.diagnostics.reason
    # The frame pulls 0.3 m ahead in about a second, then the grace time runs out.
    assert 1.5 < t < 3.0


def test_objective_unattainable_when_the_approach_times_out() -> None:
    law = _law(approach_timeout_s=3.0)
    p = np.array([0.0, 20.0, 0.0])
    t = 0.0
    out = law.step(t, np.eye(3), p, np.zeros(G.n_joints))
    while out.mode is ControlMode.MOVE_FULL_BODY and t < 10.0:
        t += 0.05
        out = law.step(t, np.eye(3), p, np.zeros(G.n_joints))
    assert out.diagnostics.outcome is Outcome.OBJECTIVE_UNATTAINABLE
    assert "after 3 s" in out.diagnostics.reason and t == pytest.approx(3.05, abs=0.06)


def test_path_complete_then_station_keeping() -> None:
    law = ControlLaw(G)
    law.set_path(SplinePath([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]]))
    st = UsmState(np.eye(3), np.zeros(3), np.zeros(G.n_joints))
    for k in range(1000):
        out = law.step(0.01 * k, st.R_wb, st.p_w, st.q)
        if out.mode is not ControlMode.MOVE_FULL_BODY:
            break
        st = integrate_kinematics(G, st, out.twist_b, out.qdot, 0.01)
    assert out.mode is ControlMode.DP_FULL_BODY
    assert out.diagnostics.outcome is Outcome.PATH_COMPLETE
    assert st.p_w[0] == pytest.approx(2.0, abs=0.02)
    held = st.p_w.copy()
    st = UsmState(st.R_wb, st.p_w + np.array([0.2, 0.1, 0.0]), st.q)  # disturbance
    for k in range(2000):
        out = law.step(10.0 + 0.01 * k, st.R_wb, st.p_w, st.q)
        st = integrate_kinematics(G, st, out.twist_b, out.qdot, 0.01)
    np.testing.assert_allclose(st.p_w, held, atol=1e-3)


def test_hold_and_stop_requests() -> None:
    law = _law()
    ref = HoldReference(np.array([1.0, 0.0, 0.0]), 0.0, 0.0, np.zeros(G.n_joints))
    law.hold(ref)
    out = law.step(0.0, np.eye(3), np.zeros(3), np.zeros(G.n_joints))
    assert out.mode is ControlMode.DP_FULL_BODY and out.twist_b[0] > 0.0
    law.stop("operator")
    out = law.step(0.1, np.eye(3), np.zeros(3), np.zeros(G.n_joints))
    assert out.mode is ControlMode.STOPPING and _zero(out)
    assert out.diagnostics.outcome is Outcome.STOP_REQUESTED
    assert out.diagnostics.reason == "operator"
    law.set_path(LINE)
    assert law.mode is ControlMode.MOVE_FULL_BODY and law.outcome is Outcome.NONE


def test_closed_path_never_completes() -> None:
    a = np.linspace(0.0, 2.0 * math.pi, 16, endpoint=False)
    loop = SplinePath(np.c_[3 * np.sin(a), 3 * (1 - np.cos(a)), np.zeros(16)], closed=True)
    law = ControlLaw(G)
    law.set_path(loop)
    st = UsmState(rotation_zyx(0.0, 0.0, 0.0), np.zeros(3), np.zeros(G.n_joints))
    for k in range(4500):  # 45 s at 0.5 m/s: more than one lap of 18.8 m
        out = law.step(0.01 * k, st.R_wb, st.p_w, st.q)
        st = integrate_kinematics(G, st, out.twist_b, out.qdot, 0.01)
    assert out.mode is ControlMode.MOVE_FULL_BODY
    assert out.diagnostics.s_base_m > loop.length_m
    assert abs(out.diagnostics.base_error_m[1]) < 0.01


def test_params_from_mapping() -> None:
    prm = ControlParams.from_mapping(
        {"max_deviation_m": 0.8, "guidance": {"law": "ilos", "lookahead_m": 1.0},
         "clik": {"task_speed_m_s": 1.0}, "station": {"k_position": 0.2}}
    )
    assert prm.max_deviation_m == 0.8 and prm.guidance.law == "ilos"
    assert prm.guidance.lookahead_m == 1.0 and prm.guidance.speed_m_s == 0.5
    assert prm.clik.task_speed_m_s == 1.0 and prm.station.k_position == 0.2
    with pytest.raises(ValueError, match="unknown control parameter 'gain'"):
        ControlParams.from_mapping({"gain": 1.0})
    with pytest.raises(ValueError, match=r"guidance\.lookahead"):
        ControlParams.from_mapping({"guidance": {"lookahead": 1.0}})
    with pytest.raises(ValueError, match="guidance law"):
        ControlParams.from_mapping({"guidance": {"law": "pid"}})


def test_bad_control_parameters() -> None:
    with pytest.raises(ValueError, match="max_odometry_age_s"):
        ControlParams(max_odometry_age_s=0.0)
    with pytest.raises(ValueError, match="slope"):
        ControlParams(max_path_slope_rad=2.0)

"""Control state machine (figure 15.1) and DP full body."""

from __future__ import annotations

import math

import numpy as np
import pytest

from usm_autonomy.control.kinematics import (
    UsmState,
    eelume_like_geometry,
    euler_zyx,
    integrate_kinematics,
    rotation_zyx,
)
from usm_autonomy.control.modes import (
    ControlEvent,
    ControlMode,
    ControlStateMachine,
    HoldReference,
    InvalidTransition,
    Outcome,
    StationKeepingParams,
    station_keeping,
    transition,
)

M, E = ControlMode, ControlEvent


def test_transition_table() -> None:
    assert transition(M.DP_FULL_BODY, E.MOVE) is M.MOVE_FULL_BODY
    assert transition(M.MOVE_FULL_BODY, E.PATH_COMPLETE) is M.DP_FULL_BODY
    assert transition(M.MOVE_FULL_BODY, E.UNATTAINABLE) is M.STOPPING
    assert transition(M.STOPPING, E.MOVE) is M.MOVE_FULL_BODY
    for mode in ControlMode:
        assert transition(mode, E.STOP) is M.STOPPING
    with pytest.raises(InvalidTransition, match="path_complete"):
        transition(M.DP_FULL_BODY, E.PATH_COMPLETE)
    with pytest.raises(InvalidTransition):
        transition(M.STOPPING, E.UNATTAINABLE)


def test_state_machine_records_outcomes() -> None:
    sm = ControlStateMachine()
    assert sm.mode is M.DP_FULL_BODY and sm.outcome is Outcome.NONE
    sm.fire(E.MOVE, "path")
    sm.fire(E.UNATTAINABLE, "head 0.8 m off")
    assert sm.mode is M.STOPPING and sm.outcome is Outcome.OBJECTIVE_UNATTAINABLE
    assert sm.reason == "head 0.8 m off"
    sm.fire(E.HOLD)
    assert sm.mode is M.DP_FULL_BODY and sm.outcome is Outcome.NONE
    sm.fire(E.STOP, "odometry", Outcome.STALE_ODOMETRY)
    assert sm.outcome is Outcome.STALE_ODOMETRY
    assert [h[1] for h in sm.history] == [E.MOVE, E.UNATTAINABLE, E.HOLD, E.STOP]


def test_station_keeping_holds_pose_and_joints() -> None:
    g = eelume_like_geometry()
    ref = HoldReference(np.array([1.0, 2.0, 3.0]), 0.4, -0.1, np.full(g.n_joints, 0.1))
    st = UsmState(rotation_zyx(0.05, 0.1, -0.3), np.array([1.5, 1.6, 3.2]),
                  np.zeros(g.n_joints))
    prm = StationKeepingParams()
    for _ in range(2000):
        twist, qdot = station_keeping(g, prm, ref, st.R_wb, st.p_w, st.q)
        assert np.linalg.norm(twist[:3]) <= prm.max_speed_m_s + 1e-12
        assert np.linalg.norm(twist[3:]) <= prm.max_body_rate_rad_s + 1e-12
        st = integrate_kinematics(g, st, twist, qdot, 0.01)
    np.testing.assert_allclose(st.p_w, ref.p_w, atol=1e-3)
    np.testing.assert_allclose(st.q, ref.q, atol=1e-3)
    _, theta, psi = euler_zyx(st.R_wb)
    assert psi == pytest.approx(0.4, abs=1e-3) and theta == pytest.approx(-0.1, abs=1e-3)


def test_hold_reference_from_pose_and_bad_params() -> None:
    ref = HoldReference.from_pose(rotation_zyx(0.0, 0.2, 1.0), np.zeros(3), np.zeros(2))
    assert ref.psi_rad == pytest.approx(1.0) and ref.theta_rad == pytest.approx(0.2)
    with pytest.raises(ValueError, match="k_position"):
        StationKeepingParams(k_position=0.0)
    with pytest.raises(ValueError):
        StationKeepingParams(max_speed_m_s=math.inf)

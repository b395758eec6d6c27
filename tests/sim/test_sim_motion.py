"""Rig trajectories (table 9.1) and the kinematic USM (eq. (15.28))."""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.config.schema import VehicleFile
from usm_autonomy.sim.imu_model import specific_force
from usm_autonomy.sim.platform import UsmPlatform
from usm_autonomy.sim.scenarios import UsmSection, load_scenario
from usm_autonomy.sim.trajectory import path_length, rig_trajectory
from usm_autonomy.sim.vehicle import KinematicUsm

RATE = 125.0


@pytest.mark.parametrize("name", ["pool_lin1", "pool_rot4", "pool_map2"])
def test_rig_trajectory_matches_table_and_stays_in_the_pool(name: str) -> None:
    scn, _ = load_scenario(name)
    tr = rig_trajectory(scn)
    t = np.arange(0.0, scn.rig.duration_s, 1.0 / RATE)
    m = tr.motion(t)
    assert path_length(m.p_w) == pytest.approx(scn.rig.length_m, rel=0.01)
    m_ = scn.rig.margin_m
    assert m.p_w[:, 0].min() >= m_ - 1e-6 and m.p_w[:, 0].max() <= 6.0 - m_ + 1e-6
    assert m.p_w[:, 1].min() >= m_ - 1e-6 and m.p_w[:, 1].max() <= 3.5 - m_ + 1e-6
    assert np.all(m.p_w[:, 2] < 1.0)  # under water, above the floor
    if name == "pool_rot4":
        assert np.linalg.norm(m.omega_b, axis=1).max() == pytest.approx(2.3, rel=0.05)
    else:
        assert np.linalg.norm(m.omega_b, axis=1).max() < 0.35  # translation only


def test_strapdown_integration_of_true_imu_reproduces_the_trajectory() -> None:
    """Noise-free IMU signals integrated with eqs. (4.1)-(4.2) give back the true path."""
    scn, _ = load_scenario("pool_rot4")
    tr = rig_trajectory(scn)
    dt = 1e-3
    t = np.arange(9.0, 14.0, dt)  # through the fast rotation
    m = tr.motion(t)
    f = specific_force(m.R_wb, m.a_w, 9.81)
    R, v, p = m.R_wb[0].copy(), m.v_w[0].copy(), m.p_w[0].copy()
    g = np.array([0.0, 0.0, 9.81])
    for k in range(len(t) - 1):
        w = 0.5 * (m.omega_b[k] + m.omega_b[k + 1]) * dt
        th = np.linalg.norm(w)
        K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        dR = np.eye(3) + (np.sin(th) / th) * K + ((1 - np.cos(th)) / th**2) * K @ K
        a0 = R @ f[k] + g
        R = R @ dR
        a1 = R @ f[k + 1] + g
        p = p + v * dt + (a0 / 3 + a1 / 6) * dt * dt
        v = v + 0.5 * (a0 + a1) * dt
    assert np.linalg.norm(p - m.p_w[-1]) < 5e-3
    assert np.abs(R - m.R_wb[-1]).max() < 1e-4


def _usm(**kw) -> KinematicUsm:
    sec = UsmSection(start_m=[0.0, 0.0, 10.0], response_s=0.0, **kw)
    return KinematicUsm(VehicleFile(), sec, np.random.default_rng(0))


def test_usm_follows_commanded_twist_and_saturates_joint_rates() -> None:
    usm = _usm()
    n = usm.geometry.n_joints
    usm.command(np.array([0.5, 0, 0, 0, 0, 0]), np.full(n, 5.0), 0.0)
    usm.advance_to(0.2)
    assert usm.state.p_w == pytest.approx([0.1, 0.0, 10.0], abs=1e-9)
    assert np.allclose(usm.state.q, 1.5 * 0.2)  # joint-rate limit 1.5 rad/s
    usm.advance_to(5.0)  # command timed out after 1 s: stopped
    assert usm.state.p_w[0] == pytest.approx(0.5, abs=1e-6)
    assert np.all(usm.state.q <= VehicleFile().joint_limit_rad + 1e-12)


def test_usm_yaw_rate_and_roll_held_zero() -> None:
    usm = _usm()
    usm.command(np.array([0.0, 0, 0, 0.3, 0, 0.2]), np.zeros(usm.geometry.n_joints), 0.0)
    usm.advance_to(0.5)
    R = usm.state.R_wb
    assert np.arctan2(R[1, 0], R[0, 0]) == pytest.approx(0.1, abs=1e-6)
    assert np.arctan2(R[2, 1], R[2, 2]) == pytest.approx(0.0, abs=1e-9)


def test_current_drifts_the_base() -> None:
    from usm_autonomy.sim.scenarios import CurrentSection

    usm = _usm(current=CurrentSection(constant_m_s=[0.0, 0.2, 0.0]))
    usm.advance_to(2.0)
    assert usm.state.p_w[1] == pytest.approx(0.4, abs=1e-9)
    gm = _usm(current=CurrentSection(random_walk_m_s=0.1, time_constant_s=5.0))
    vs = []
    for k in range(1, 400):
        gm.advance_to(k * 0.25)
        vs.append(gm.current.velocity.copy())
    vs = np.array(vs)
    assert 0.04 < vs[:, 0].std() < 0.2 and np.all(vs[:, 2] == 0.0)


def test_bad_commands_are_rejected() -> None:
    usm = _usm()
    with pytest.raises(ValueError, match="6 entries"):
        usm.command(np.zeros(5), np.zeros(usm.geometry.n_joints), 0.0)
    with pytest.raises(ValueError, match="joint rates"):
        usm.command(np.zeros(6), np.zeros(3), 0.0)
    with pytest.raises(ValueError, match="non-finite"):
        usm.command(np.array([np.nan, 0, 0, 0, 0, 0]), np.zeros(usm.geometry.n_joints), 0.0)


def test_usm_platform_motion_is_consistent_with_the_head_link() -> None:
    usm = _usm()
    plat = UsmPlatform(usm, RATE)
    usm.command(np.array([0.4, 0, 0, 0, 0, 0.3]), np.zeros(usm.geometry.n_joints), 0.0)
    t = np.arange(1, 100) / RATE
    m = plat.motion(t)
    # a turning snake: the head moves on a circle of radius v / r around the turn centre
    assert np.abs(m.omega_b[20:, 2]).mean() == pytest.approx(0.3, rel=0.02)
    speed = np.linalg.norm(m.v_w[20:], axis=1)
    assert speed.mean() > 0.4  # the head is ahead of the base: it sweeps faster
    T = plat.link_frames(float(t[-1]))
    assert T.shape == (VehicleFile().link_lengths_m.__len__(), 4, 4)
    assert np.allclose(T[-1][:3, 3], m.p_w[-1])

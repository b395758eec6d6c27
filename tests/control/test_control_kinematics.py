"""USM chain kinematics: D-H forward kinematics, Jacobians, eq. (15.28), eq. (12.3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from usm_autonomy.control.kinematics import (
    GeometryError,
    UsmGeometry,
    UsmState,
    chain_kinematics,
    curvature_limits,
    dh_table,
    dh_transform,
    eelume_like_geometry,
    end_effector_jacobians,
    end_effector_positions,
    euler_zyx,
    integrate_kinematics,
    link_frames,
    rotation_zyx,
)

RNG = np.random.default_rng(7)


@pytest.fixture(scope="module")
def geo() -> UsmGeometry:
    return eelume_like_geometry()


def _pose() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return rotation_zyx(0.0, 0.2, -0.7), np.array([3.0, -1.0, 12.0]), RNG.uniform(-0.4, 0.4, 9)


def test_geometry_defaults_and_validation(geo: UsmGeometry) -> None:
    assert geo.n_links == 10 and geo.n_joints == 9
    assert geo.base_index == 4  # the longest (0.5 m) link
    assert geo.head_offset_m == pytest.approx(0.25 + 5 * 0.33)
    assert geo.tail_offset_m == pytest.approx(0.25 + 4 * 0.33)
    assert geo.head_joints == slice(4, 9) and geo.tail_joints == slice(0, 4)
    with pytest.raises(GeometryError, match="joint axes"):
        UsmGeometry([0.3, 0.3, 0.3], ("yaw",), 0.5)
    with pytest.raises(GeometryError, match="'yaw' or 'pitch'"):
        UsmGeometry([0.3, 0.3], ("roll",), 0.5)
    with pytest.raises(GeometryError, match="positive"):
        UsmGeometry([0.3, -0.3], ("yaw",), 0.5)
    with pytest.raises(GeometryError, match="lower < upper"):
        UsmGeometry([0.3, 0.3], ("yaw",), [[0.2, -0.2]])
    with pytest.raises(GeometryError, match="base link"):
        UsmGeometry([0.3, 0.3], ("yaw",), 0.5, base_link=5)


def test_from_head_first_reverses_order() -> None:
    g = UsmGeometry.from_head_first([0.6, 0.4, 0.2], ["yaw", "pitch"], [0.5, 0.3], base_link=0)
    assert list(g.link_lengths_m) == [0.2, 0.4, 0.6]
    assert g.joint_axes == ("pitch", "yaw")
    assert g.base_index == 2
    assert list(g.q_max) == [0.3, 0.5]


def test_base_frame_and_straight_chain(geo: UsmGeometry) -> None:
    R, p, _ = _pose()
    frames = link_frames(geo, R, p, np.zeros(geo.n_joints))
    assert frames.shape == (geo.n_links, 4, 4)
    np.testing.assert_allclose(frames[geo.base_index, :3, :3], R, atol=1e-12)
    np.testing.assert_allclose(frames[geo.base_index, :3, 3], p, atol=1e-12)
    tail, head = end_effector_positions(geo, R, p, np.zeros(geo.n_joints))
    np.testing.assert_allclose(head, p + geo.head_offset_m * R[:, 0], atol=1e-12)
    np.testing.assert_allclose(tail, p - geo.tail_offset_m * R[:, 0], atol=1e-12)
    for f in frames:
        np.testing.assert_allclose(f[:3, :3], R, atol=1e-12)


def test_joint_sign_conventions() -> None:
    g = UsmGeometry([1.0, 1.0], ("yaw",), 1.0, base_link=0)
    _, head = end_effector_positions(g, np.eye(3), np.zeros(3), [0.3])
    assert head[1] > 0.0  # positive yaw: head to starboard
    g = UsmGeometry([1.0, 1.0], ("pitch",), 1.0, base_link=0)
    _, head = end_effector_positions(g, np.eye(3), np.zeros(3), [0.3])
    assert head[2] < 0.0  # positive pitch: head up (NED z down)


def test_kernel_equals_product_of_eq_2_5(geo: UsmGeometry) -> None:
    R, p, q = _pose()
    ck = chain_kinematics(geo, R, p, q)
    a, alpha = dh_table(geo)
    T = np.eye(4)
    T[0, 3] = geo.link_lengths_m[0]
    T = T @ dh_transform(0.0, 0.0, -0.5 * math.pi if geo.joint_axes[0] == "pitch" else 0.0)
    for k in range(geo.n_joints):
        T = T @ dh_transform(q[k], a[k], alpha[k])
    tail = ck.link_frames_w[0].copy()
    tail[:3, 3] = ck.p_tail_w
    head = tail @ T
    np.testing.assert_allclose(head[:3, 3], ck.p_head_w, atol=1e-12)
    np.testing.assert_allclose(head[:3, :3], ck.link_frames_w[-1, :3, :3], atol=1e-12)
    assert np.all(np.abs(alpha) <= 0.5 * math.pi + 1e-12)


def test_joint_jacobians_match_finite_differences(geo: UsmGeometry) -> None:
    R, p, q = _pose()
    jac = end_effector_jacobians(geo, R, p, q)
    eps = 1e-7
    for k in range(geo.n_joints):
        dq = q.copy()
        dq[k] += eps
        tail, head = end_effector_positions(geo, R, p, dq)
        np.testing.assert_allclose((head - jac.p_head_w) / eps, jac.J_head_q[:, k], atol=1e-5)
        np.testing.assert_allclose((tail - jac.p_tail_w) / eps, jac.J_tail_q[:, k], atol=1e-5)
    assert np.all(jac.J_head_q[:, geo.tail_joints] == 0.0)
    assert np.all(jac.J_tail_q[:, geo.head_joints] == 0.0)


def test_base_jacobians_match_finite_differences(geo: UsmGeometry) -> None:
    R, p, q = _pose()
    jac = end_effector_jacobians(geo, R, p, q)
    twist = np.array([0.3, -0.2, 0.1, 0.05, -0.4, 0.7])
    h = 1e-6
    # Exact rigid-body step of the base (roll included), then difference the tips.
    w = h * twist[3:]
    th = float(np.linalg.norm(w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    R1 = R @ (np.eye(3) + math.sin(th) / th * K + (1.0 - math.cos(th)) / th**2 * K @ K)
    p1 = p + h * R @ twist[:3]
    tail1, head1 = end_effector_positions(geo, R1, p1, q)
    np.testing.assert_allclose((head1 - jac.p_head_w) / h, jac.J_head_base @ twist, atol=1e-5)
    np.testing.assert_allclose((tail1 - jac.p_tail_w) / h, jac.J_tail_base @ twist, atol=1e-5)


def test_integrate_kinematics_eq_15_28(geo: UsmGeometry) -> None:
    st = UsmState(np.eye(3), np.zeros(3), np.zeros(geo.n_joints))
    qdot = np.full(geo.n_joints, 5.0)
    twist = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.5])
    nxt = integrate_kinematics(geo, st, twist, qdot, 0.1, current_ned_m_s=[0.0, 0.2, 0.0])
    np.testing.assert_allclose(nxt.p_w, [0.1, 0.02, 0.0])
    assert euler_zyx(nxt.R_wb)[2] == pytest.approx(0.05)
    np.testing.assert_allclose(nxt.q, 0.15)  # saturated at 1.5 rad/s
    for _ in range(10):
        nxt = integrate_kinematics(geo, nxt, twist, qdot, 0.1)
    np.testing.assert_allclose(nxt.q, geo.q_max)  # clipped at the joint limits


def test_roll_is_held_at_zero(geo: UsmGeometry) -> None:
    st = UsmState(rotation_zyx(0.0, 0.4, 0.0), np.zeros(3), np.zeros(geo.n_joints))
    for _ in range(50):
        st = integrate_kinematics(
            geo, st, np.array([0.0, 0.0, 0.0, 0.3, 0.0, 0.5]), np.zeros(geo.n_joints), 0.05
        )
    phi, theta, psi = euler_zyx(st.R_wb)
    assert phi == pytest.approx(0.0, abs=1e-12)
    assert theta == pytest.approx(0.4, abs=0.05) and psi > 0.5
    np.testing.assert_allclose(st.R_wb.T @ st.R_wb, np.eye(3), atol=1e-12)


def test_integrate_rejects_bad_input(geo: UsmGeometry) -> None:
    st = UsmState(np.eye(3), np.zeros(3), np.zeros(geo.n_joints))
    with pytest.raises(GeometryError, match="finite"):
        integrate_kinematics(geo, st, np.full(6, np.nan), np.zeros(geo.n_joints), 0.01)
    with pytest.raises(GeometryError, match="dt_s"):
        integrate_kinematics(geo, st, np.zeros(6), np.zeros(geo.n_joints), -0.01)
    with pytest.raises(GeometryError, match="R_wb"):
        chain_kinematics(geo, np.eye(3), np.zeros(3), np.zeros(3))


def test_curvature_limit_eq_12_3() -> None:
    # Uniform yaw chain: links of 1 m, limit q; joint turn on the circle = 2 asin(kappa / 2).
    g = UsmGeometry([1.0, 1.0, 1.0], ("yaw", "yaw"), 0.4)
    k_yaw, k_pitch = curvature_limits(g)
    assert k_yaw == pytest.approx(2.0 * math.sin(0.2), rel=1e-9)
    assert k_pitch == 0.0
    # Alternating joints: yaw vertices are two links apart, so the limit drops.
    lead = UsmGeometry([0.6] * 10, tuple("yaw" if k % 2 == 0 else "pitch" for k in range(9)), 0.52)
    k_yaw, k_pitch = curvature_limits(lead)
    assert k_yaw < 0.5 and k_pitch < 0.5
    k_yaw, k_pitch = curvature_limits(eelume_like_geometry())
    assert k_yaw > 0.62 and k_pitch > 0.62

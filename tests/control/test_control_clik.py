"""CLIK (eq. (15.19)): damped pseudo-inverse, limits, saturation, posture, tip tasks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from usm_autonomy.control.clik import (
    ClikParams,
    PostureModel,
    clik_joint_rates,
    conforming_posture,
    damped_least_squares,
    posture_reference,
    tip_task,
)
from usm_autonomy.control.kinematics import (
    UsmGeometry,
    UsmState,
    chain_kinematics,
    eelume_like_geometry,
    integrate_kinematics,
    rotation_zyx,
)
from usm_autonomy.control.law import ControlLaw, ControlParams
from usm_autonomy.control.metrics import path_errors
from usm_autonomy.control.path import SplinePath

P = ClikParams()


def _solve(J: np.ndarray, v: np.ndarray, q: np.ndarray | None = None, **kw: float) -> np.ndarray:
    n = J.shape[1]
    q = np.zeros(n) if q is None else q
    prm = ClikParams(**{"null_space_gain": 0.0, **kw})  # type: ignore[arg-type]
    return damped_least_squares(J, v, q, np.zeros(n), -np.ones(n), np.ones(n), 0.01, prm, 1.5)


def test_exact_pseudo_inverse_away_from_singularities() -> None:
    rng = np.random.default_rng(0)
    J = rng.normal(size=(3, 5))
    v = np.array([0.1, -0.05, 0.08])
    qd = _solve(J, v)
    np.testing.assert_allclose(J @ qd, v, atol=1e-9)
    np.testing.assert_allclose(qd, np.linalg.pinv(J) @ v, atol=1e-9)


def test_damping_at_the_straight_chain_singularity() -> None:
    g = eelume_like_geometry()
    ck = chain_kinematics(g, np.eye(3), np.zeros(3), np.zeros(g.n_joints))
    J = ck.J_head_q[:, g.head_joints]
    assert np.linalg.svd(J, compute_uv=False).min() < 1e-12  # singular along the chain
    qd = _solve(J, np.array([0.5, 0.0, 0.0]))  # along the chain: unreachable
    np.testing.assert_allclose(qd, 0.0, atol=1e-12)
    v = np.array([0.5, 0.1, 0.0])
    qd = _solve(J, v)
    assert np.all(np.isfinite(qd))
    assert (J @ qd)[1] == pytest.approx(0.1, rel=1e-6)  # the reachable part is realised


def test_rate_saturation_preserves_direction() -> None:
    J = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    qd = _solve(J, np.array([3.0, 1.5, 0.0]))
    np.testing.assert_allclose(qd, [1.5, 0.75])


def test_joint_limits_freeze_and_redistribute() -> None:
    J = np.array([[1.0, 1.0], [0.0, 0.0], [0.0, 0.0]])
    q = np.array([0.975, 0.0])
    qd = _solve(J, np.array([1.0, 0.0, 0.0]), q)
    # Joint 0 may only move up to its soft limit (1 - margin) in one period...
    assert q[0] + qd[0] * 0.01 == pytest.approx(1.0 - P.joint_limit_margin_rad)
    assert qd[0] == pytest.approx(0.5)
    # ...and the other joint takes the rest of the task.
    assert qd[1] == pytest.approx(0.5)
    unlimited = _solve(J, np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(unlimited, [0.5, 0.5])  # min-norm split without the limit
    qd = _solve(J, np.array([1.0, 0.0, 0.0]), np.array([0.99, 0.0]))  # already past it
    assert qd[0] == 0.0 and qd[1] == pytest.approx(1.0)


def test_null_space_posture_term_leaves_the_task_unchanged() -> None:
    rng = np.random.default_rng(2)
    J = rng.normal(size=(2, 5))
    v = np.array([0.1, 0.2])
    q = rng.uniform(-0.3, 0.3, 5)
    q_ref = np.zeros(5)
    prm = ClikParams(null_space_gain=2.0)
    qd = damped_least_squares(J, v, q, q_ref, -np.ones(5), np.ones(5), 0.01, prm, 10.0)
    np.testing.assert_allclose(J @ qd, v, atol=1e-9)
    qd0 = damped_least_squares(J, v, q, q_ref, -np.ones(5), np.ones(5), 0.01,
                               ClikParams(null_space_gain=0.0), 10.0)
    assert float((qd - qd0) @ q) < 0.0  # the extra motion reduces |q|


def test_conforming_posture_inscribes_the_chain_in_a_circle() -> None:
    g = eelume_like_geometry()
    model = PostureModel.of(g)
    kappa = 0.5
    q = conforming_posture(model, g, np.full(g.n_joints, kappa), np.zeros(g.n_joints))
    assert np.all(q[np.array(g.joint_axes) == "pitch"] == 0.0)
    # Place the chain so that the tail tip is on a circle of radius 2, then check every yaw
    # vertex and the head tip lies on that circle too.
    ck = chain_kinematics(g, np.eye(3), np.zeros(3), q)
    yaw = np.array(g.joint_axes) == "yaw"
    pts = np.vstack([ck.p_tail_w, ck.joint_positions_w[yaw], ck.p_head_w])
    # Circle through three of the points; the others must be on it.
    a, b, c = pts[0, :2], pts[2, :2], pts[-1, :2]
    ax, ay, bx, by, cx, cy = *a, *b, *c
    d = 2 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
    ux = ((ax**2 + ay**2) * (by - cy) + (bx**2 + by**2) * (cy - ay) + (cx**2 + cy**2) * (ay - by))
    uy = ((ax**2 + ay**2) * (cx - bx) + (bx**2 + by**2) * (ax - cx) + (cx**2 + cy**2) * (bx - ax))
    centre = np.array([ux / d, uy / d])
    radii = np.linalg.norm(pts[:, :2] - centre, axis=1)
    np.testing.assert_allclose(radii, 1.0 / kappa, rtol=1e-9)
    # Vertical curvature bends the pitch joints, upwards (negative kappa_v) = positive pitch.
    q = conforming_posture(model, g, np.zeros(g.n_joints), np.full(g.n_joints, -0.3))
    assert np.all(q[~yaw] > 0.0) and np.all(q[yaw] == 0.0)


def test_posture_reference_follows_the_path() -> None:
    g = eelume_like_geometry()
    line = SplinePath([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    np.testing.assert_allclose(posture_reference(line, PostureModel.of(g), g, 5.0), 0.0)
    a = np.linspace(0.0, 2.0 * math.pi, 24, endpoint=False)
    circ = SplinePath(np.c_[2 * np.sin(a), 2 * (1 - np.cos(a)), np.zeros(24)], closed=True)
    q = posture_reference(circ, PostureModel.of(g), g, 3.0)
    assert np.all(q[np.array(g.joint_axes) == "yaw"] > 0.1)


def test_tip_task_points_at_the_path() -> None:
    line = SplinePath([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    buf = np.zeros((6, 3))
    line.evaluate_into(3.0, buf)
    task = tip_task(buf, 3.0, np.array([3.0, 0.4, 0.0]), P)
    np.testing.assert_allclose(task.error_w, [0.0, -0.4, 0.0])
    np.testing.assert_allclose(task.error_path_m, [0.0, 0.4, 0.0])
    assert task.direction_w[1] < 0.0 and task.direction_w[0] > 0.0
    assert task.basis_rows.shape == (2, 3)
    # Task velocity across the path: u_ee sin(atan(e / Delta)) + lambda e.
    lateral = float(task.basis_rows[0] @ task.velocity_w)
    expect = -(2.0 * 0.4 / math.hypot(0.2, 0.4) + 0.5 * 0.4)
    assert lateral == pytest.approx(expect)
    thesis = tip_task(buf, 3.0, np.array([3.0, 0.4, 0.0]), ClikParams(variant="thesis"))
    assert thesis.basis_rows.shape == (3, 3)


def test_thesis_variant_two_link_usm_converges() -> None:
    """Thesis section 15.4.2: two links, base at the rear, front link is the end-effector."""
    g = UsmGeometry([1.0, 1.0, 0.05], ("yaw", "pitch"), 1.2, base_link=0)
    params = ControlParams(clik=ClikParams(variant="thesis"))
    law = ControlLaw(g, params)
    line = SplinePath([[0.0, 0.0, 0.0], [12.0, 0.0, 0.0]])
    law.set_path(line)
    st = UsmState(rotation_zyx(0.0, 0.0, 0.3), np.array([0.0, 0.8, 0.0]), np.zeros(g.n_joints))
    heads = []
    for k in range(2000):
        out = law.step(0.01 * k, st.R_wb, st.p_w, st.q)
        heads.append(chain_kinematics(g, st.R_wb, st.p_w, st.q).p_head_w)
        st = integrate_kinematics(g, st, out.twist_b, out.qdot, 0.01)
    _, e = path_errors(line, np.array(heads))
    assert abs(e[0, 1]) > 0.5 and np.abs(e[-300:, 1]).max() < 0.01


def test_clik_side_without_joints_stays_still() -> None:
    g = UsmGeometry([0.6, 0.6, 0.6], ("yaw", "pitch"), 0.5, base_link=2)  # base = head link
    ck = chain_kinematics(g, np.eye(3), np.zeros(3), np.array([0.1, 0.0]))
    buf = np.zeros((6, 3))
    SplinePath([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]]).evaluate_into(1.0, buf)
    task = tip_task(buf, 1.0, ck.p_tail_w, P)
    qd = clik_joint_rates(g, ck, np.array([0.1, 0.0]), task, task, 0.01, P)
    assert qd.shape == (2,) and np.all(np.isfinite(qd))
    assert abs(qd[0]) > 0.0  # the tail side (both joints) works on the task


@pytest.mark.parametrize(
    "kwargs",
    [{"variant": "other"}, {"lookahead_m": 0.0}, {"task_gain": -1.0}, {"window_fraction": 1.0}],
)
def test_bad_clik_parameters(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        ClikParams(**kwargs)

"""Collision checks: the fast field check never misses an exact (FCL) collision."""

from __future__ import annotations

import math

import numpy as np
import pytest

from usm_autonomy.config.schema import VehicleFile
from usm_autonomy.planning.ompl_planner import PlanningWorld
from usm_autonomy.planning.smoothing import chain_curvature_limit, usm_curvature_limits
from usm_autonomy.planning.validity import BodyModel, ExactChecker, FieldChecker, axis_frames


def bodies(vehicle: VehicleFile) -> list[BodyModel]:
    return [BodyModel.usm(vehicle), BodyModel.usm(vehicle, "capsule"), BodyModel.rov(1.5, 1.0, 0.8)]


@pytest.mark.parametrize("k", [0, 1, 2])
def test_fast_pose_check_never_misses_an_exact_collision(
    k: int, vehicle: VehicleFile, boxes_world: PlanningWorld
) -> None:
    body = bodies(vehicle)[k]
    field = boxes_world.field
    fast = FieldChecker(field, body)
    exact = ExactChecker.from_field(field, body)
    rng = np.random.default_rng(10 + k)
    c = rng.uniform(field.spec.lo_m, field.spec.hi_m, (4000, 3))
    u = rng.normal(size=(4000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    ok = fast.valid(c, u)
    hit = exact.poses_collide(c, u)
    assert hit.sum() > 300 and ok.sum() > 1000  # both outcomes well represented
    assert not np.any(ok & hit)


def test_fast_motion_check_never_misses_an_exact_collision(
    vehicle: VehicleFile, boxes_world: PlanningWorld
) -> None:
    body = BodyModel.usm(vehicle)
    field = boxes_world.field
    fast = FieldChecker(field, body)
    exact = ExactChecker.from_field(field, body)
    rng = np.random.default_rng(3)
    n_hit = 0
    for _ in range(150):
        a = rng.uniform(field.spec.lo_m + 1, field.spec.hi_m - 1)
        b = a + rng.normal(size=3) * 4.0
        pts = np.stack([a, (a + b) / 2 + rng.normal(size=3), b])
        f = fast.check_motion(pts)
        e = exact.check_path(pts, 0.05)
        if not e.valid:
            n_hit += 1
            assert not f.valid
            assert f.s_m <= e.s_m + 1e-9  # the conservative check reports no later
    assert n_hit > 20


def test_motion_check_reports_time_point_and_last_valid(
    body: BodyModel, boxes_world: PlanningWorld
) -> None:
    ch = boxes_world.checker
    # straight through the first box (x 10..14, y 4..10) at mid depth
    pts = np.array([[3.0, 7.0, 6.0], [20.0, 7.0, 6.0]])
    mc = ch.check_motion(pts)
    assert not mc.valid and 0.0 < mc.t < 1.0
    assert mc.point_m is not None and mc.last_valid_m is not None
    assert 7.0 < mc.point_m[0] < 10.0  # the body centre, radius and half-length before the face
    assert mc.last_valid_m[0] < mc.point_m[0]
    assert ch.valid(mc.last_valid_m[None, :], np.array([[1.0, 0, 0]]))[0]
    ex = boxes_world.exact.check_path(pts)
    assert not ex.valid and ex.s_m >= mc.s_m
    free = ch.check_motion(np.array([[3.0, 1.5, 6.0], [5.0, 1.5, 6.0]]))
    assert free.valid and free.t == 1.0


def test_batched_throughput_shape_and_off_grid(boxes_world: PlanningWorld) -> None:
    ch = boxes_world.checker
    c = np.tile([[2.0, 2.0, 6.0]], (100_000, 1))
    m = ch.margin(c, np.tile([[1.0, 0.0, 0.0]], (100_000, 1)))
    assert m.shape == (100_000,) and np.all(m == m[0])
    assert not ch.valid([[-5.0, 0.0, 0.0], [np.nan, 1.0, 1.0]]).any()
    with pytest.raises(ValueError):
        ch.margin(c[:3], np.zeros((2, 3)))


def test_axis_frames_are_rotations() -> None:
    u = np.array([[1.0, 0, 0], [0, 0, 1.0], [0.3, -0.4, 0.5]])
    for axis, col in (("x", 0), ("z", 2)):
        r = axis_frames(u, axis)  # type: ignore[arg-type]
        assert np.allclose(np.einsum("nij,nkj->nik", r, r), np.eye(3), atol=1e-12)
        assert np.allclose(np.linalg.det(r), 1.0)
        assert np.allclose(r[:, :, col], u / np.linalg.norm(u, axis=1, keepdims=True))


def test_curvature_limits_of_eq_12_3(vehicle: VehicleFile) -> None:
    uniform = VehicleFile(link_lengths_m=[0.6] * 10, base_link=0)
    lim = usm_curvature_limits(uniform)
    # interior yaw joints sit between 1.2 m chords (a straight pitch joint in each)
    expect = 2.0 * math.sin(uniform.joint_limit_rad / 2.0) / 1.2
    assert lim.k_yaw_per_m == pytest.approx(expect, rel=1e-9)
    assert lim.k_pitch_per_m == pytest.approx(expect, rel=1e-9)
    assert lim.min_turning_radius_m == pytest.approx(1 / expect)
    # the configured vehicle: at the limit the most bent yaw joint is exactly at q_max
    cfg = usm_curvature_limits(vehicle)
    pos = np.concatenate([[0.0], np.cumsum(vehicle.link_lengths_m)])
    yaw_j = [pos[i + 1] for i, a in enumerate(vehicle.joint_axes) if a == "yaw"]
    chords = np.diff([0.0, *yaw_j, pos[-1]])

    def worst(k: float) -> float:
        th = 2 * np.arcsin(np.minimum(1.0, 0.5 * k * chords))
        return float(np.max(0.5 * (th[:-1] + th[1:])))

    assert worst(cfg.k_yaw_per_m) == pytest.approx(vehicle.joint_limit_rad, abs=1e-9)
    assert worst(1.01 * cfg.k_yaw_per_m) > vehicle.joint_limit_rad
    # one joint between two equal links: (theta + theta) / 2 <= q_max
    assert chain_curvature_limit([1.0, 1.0], 0.3) == pytest.approx(2 * math.sin(0.15), 1e-9)
    # a front offset uses part of the first joint's range
    assert chain_curvature_limit([1.0, 1.0], 0.3, 0.1) < chain_curvature_limit([1.0, 1.0], 0.3)
    with pytest.raises(ValueError):
        chain_curvature_limit([1.0], 0.3)


def test_body_model_validation(vehicle: VehicleFile) -> None:
    b = BodyModel.usm(vehicle)
    m = vehicle.safety_margin_m
    assert b.radius_m == pytest.approx(vehicle.radius_m + m)
    assert b.length_m == pytest.approx(vehicle.link_lengths_m[0] + 2 * m)
    box = BodyModel.rov(1.5, 1.0, 0.8, 0.2)
    assert box.capsule_radius_m == pytest.approx(0.5 * math.hypot(1.4, 1.2))
    with pytest.raises(ValueError):
        BodyModel("box", 0.0, 1.0, 0.0, 1.0)
    with pytest.raises(ValueError):
        BodyModel("sphere", 1.0, 0.0)  # type: ignore[arg-type]

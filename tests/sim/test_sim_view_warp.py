"""Right view by depth-image-based rendering: warped vs ray-cast, holes, noise, geometry."""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.sim.camera_model import PinholeRadtan
from usm_autonomy.sim.engine import SimEngine
from usm_autonomy.sim.scenarios import ScenarioFile, load_scenario
from usm_autonomy.sim.view_warp import MAX_SPREAD_PX, relative_pose, view_difference, warp_view


def _look_down(p: list[float]) -> np.ndarray:
    """Left camera looking straight down (optical z = world down), x along world y."""
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    T[:3, 3] = p
    return T


@pytest.fixture(scope="module")
def pool() -> SimEngine:
    scn, path = load_scenario("pool_lin1")
    return SimEngine(scn, path)


def _pair(eng: SimEngine, T0: np.ndarray, t_s: float, seed: int = 0):
    """Left frame, ray-cast right frame, warped right frame and its hole mask."""
    assert eng.renderers is not None
    r0, r1 = eng.renderers
    T1 = T0 @ np.linalg.inv(eng.rig.T_b_c0) @ eng.rig.T_b_c1
    left, scene = r0.render_source(T0, t_s, seed=seed)
    full = r1.render(T1, t_s, seed=seed + 1)
    warped, hole = r1.render_warped(T1, t_s, left, scene, r0.rays, T0, seed=seed + 1)
    return left, full, warped, hole


def test_warped_right_view_matches_the_ray_cast_one_in_the_pool(pool: SimEngine) -> None:
    m = pool.platform.motion(np.array([3.0]))
    T_w_b = pool.body_pose(m, 0)
    T0, _ = pool.camera_poses(T_w_b)
    left, full, warped, hole = _pair(pool, T0, 3.0)
    fb = pool.rig.left.fx * pool.rig.baseline_m
    q = view_difference(warped.radiance, full.radiance, warped.depth_m, full.depth_m, fb)
    assert q["radiance_mean_rel"] < 0.015
    assert q["disparity_p99_abs_px"] < 0.05 and q["hit_mismatch_fraction"] < 1e-3
    assert 0.01 < hole.mean() < 0.25  # the border strip the left camera does not see
    assert np.mean(warped.label == full.label) > 0.999
    dn = np.abs(warped.image.astype(int) - full.image.astype(int))
    assert dn.mean() < 1.5
    # the left image does not depend on the right view's mode
    assert np.array_equal(left.image, pool.renderers[0].render(T0, 3.0, seed=0).image)


def test_hole_pixels_are_ray_cast(pool: SimEngine) -> None:
    T0 = _look_down([3.0, 1.75, 0.4])  # the floor 0.6 m below, parallel to the image
    _, full, warped, hole = _pair(pool, T0, 0.0)
    h = hole.astype(bool)
    # disparity f b / z = 60 px: the right-most 59 columns have no left sample
    d_px = pool.rig.left.fx * pool.rig.baseline_m / 0.6
    assert d_px == pytest.approx(60.0)
    assert h[:, -int(d_px) + 1 :].all()
    assert h[:, : -int(d_px) - 2].mean() < 0.05  # inside: only object edges
    # hole pixels carry the ray caster's own result (depth, label, radiance)
    assert np.array_equal(warped.depth_m[h], full.depth_m[h])
    assert np.array_equal(warped.label[h], full.label[h])
    close = np.isclose(warped.radiance[h], full.radiance[h], rtol=2e-3, atol=1e-6)
    assert close.mean() > 0.999
    # warped pixels on the floor sit at the floor's depth
    floor = (~h) & (warped.label == 0)
    assert np.abs(warped.depth_m[floor] - 0.6).max() < 1e-3


def test_noise_is_independent_between_the_cameras(pool: SimEngine) -> None:
    T0 = _look_down([3.0, 1.75, 0.4])
    left_a, _, right_a, _ = _pair(pool, T0, 0.0, seed=0)
    left_b, _, right_b, _ = _pair(pool, T0, 0.0, seed=2)
    n_left = left_a.image.astype(float) - left_b.image.astype(float)
    n_right = right_a.image.astype(float) - right_b.image.astype(float)
    # corresponding floor pixels: u_r = u_l - 60
    floor = (left_a.label == 0)[100:380, 100:500] & (right_a.label == 0)[100:380, 40:440]
    a = n_left[100:380, 100:500][floor].ravel()
    b = n_right[100:380, 40:440][floor].ravel()
    assert a.std() > 0.5 and b.std() == pytest.approx(a.std(), rel=0.2)
    assert abs(np.corrcoef(a, b)[0, 1]) < 0.05


def _plane_view(cam: PinholeRadtan, z: float):
    """A textured fronto-parallel plane at depth z seen by ``cam``: radiance, depth, label,
    rays, and the texture function of the world point."""
    rays = cam.ray_lut(0.0)

    def tex(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        return np.stack([1.0 + 0.5 * np.sin(6.0 * X), 1.0 + 0.5 * np.cos(5.0 * Y),
                         np.full_like(X, 0.7)], axis=-1).astype(np.float32)

    s = z / rays[..., 2]
    depth = np.full(rays.shape[:2], z, np.float32)
    scene = tex(rays[..., 0] * s, rays[..., 1] * s)
    return scene, depth, np.zeros(rays.shape[:2], np.int32), rays, tex


@pytest.mark.parametrize(("yaw_deg", "k1", "rectified"), [(0.0, 0.0, True), (2.0, -0.05, False)])
def test_warp_reprojects_a_plane_through_the_real_geometry(
    yaw_deg: float, k1: float, rectified: bool
) -> None:
    cam = PinholeRadtan(160, 120, 100.0, 100.0, 79.5, 59.5, k1=k1)
    z = 2.0
    scene, depth, label, rays, tex = _plane_view(cam, z)
    T_w_src = np.eye(4)
    T_w_dst = np.eye(4)
    a = np.radians(yaw_deg)  # destination camera turned about its y axis, 0.12 m to the right
    T_w_dst[:3, :3] = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    T_w_dst[0, 3] = 0.12
    R, t = relative_pose(T_w_src, T_w_dst)
    cam_v = np.array([cam.fx, cam.fy, cam.cx, cam.cy, cam.k1, cam.k2, cam.p1, cam.p2])
    H, W = depth.shape
    out_s = np.zeros((H, W, 3), np.float32)
    out_d = np.zeros((H, W), np.float32)
    out_l = np.full((H, W), -1, np.int32)
    hole = np.zeros((H, W), np.uint8)
    n, rect = warp_view(scene, depth, label, rays, R, t, cam_v, MAX_SPREAD_PX, out_s, out_d,
                        out_l, hole)
    assert rect == rectified and n == int(hole.sum()) and 0 < n < 0.2 * H * W
    ok = hole == 0
    # the plane z = 2 of the source frame, seen along the destination's rays
    d_w = rays[..., :3] @ T_w_dst[:3, :3].T  # destination rays in the source (= world) frame
    lam = (z - T_w_dst[2, 3]) / d_w[..., 2]
    X = T_w_dst[0, 3] + lam * d_w[..., 0]
    Y = T_w_dst[1, 3] + lam * d_w[..., 1]
    expect_depth = lam * rays[..., 2]
    assert np.abs(out_d[ok] - expect_depth[ok]).max() < 2e-3
    err = np.abs(out_s - tex(X, Y))[ok]
    assert err.mean() < 5e-3 and err.max() < 0.05
    assert np.all(out_l[ok] == 0)


def test_a_depth_edge_leaves_holes_instead_of_smearing() -> None:
    cam = PinholeRadtan(160, 120, 100.0, 100.0, 79.5, 59.5)
    scene, depth, label, rays, _ = _plane_view(cam, 3.0)
    # a near box (label 7, 1 m away) in the middle of the source view
    depth[40:80, 60:100] = 1.0
    label[40:80, 60:100] = 7
    scene[40:80, 60:100] = 5.0
    depth[90:110, 20:50] = 1.5  # a step of the same surface (same label): 8 px vs 4 px
    R, t = relative_pose(np.eye(4), np.array([[1, 0, 0, 0.12], [0, 1, 0, 0], [0, 0, 1, 0],
                                              [0, 0, 0, 1.0]]))
    cam_v = np.array([cam.fx, cam.fy, cam.cx, cam.cy, 0.0, 0.0, 0.0, 0.0])
    out_s = np.zeros((120, 160, 3), np.float32)
    out_d = np.zeros((120, 160), np.float32)
    out_l = np.zeros((120, 160), np.int32)
    hole = np.zeros((120, 160), np.uint8)
    warp_view(scene, depth, label, rays, R, t, cam_v, MAX_SPREAD_PX, out_s, out_d, out_l, hole)
    # the box moves 12 px left, the background 4 px: 8 px of background behind the box's
    # right edge are newly visible and must be ray-cast, not painted
    rows = slice(45, 75)
    assert np.all(out_l[rows, 50:86] == 7) and np.all(out_d[rows, 50:86] == pytest.approx(1.0))
    assert hole[rows, 89:95].all()
    assert np.all(hole[rows, 100:150] == 0) and np.all(out_l[rows, 100:150] == 0)
    # the same-label step is cut by its disparity jump, not interpolated across
    step = slice(92, 108)
    assert np.all(out_d[step, 14:40] == pytest.approx(1.5)) and hole[step, 42:46].all()
    assert np.all(out_d[step, 47:60] == pytest.approx(3.0))


def test_right_view_mode_is_a_validated_scenario_key() -> None:
    scn = ScenarioFile.model_validate({"camera": {"right_view": "render"}})
    assert scn.camera.right_view == "render"
    assert ScenarioFile().camera.right_view == "warp"
    with pytest.raises(ValueError, match="right_view"):
        ScenarioFile.model_validate({"camera": {"right_view": "mirror"}})


def test_view_difference_rejects_mismatched_shapes() -> None:
    with pytest.raises(ValueError, match="shapes differ"):
        view_difference(np.zeros((4, 4, 3)), np.zeros((4, 5, 3)), np.zeros((4, 4)),
                        np.zeros((4, 5)), 36.0)


def test_encode_signal_clamps_noise_and_saturates() -> None:
    from usm_autonomy.sim.raycast import LUT_STEP, encode_signal

    dn = np.arange(4097) / LUT_STEP
    gamma = 255.0 * np.clip(dn / 255.0, 0.0, 1.0) ** (1.0 / 2.2)
    sigma = np.sqrt(1.5**2 + 0.36 * dn)
    rng = np.random.default_rng(3)
    for x in rng.uniform(-0.3, 1.4, 400):
        n = float(rng.standard_normal())
        s = max(x * 255.0, 0.0)
        s += sigma[min(int(s * LUT_STEP), 4095)] * n
        expect = 0.0 if s <= 0.0 else 255.0 if s >= 255.0 else gamma[int(s * LUT_STEP)]
        assert encode_signal(x, n, sigma, gamma) == expect

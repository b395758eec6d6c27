"""Rendering: ground-truth boxes vs masks, formation model vs range, features, geometry."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from usm_autonomy.config.schema import CameraSection
from usm_autonomy.control.kinematics import rotation_zyx
from usm_autonomy.sim.camera_model import StereoRig
from usm_autonomy.sim.engine import SimEngine
from usm_autonomy.sim.optics import formation, water_optics
from usm_autonomy.sim.render import Renderer
from usm_autonomy.sim.scenarios import ScenarioFile, load_scenario
from usm_autonomy.sim.truth import box_iou, frame_boxes, mask_boxes
from usm_autonomy.sim.world import CLASS_PIPE, build_world

RIG = StereoRig.build(CameraSection(), 1.0, [0.0, 0.0, 0.0], 0.0)


def _pose(p: list[float], yaw: float, pitch: float) -> np.ndarray:
    """T_w_c of the left camera for a body at p with the given yaw/pitch (camera along x)."""
    T = np.eye(4)
    T[:3, :3] = rotation_zyx(0.0, pitch, yaw)
    T[:3, 3] = p
    return T @ RIG.T_b_c0


def _look_down(p: list[float], yaw: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    # optical z down, x along world y rotated by yaw
    T[:3, :3] = np.array([[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 1.0]])
    T[:3, 3] = p
    return T


@pytest.fixture(scope="module")
def pool():
    scn, path = load_scenario("pool_lin1")
    return SimEngine(scn, path)


@pytest.fixture(scope="module")
def field():
    scn, path = load_scenario("pipe_field")
    return SimEngine(scn, path)


def test_pipe_boxes_agree_with_the_rendered_pipe_mask(field: SimEngine) -> None:
    w, r, cam = field.world, field.renderers[0], field.rig.left
    pipe = w.pipes[0]
    ious: list[float] = []
    for k, s in enumerate((0.3, 0.55, 0.8)):
        i = int(s * (len(pipe.dense_ned) - 1))
        p = pipe.dense_ned[i]
        d = pipe.dense_ned[min(i + 1, len(pipe.dense_ned) - 1)] - pipe.dense_ned[max(i - 1, 0)]
        yaw = float(np.arctan2(d[1], d[0]))
        side = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
        eye = p - 2.5 * np.array([np.cos(yaw), np.sin(yaw), 0.0]) + (k - 1) * 0.8 * side
        eye[2] -= 2.0
        T = _pose(eye.tolist(), yaw + 0.3 * (k - 1), -0.6)
        f = r.render(T, 0.0, seed=k)
        boxes, cls, inst = frame_boxes(w, cam, T, f.depth_m, f.label, min_px=200)
        masks = mask_boxes(f.label, min_px=200)
        for b, c, iid in zip(boxes, cls, inst, strict=True):
            if c == CLASS_PIPE:
                ious.append(box_iou(b, masks[int(iid)]))
    assert len(ious) >= 3
    assert min(ious) >= 0.9, ious


def test_hidden_pipe_section_has_no_pipe_pixels(field: SimEngine) -> None:
    w, r = field.world, field.renderers[0]
    pipe = w.pipes[0]
    s0, s1 = pipe.hidden_m[0]
    ax = pipe.dense_ned
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ax[:, :2], axis=0), axis=1))])
    mid = ax[int(np.argmin(np.abs(s - 0.5 * (s0 + s1))))]
    T = _look_down([mid[0], mid[1], mid[2] - 1.5])
    f = r.render(T, 0.0)
    pipe_ids = set(pipe.segment_ids) | set(pipe.junction_ids)
    assert not np.isin(f.label, list(pipe_ids)).any()
    T = _look_down([ax[3, 0], ax[3, 1], ax[3, 2] - 1.5])  # an open section: pipe visible
    assert np.isin(r.render(T, 0.0).label, list(pipe_ids)).sum() > 5000


def test_contrast_falls_with_range_as_the_formation_model_predicts() -> None:
    scn = ScenarioFile.model_validate({
        "world": {
            "kind": "seabed", "extent_x_m": [-20, 20], "extent_y_m": [-20, 20],
            "seabed": {"depth_m": 60.0, "relief_m": 0.0, "ripple_amplitude_m": 0.0,
                       "outcrops": 0, "boulders": 0, "rock_fraction": 0.0,
                       "resolution_m": 0.5},
            "structures": [{"position_m": [0.0, 0.0], "size_m": [4.0, 12.0, 8.0],
                            "biofouling": 0.0, "color": [0.8, 0.8, 0.8]}],
        },
        "water": {"preset": "3C", "surface_irradiance": 1.0},
        "camera": {"vignetting": 0.0},
    })
    w = build_world(scn)
    opt = water_optics(scn.water, scn.lights)
    r = Renderer(w, RIG.left, opt, scn.camera)
    face_depth = float(w.prims[0, 5])
    cam_depth = face_depth
    h, wd = RIG.left.height, RIG.left.width
    patch = (slice(h // 2 - 15, h // 2 + 15), slice(wd // 2 - 15, wd // 2 + 15))
    ranges = np.array([1.0, 2.0, 4.0, 6.0, 9.0])
    obj = []
    for z in ranges:
        T = _pose([-2.0 - z, 0.0, cam_depth], 0.0, 0.0)
        f = r.render(T, 0.0)
        assert np.median(f.depth_m[patch]) == pytest.approx(z, abs=0.01)
        obj.append(np.median(f.radiance[patch].reshape(-1, 3), axis=0))
    obj = np.array(obj)
    veil = opt.b_inf * opt.daylight(cam_depth)
    # J from the nearest view, then the model predicts every other range
    j = (obj[0] - veil * (1 - np.exp(-opt.beta_b)) ) / np.exp(-opt.beta_d)
    pred = formation(j[None, :], ranges, opt, veil)
    assert np.allclose(obj, pred, rtol=0.03)
    bg = formation(np.zeros((1, 3)), np.array([r.max_range_m]), opt, veil)[0]
    contrast = ((obj - bg) / (obj + bg)).mean(axis=1)
    assert np.all(np.diff(contrast) < 0)
    pred_c = ((pred - bg) / (pred + bg)).mean(axis=1)
    assert np.allclose(contrast, pred_c, atol=0.02)


def _orb(img: np.ndarray) -> int:
    grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img
    return len(cv2.ORB_create(nfeatures=1000).detect(grey, None))


def test_orb_finds_500_of_1000_features_in_pool_frames(pool: SimEngine) -> None:
    counts = []
    for t_s in (1.0, 9.0, 25.0, 40.0):
        k = int(round(t_s * pool.rate_hz))
        k -= k % pool.trigger_ratio
        m = pool.platform.motion(np.array([k / pool.rate_hz]))
        res = pool.render_stereo(k // pool.trigger_ratio, k / pool.rate_hz, m, 0)
        counts += [_orb(res.left.image), _orb(res.right.image)]
    assert min(counts) >= 500, counts


def test_dark_dock_has_fewer_features_unless_the_lamps_are_on(pool: SimEngine) -> None:
    scn, path = load_scenario("dora_dock")
    counts = {}
    for on in (False, True):
        s = scn.model_copy(update={"lights": scn.lights.model_copy(update={"on": on})})
        eng = SimEngine(s, path)
        m = eng.platform.motion(np.array([20.0]))
        counts[on] = _orb(eng.render_stereo(0, 20.0, m, 0).left.image)
    k = int(round(9.0 * pool.rate_hz))
    k -= k % pool.trigger_ratio
    m = pool.platform.motion(np.array([k / pool.rate_hz]))
    pool_count = _orb(pool.render_stereo(0, k / pool.rate_hz, m, 0).left.image)
    assert counts[False] < 500 <= pool_count
    assert counts[True] > counts[False] + 200


def test_depth_is_exact_for_the_pool_floor_and_stereo_disparity_is_f_b_over_z(
    pool: SimEngine,
) -> None:
    T0 = _look_down([3.0, 1.75, 0.4])
    f = pool.renderers[0].render(T0, 0.0)
    floor = f.label == 0  # floor and walls (objects carry their own labels)
    # the floor is parallel to the image plane: its z-depth is 0.6 m at every pixel
    assert (np.abs(f.depth_m[floor] - 0.6) < 1e-3).mean() > 0.7
    assert f.depth_m[floor].max() < 0.6 + 1e-3  # walls are nearer, nothing is farther
    assert np.all(f.depth_m[~floor] < 0.6)  # objects stand on the floor
    T1 = T0 @ np.linalg.inv(pool.rig.T_b_c0) @ pool.rig.T_b_c1
    g = pool.renderers[1].render(T1, 0.0)
    left = cv2.cvtColor(f.image, cv2.COLOR_RGB2GRAY)
    right = cv2.cvtColor(g.image, cv2.COLOR_RGB2GRAY)
    expect = pool.rig.left.fx * pool.rig.baseline_m / 0.6
    tpl = left[200:260, 330:390]
    row = right[200:260, :]
    res = cv2.matchTemplate(row, tpl, cv2.TM_CCOEFF_NORMED)
    u_r = int(np.argmax(res[0]))
    assert 330 - u_r == pytest.approx(expect, abs=1.5)


def test_dock_entrance_and_junction_boxes(field: SimEngine) -> None:
    from usm_autonomy.sim.world import CLASS_DOCK_ENTRANCE, CLASS_JUNCTION, P_PORTAL

    w, r, cam = field.world, field.renderers[0], field.rig.left
    portal = w.prims[w.prims[:, 0] == P_PORTAL][0]
    c, n = portal[3:6], portal[6:9]
    eye = c + 3.0 * n
    yaw = float(np.arctan2(-n[1], -n[0]))
    T = _pose(eye.tolist(), yaw, 0.0)
    f = r.render(T, 0.0)
    boxes, cls, inst = frame_boxes(w, cam, T, f.depth_m, f.label)
    masks = mask_boxes(f.label)
    (k,) = np.nonzero(cls == CLASS_DOCK_ENTRANCE)[0]
    assert box_iou(boxes[k], masks[int(inst[k])]) >= 0.9
    # a bend seen from above: its box covers the joint and the adjoining pipe ends
    v = w.pipes[0].vertices_ned[1]
    T = _look_down([v[0], v[1], v[2] - 2.5])
    f = r.render(T, 0.0)
    boxes, cls, _ = frame_boxes(w, cam, T, f.depth_m, f.label)
    jb = boxes[cls == CLASS_JUNCTION]
    assert len(jb) == 1
    uv, _ = cam.project((np.linalg.inv(T) @ np.r_[v, 1.0])[None, :3])
    assert jb[0, 0] < uv[0, 0] < jb[0, 2] and jb[0, 1] < uv[0, 1] < jb[0, 3]
    assert (jb[0, 2] - jb[0, 0]) > 2 * cam.fx * w.pipes[0].radius_m / 2.5


def test_motion_blur_smears_a_fast_rotation() -> None:
    scn, path = load_scenario("pool_rot4")
    sharp = []
    for blur in (False, True):
        s = scn.model_copy(update={"camera": scn.camera.model_copy(update={"motion_blur": blur})})
        eng = SimEngine(s, path)
        k = int(round(11.5 * eng.rate_hz))
        k -= k % eng.trigger_ratio
        m = eng.platform.motion(np.array([k / eng.rate_hz]))
        assert np.linalg.norm(m.omega_b[0]) > 2.0
        img = eng.render_stereo(k // 6, k / eng.rate_hz, m, 0).left.image
        sharp.append(cv2.Laplacian(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), cv2.CV_64F).var())
    assert sharp[1] < 0.92 * sharp[0]


@pytest.mark.parametrize(("preset", "shape"), [("half", (241, 322)), ("quarter", (120, 161))])
def test_lower_resolution_presets(preset: str, shape: tuple[int, int]) -> None:
    scn, path = load_scenario("pool_lin1")
    s = scn.model_copy(update={"camera": scn.camera.model_copy(update={"preset": preset})})
    eng = SimEngine(s, path)
    m = eng.platform.motion(np.array([2.0]))
    res = eng.render_stereo(0, 2.0, m, 0)
    assert res.left.image.shape == (*shape, 3) and res.right.depth_m.shape == shape
    assert eng.rig.left.fx == pytest.approx(300.0 * shape[1] / 644, rel=0.01)


def _orb_inliers(a: np.ndarray, b: np.ndarray) -> int:
    """Homography-RANSAC inliers of ratio-tested ORB matches between two grey images."""
    orb = cv2.ORB_create(nfeatures=1000, fastThreshold=12)
    ka, da = orb.detectAndCompute(a, None)
    kb, db = orb.detectAndCompute(b, None)
    pairs = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(da, db, k=2)
    good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < 0.8 * p[1].distance]
    if len(good) < 8:
        return 0
    pa = np.float32([ka[m.queryIdx].pt for m in good])
    pb = np.float32([kb[m.trainIdx].pt for m in good])
    _, mask = cv2.findHomography(pa, pb, cv2.RANSAC, 3.0)
    return int(mask.sum()) if mask is not None else 0


def test_blurred_caustics_keep_a_revisited_place_recognisable(pool: SimEngine) -> None:
    """The pool's caustics move with time; blurred by the ceiling lights' extent
    (``caustic_blur_m``) they modulate the floor softly, so the same view 60 s later still
    matches, while sun-sharp caustics of the same strength replace most features."""
    assert pool.scn.water.caustic_blur_m > 0.0 and pool.scn.water.caustics > 0.0
    T = _look_down([3.0, 1.7, 0.5])
    sharp_scn = pool.scn.model_copy(
        update={"water": pool.scn.water.model_copy(update={"caustic_blur_m": 0.0})}
    )
    sharp = SimEngine(sharp_scn, pool.path)
    out = {}
    for name, eng in (("blurred", pool), ("sharp", sharp)):
        r = eng.renderers[0]
        tile = r.caustic_tile(10.0)
        assert abs(float(tile.mean()) - 1.0) < 0.02  # blur keeps the mean illumination
        grey = [cv2.cvtColor(r.render(T, t, seed=k).image, cv2.COLOR_RGB2GRAY)
                for k, t in enumerate((10.0, 70.0))]
        out[name] = (float(tile.std()), _orb_inliers(*grey))
    assert out["blurred"][0] < 0.5 * out["sharp"][0]
    assert out["blurred"][1] >= 100 > 3 * out["sharp"][1], out

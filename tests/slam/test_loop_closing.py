"""Loop closing, relocalisation and map merging on a synthetic stereo world."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from usm_autonomy.slam.loop.closer import KeyframeInput, LoopCloser, LoopConfig
from usm_autonomy.slam.loop.keyframe import se3
from usm_autonomy.slam.loop.synthetic import SYNTHETIC_CAMERA as CAM
from usm_autonomy.slam.loop.synthetic import SyntheticWorld, drifted
from usm_autonomy.slam.loop.verification import verify_pnp
from usm_autonomy.slam.loop.vocabulary import Vocabulary
from usm_autonomy.slam.so3 import exp_so3


@pytest.fixture(scope="module")
def world() -> SyntheticWorld:
    return SyntheticWorld(seed=1)


@pytest.fixture(scope="module")
def voc(world: SyntheticWorld) -> Vocabulary:
    return Vocabulary.train([world.desc[i::20] for i in range(20)], k=8, levels=3, seed=0)


def _rmse(a: list[np.ndarray], b: list[np.ndarray]) -> float:
    pa = np.array([T[:3, 3] for T in a])
    pb = np.array([T[:3, 3] for T in b])
    return float(np.sqrt(np.mean(np.sum((pa - pb) ** 2, axis=1))))


def test_pnp_recovers_relative_pose(world: SyntheticWorld) -> None:
    Ta, Tb = world.pose_on_circle(0.0), world.pose_on_circle(0.3)
    fa, _ = world.observe(Ta)
    fb, _ = world.observe(Tb)
    ver = verify_pnp(fb, fa, CAM)
    assert ver is not None and ver.n_inliers > 100
    T_true = np.linalg.inv(Tb) @ Ta
    assert np.linalg.norm(ver.T_qc[:3, 3] - T_true[:3, 3]) < 0.02
    other = SyntheticWorld(seed=99)
    fo, _ = other.observe(Ta)
    assert verify_pnp(fo, fa, CAM) is None


def test_revisiting_the_start_closes_the_loop_and_reduces_error(
    world: SyntheticWorld, voc: Vocabulary
) -> None:
    n = 60
    ang = np.linspace(0.0, 2 * np.pi * 1.12, n)
    T_true = [world.pose_on_circle(a) for a in ang]
    T_odo = drifted(T_true, 0.002, 1.01)
    lc = LoopCloser(CAM, voc, LoopConfig(threaded=False))
    for i in range(n):
        f, idx = world.observe(T_true[i])
        tracks = idx + (10**6 if ang[i] > 1.5 * np.pi else 0)  # new tracks on the second half
        lc.insert(i, i * 10**8, T_odo[i], f, tracks)
    loops = [e for e in lc.events if e.kind == "loop"]
    assert loops, "no loop closed"
    assert any(e.match_id < 10 for e in loops)  # the start was recognised
    assert all(e.n_inliers >= lc.cfg.verify.min_inliers for e in loops)
    T_map = [lc.keyframes[i].T_map for i in range(n)]
    before, after = _rmse(T_odo, T_true), _rmse(T_map, T_true)
    assert after < 0.75 * before
    # the loop edges are in the essential graph
    nodes, edges, Z = lc.essential_graph(0)
    assert len(nodes) == n and Z.shape == (len(edges), 4, 4)
    assert set(lc.loop_Z) <= set(edges)


def test_lost_tracker_relocalises_in_the_map(world: SyntheticWorld, voc: Vocabulary) -> None:
    lc = LoopCloser(CAM, voc, LoopConfig(threaded=False))
    ang = np.linspace(0.0, 1.0, 12)
    for i, a in enumerate(ang):
        f, idx = world.observe(world.pose_on_circle(a))
        lc.insert(i, i, world.pose_on_circle(a), f, idx)
    # after a loss the odometry restarts from a wrong (dead-reckoned) pose
    T_true = world.pose_on_circle(0.5)
    T_wrong = se3(exp_so3(np.array([0.0, 0.0, 0.4])), np.array([5.0, -3.0, 1.0]))
    f, idx = world.observe(T_true)
    ev = lc.insert(100, 100, T_wrong, f, idx + 10**6, new_segment=True)
    assert ev is not None and ev.kind == "relocalised"
    kf = lc.keyframes[100]
    assert kf.map_id == 0
    assert np.linalg.norm(kf.T_map[:3, 3] - T_true[:3, 3]) < 0.03
    # the following keyframes of that segment inherit the correction
    f2, idx2 = world.observe(world.pose_on_circle(0.55))
    T_next = T_wrong @ np.linalg.inv(T_true) @ world.pose_on_circle(0.55)
    lc.insert(101, 101, T_next, f2, idx2 + 10**6)
    assert np.allclose(lc.correct(T_next)[:3, 3], world.pose_on_circle(0.55)[:3, 3], atol=0.03)


def test_new_map_when_not_relocalisable_then_merged(
    world: SyntheticWorld, voc: Vocabulary
) -> None:
    lc = LoopCloser(CAM, voc, LoopConfig(threaded=False))
    for i, a in enumerate(np.linspace(0.0, 0.6, 8)):
        f, idx = world.observe(world.pose_on_circle(a))
        lc.insert(i, i, world.pose_on_circle(a), f, idx)
    # lost, restart far away on unseen ground (the other side of the circle)
    start = np.pi
    T_off = se3(exp_so3(np.array([0.0, 0.0, 1.0])), np.array([1.0, 2.0, 0.0]))
    ang = np.linspace(start, 2 * np.pi + 0.3, 30)
    kinds = []
    for k, a in enumerate(ang):
        T_true = world.pose_on_circle(a)
        f, idx = world.observe(T_true)
        ev = lc.insert(50 + k, 50 + k, T_off @ T_true, f, idx + 10**6, new_segment=(k == 0))
        kinds.append(None if ev is None else ev.kind)
    assert kinds[0] == "new_map"
    assert "merge" in kinds
    assert {kf.map_id for kf in lc.keyframes.values()} == {0}
    last = lc.keyframes[50 + len(ang) - 1]
    assert np.linalg.norm(last.T_map[:3, 3] - world.pose_on_circle(ang[-1])[:3, 3]) < 0.05


def test_threaded_closer_processes_images_off_the_caller() -> None:
    rng = np.random.default_rng(0)
    voc = Vocabulary.train([rng.integers(0, 256, (400, 32), dtype=np.uint8)], k=4, levels=2)
    lc = LoopCloser(CAM, voc, LoopConfig(threaded=True))
    try:
        img = cv2.GaussianBlur(rng.integers(0, 256, (482, 644), dtype=np.uint8), (5, 5), 1.5)
        for i in range(3):
            shifted = np.roll(img, 4 * i, axis=1)
            lc.add_keyframe(
                KeyframeInput(i, i, np.eye(4), shifted, np.roll(shifted, -10, axis=1),
                              np.arange(10) + i)
            )
        assert lc.wait_idle(60.0)
        assert lc.error is None
        assert sorted(lc.keyframes) == [0, 1, 2]
        assert len(lc.keyframes[0].feats) > 100
        assert np.isfinite(lc.keyframes[0].feats.p_c[:, 2]).any()
    finally:
        lc.close()

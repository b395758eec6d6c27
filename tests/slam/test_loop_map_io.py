"""Map save/load round trip, version and camera checks, localisation mode on a loaded map."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from usm_autonomy.slam.loop.closer import LoopCloser, LoopConfig
from usm_autonomy.slam.loop.localiser import MapLocaliser
from usm_autonomy.slam.loop.map_io import MapFormatError, load_map, save_map
from usm_autonomy.slam.loop.synthetic import SYNTHETIC_CAMERA as CAM
from usm_autonomy.slam.loop.synthetic import SyntheticWorld
from usm_autonomy.slam.loop.vocabulary import Vocabulary


@pytest.fixture(scope="module")
def world() -> SyntheticWorld:
    return SyntheticWorld(seed=2)


@pytest.fixture(scope="module")
def voc(world: SyntheticWorld) -> Vocabulary:
    return Vocabulary.train([world.desc[i::10] for i in range(10)], k=6, levels=3, seed=0)


@pytest.fixture(scope="module")
def built(world: SyntheticWorld, voc: Vocabulary) -> LoopCloser:
    lc = LoopCloser(CAM, voc, LoopConfig(threaded=False))
    for i, a in enumerate(np.linspace(0.0, 2 * np.pi, 24, endpoint=False)):
        f, idx = world.observe(world.pose_on_circle(a))
        lc.insert(i, 1000 * i, world.pose_on_circle(a), f, idx)
    return lc


def test_round_trip_is_bit_identical(built: LoopCloser, voc: Vocabulary, tmp_path) -> None:
    p1, p2 = tmp_path / "a.npz", tmp_path / "b.npz"
    save_map(p1, built)
    back = load_map(p1, CAM, voc)
    save_map(p2, back)
    assert p1.read_bytes() == p2.read_bytes()
    assert sorted(back.keyframes) == sorted(built.keyframes)
    for k, kf in built.keyframes.items():
        b = back.keyframes[k]
        assert np.array_equal(b.T_map, kf.T_map) and np.array_equal(b.T_odom, kf.T_odom)
        assert np.array_equal(b.feats.desc, kf.feats.desc)
        assert np.array_equal(b.feats.p_c, kf.feats.p_c, equal_nan=True)
        assert np.array_equal(back.bow[k].weights, built.bow[k].weights)
    assert back.graph.weights == built.graph.weights
    q = built.bow[3]
    assert back.db.query(q, 5) == built.db.query(q, 5)


def test_incompatible_maps_are_refused(built: LoopCloser, voc: Vocabulary, tmp_path) -> None:
    p = tmp_path / "m.npz"
    save_map(p, built)
    other_cam = dataclasses.replace(CAM, fx=310.0)
    with pytest.raises(MapFormatError, match="camera"):
        load_map(p, other_cam, voc)
    with np.load(p) as z:
        arrays = dict(z)
    arrays["format_version"] = np.array(7)
    np.savez(tmp_path / "v7.npz", **arrays)
    with pytest.raises(MapFormatError, match="version 7"):
        load_map(tmp_path / "v7.npz", CAM, voc)
    rng = np.random.default_rng(0)
    voc2 = Vocabulary.train([rng.integers(0, 256, (300, 32), dtype=np.uint8)], k=4, levels=2)
    with pytest.raises(MapFormatError, match="vocabulary"):
        load_map(p, CAM, voc2)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(MapFormatError, match="cannot read"):
        load_map(tmp_path / "junk.npz", CAM, voc)


def test_localisation_mode_on_a_loaded_map(
    built: LoopCloser, world: SyntheticWorld, voc: Vocabulary, tmp_path
) -> None:
    p = tmp_path / "m.npz"
    save_map(p, built)
    slam_map = load_map(p, CAM, voc)
    n_before = len(slam_map.keyframes)
    loc = MapLocaliser(slam_map)
    # a second pass with a different odometry frame (offset) and slightly different poses
    T_off = np.eye(4)
    T_off[:3, 3] = [3.0, -1.0, 0.5]
    errs = []
    for a in np.linspace(0.1, 2.0, 8):
        T_true = world.pose_on_circle(a, radius_m=2.1)
        f_odo = T_off @ T_true
        feats, _ = world.observe(T_true)
        assert loc.pose(f_odo) is not None or not loc.localised
        a_ = _anchor_with_features(loc, f_odo, feats)
        assert a_
        errs.append(np.linalg.norm(loc.pose(f_odo)[:3, 3] - T_true[:3, 3]))
    assert max(errs) < 0.03
    assert len(slam_map.keyframes) == n_before  # the map is not extended


def _anchor_with_features(loc: MapLocaliser, T_odom: np.ndarray, feats) -> bool:  # noqa: ANN001
    """MapLocaliser.anchor extracts ORB from images; here the synthetic features are given."""
    return loc.anchor_features(0, T_odom, feats) is not None

"""Visibility labelling rule, simulator data generator and held-out table (no torch needed)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from usm_autonomy.perception.detector import DetectionSet
from usm_autonomy.perception.training.heldout import (
    _labels,
    duplicates,
    evaluate,
    load_frames,
    subsets,
)
from usm_autonomy.perception.training.simgen import generate_scene, look_at, random_scenario
from usm_autonomy.perception.training.visibility import (
    VisibilityRule,
    contrast_map,
    visible_boxes,
)


def _scene(contrast_left: float, contrast_right: float) -> tuple[np.ndarray, np.ndarray]:
    """A horizontal 'pipe' (instance 1) whose contrast fades from left to right."""
    img = np.full((120, 200, 3), 100, np.uint8)
    label = np.zeros((120, 200), np.int32)
    label[50:60, 20:180] = 1
    ramp = np.linspace(contrast_left, contrast_right, 160)
    img[50:60, 20:180] = np.clip(100 + 255 * ramp, 0, 255).astype(np.uint8)[None, :, None]
    return img, label


def test_contrast_map_measures_object_against_background() -> None:
    img, label = _scene(0.3, 0.3)
    c = contrast_map(img, label > 0)
    assert c[55, 100] == pytest.approx(0.3 * np.sqrt(3), rel=0.1)
    assert c[10, 10] < 0.02
    with pytest.raises(ValueError, match="do not match"):
        contrast_map(img, label[:10] > 0)


def test_visible_box_is_cut_where_the_object_fades() -> None:
    img, label = _scene(0.3, 0.0)
    geo = np.array([[20.0, 50, 179, 59]])
    boxes, cls, kept = visible_boxes(img, label, geo, np.array([0]), np.array([1]), [1], [1],
                                     VisibilityRule(min_contrast=0.1))
    assert kept.tolist() == [True] and cls.tolist() == [0]
    assert boxes[0, 0] == pytest.approx(20, abs=2) and 80 < boxes[0, 2] < 160
    # an invisible object loses its box
    img2, _ = _scene(0.01, 0.01)
    boxes, cls, kept = visible_boxes(img2, label, geo, np.array([0]), np.array([1]), [1], [1])
    assert kept.tolist() == [False] and len(boxes) == 0
    with pytest.raises(ValueError):
        VisibilityRule(min_contrast=0.0)


def test_look_at_is_a_rotation_facing_the_target() -> None:
    T = look_at(np.array([0.0, 0.0, 10.0]), np.array([3.0, 4.0, 12.0]), 0.1)
    R = T[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) == pytest.approx(1)
    d = np.array([3.0, 4.0, 2.0]) / np.linalg.norm([3.0, 4.0, 2.0])
    assert np.allclose(R[:, 2], d)


def test_random_scenarios_validate_and_differ() -> None:
    a, _ = random_scenario(3, "pipes", ["I", "5C"])
    b, _ = random_scenario(4, "pipes", ["I", "5C"])
    assert a.water.preset in ("I", "5C") and a.world.pipes
    assert a.world.pipes[0].waypoints_m != b.world.pipes[0].waypoints_m
    neg, _ = random_scenario(5, "seabed", ["I"])
    assert not neg.world.pipes and not neg.world.docks
    with pytest.raises(KeyError):
        random_scenario(1, "moon", ["I"])


@pytest.mark.slow
def test_generated_scene_feeds_the_heldout_table(tmp_path: Path) -> None:
    scn, path = random_scenario(11, "pipes", ["I"])
    meta = generate_scene(scn, path, tmp_path, 3, 11)
    assert len(meta["frames"]) == 3
    root = tmp_path / scn.name
    assert json.loads((root / "scene.json").read_text())["seed"] == 11
    assert len(list((root / "mav0" / "cam0" / "data").glob("*.png"))) == 3
    for f in meta["frames"]:
        vis = (root / "mav0" / "truth" / "yolo" / f"{f['stem']}.txt").read_text().split("\n")
        raw = (root / "mav0" / "truth" / "yolo_raw" / f"{f['stem']}.txt").read_text()
        assert len([r for r in vis if r]) == f["n_visible"] <= f["n_raw"] == len(
            [r for r in raw.split("\n") if r])
    frames = load_frames(tmp_path)
    assert len(frames) == 3 and set(subsets(frames)["all"]) == {0, 1, 2}
    truth = iter(_labels(f.label_path, (482, 644)) for f in frames)
    rows = evaluate(frames, {"truth": lambda _im: next(truth)})
    all_rows = [r for r in rows if r[1] == "all" and r[4] == "all"]
    if any(f["n_visible"] for f in meta["frames"]):
        assert all_rows and all_rows[0][5] == pytest.approx(1.0)
    empty = {"none": lambda _im: DetectionSet.empty()}
    for r in evaluate(frames, empty):
        if r[4] != "fp/frame":
            assert r[5] == 0.0
    with pytest.raises(FileNotFoundError):
        load_frames(tmp_path / "nothing")


def test_duplicates_counts_overlapping_same_class_pairs() -> None:
    d = DetectionSet(np.array([[0.0, 0, 10, 10], [1, 1, 10, 10], [0, 0, 10, 10], [50, 50, 60, 60]]),
                     np.array([0, 0, 1, 0]), np.ones(4))
    assert duplicates(d) == 1
    assert duplicates(DetectionSet.empty()) == 0


def test_heldout_tags_subsets_from_scene_json(tmp_path: Path) -> None:
    scene = tmp_path / "pipes_1"
    (scene / "mav0" / "truth" / "yolo").mkdir(parents=True)
    meta = {"water": {"green_shift": 0.0, "preset": "7C"},
            "pipes": [{"biofouling": 0.7, "burial": 0.1}],
            "frames": [{"stem": "000000", "n_visible": 1, "max_range_m": 5.0},
                       {"stem": "000001", "n_visible": 0, "max_range_m": None}]}
    (scene / "scene.json").write_text(json.dumps(meta))
    frames = load_frames(tmp_path)
    sub = subsets(frames)
    assert sub["green"] == [0] and sub["fouled"] == [0] and sub["distant"] == [0]
    assert sub["buried"] == [] and sub["negatives"] == [1]

"""HSV (algorithm 2) and edge (algorithm 3) baselines on drawn pipe scenes."""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.perception.boxes import iou_matrix
from usm_autonomy.perception.detector import (
    DetectionSet,
    Detector,
    ImageError,
    to_bgr,
    validate_image,
)
from usm_autonomy.perception.edges import EdgeDetector, EdgeParams, angle_histogram
from usm_autonomy.perception.hsv import HsvDetector, HsvParams, hsv_mask
from usm_autonomy.perception.synthetic import draw_pipe_scene


def _best_iou(dets: DetectionSet, gt: np.ndarray) -> float:
    if len(dets) == 0 or len(gt) == 0:
        return 0.0
    return float(iou_matrix(dets.boxes_px, gt).max())


@pytest.mark.parametrize("det", [HsvDetector(), EdgeDetector()])
def test_detectors_follow_the_protocol(det: Detector) -> None:
    assert isinstance(det, Detector)


@pytest.mark.parametrize(
    "bad, words",
    [
        (np.zeros((0, 10, 3), np.uint8), "empty"),
        (np.zeros((100, 100, 3), np.float32), "dtype"),
        (np.zeros((100, 100), np.uint8), "shape"),
        (np.zeros((100, 100, 4), np.uint8), "shape"),
        (np.zeros((4, 100, 3), np.uint8), "size"),
        ([[1, 2, 3]], "numpy array"),
    ],
)
def test_bad_images_raise_image_error(bad: object, words: str) -> None:
    for det in (HsvDetector(), EdgeDetector()):
        with pytest.raises(ImageError, match=words):
            det.detect(bad)  # type: ignore[arg-type]


def test_validate_expected_size_and_grey_conversion() -> None:
    img = np.zeros((48, 64, 3), np.uint8)
    assert validate_image(img, (48, 64)) is not None
    with pytest.raises(ImageError, match="expected"):
        validate_image(img, (482, 644))
    grey = np.arange(48 * 64, dtype=np.uint8).reshape(48, 64)
    bgr = to_bgr(grey)
    assert bgr.shape == (48, 64, 3) and np.array_equal(bgr[:, :, 2], grey)
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[..., 0] = 255
    assert to_bgr(rgb, rgb=True)[0, 0, 2] == 255
    assert issubclass(ImageError, ValueError)


def test_detection_set_checks_lengths_and_order() -> None:
    with pytest.raises(ValueError, match="differ"):
        DetectionSet(np.zeros((2, 4)), np.zeros(1, np.int64), np.zeros(2))
    with pytest.raises(ValueError, match="x_max"):
        DetectionSet(np.array([[10.0, 0, 5, 5]]), np.zeros(1, np.int64), np.ones(1))
    msg = DetectionSet(np.array([[0.0, 0, 5, 5]]), np.zeros(1, np.int64), np.ones(1)).to_message(
        7, 3, "hsv")
    assert msg.t_ns == 7 and msg.frame_seq == 3 and DetectionSet.from_message(msg).scores[0] == 1


@pytest.mark.parametrize("seed", range(4))
def test_hsv_finds_the_pipe_in_clear_water(seed: int) -> None:
    sc = draw_pipe_scene(np.random.default_rng(seed))
    dets = HsvDetector().detect(sc.image_bgr)
    assert len(dets) == 1
    assert _best_iou(dets, sc.boxes_px) > 0.9
    assert np.all(dets.class_ids == 0) and 0 < dets.scores[0] <= 1


def test_hsv_mask_matches_the_drawn_band() -> None:
    sc = draw_pipe_scene(np.random.default_rng(5), angle_deg=0.0)
    m = hsv_mask(sc.image_bgr, HsvParams()) > 0
    truth = sc.mask > 0
    assert (m & truth).sum() / truth.sum() > 0.95
    assert (m & ~truth).sum() / truth.sum() < 0.05


def test_hsv_area_filter_and_negatives() -> None:
    rng = np.random.default_rng(1)
    sc = draw_pipe_scene(rng, pipe=False)
    assert len(HsvDetector().detect(sc.image_bgr)) == 0
    img = sc.image_bgr.copy()
    img[100:105, 100:105] = draw_pipe_scene(rng, hw=(16, 16), angle_deg=0, width_px=40,
                                           noise_sigma=0).image_bgr[0, 0]
    assert len(HsvDetector().detect(img)) == 0  # 25 px area < 100
    assert len(HsvDetector(HsvParams(min_area_px=10)).detect(img)) == 1


def test_hsv_fails_under_green_shift_as_the_thesis_says() -> None:
    # the colour threshold is tuned to one hue; green light shear moves the pipe out of it
    sc = draw_pipe_scene(np.random.default_rng(2), green_shift=0.8)
    assert _best_iou(HsvDetector().detect(sc.image_bgr), sc.boxes_px) < 0.5


def test_hsv_params_are_validated() -> None:
    with pytest.raises(ValueError, match="ordered"):
        HsvParams(hsv_lower=(30, 0, 0), hsv_upper=(20, 255, 255))
    with pytest.raises(ValueError, match="area"):
        HsvParams(min_area_px=10, max_area_px=5)


def test_angle_histogram_weighted_location() -> None:
    # two horizontal segments of lengths 10 and 30 at v = 0 and v = 40 -> v_avg = 30
    seg = np.array([[0.0, 0, 10, 0], [0.0, 40, 30, 40], [0.0, 0, 0, 50]])
    length, u_avg, v_avg, bins, ang = angle_histogram(seg, 18)
    assert length[0] == pytest.approx(40.0)
    assert v_avg[0] == pytest.approx(30.0)
    assert u_avg[0] == pytest.approx((5 * 10 + 15 * 30) / 40)
    assert bins[2] == 9 and ang[2] == pytest.approx(np.pi / 2)


@pytest.mark.parametrize(
    "kw",
    [{}, {"green_shift": 0.8}, {"turbidity": 0.5}, {"green_shift": 0.8, "turbidity": 0.4}],
)
def test_edges_find_the_pipe_in_all_waters(kw: dict[str, float]) -> None:
    hits = 0
    for seed in range(3):
        sc = draw_pipe_scene(np.random.default_rng(seed), **kw)
        det = EdgeDetector()
        dets = det.detect(sc.image_bgr)
        hits += _best_iou(dets, sc.boxes_px) > 0.7
    assert hits == 3


def test_edges_direction_and_no_pipe() -> None:
    sc = draw_pipe_scene(np.random.default_rng(3), angle_deg=30.0, centre_px=(322, 241))
    det = EdgeDetector()
    det.detect(sc.image_bgr)
    assert det.primary is not None
    assert np.rad2deg(det.primary.angle_rad) == pytest.approx(30.0, abs=3.0)
    assert abs(det.primary.u_px - 322) < 40 and abs(det.primary.v_px - 241) < 40
    neg = draw_pipe_scene(np.random.default_rng(3), pipe=False)
    assert len(EdgeDetector().detect(neg.image_bgr)) == 0


def test_edges_sliding_memory_smooths_the_location() -> None:
    det = EdgeDetector(EdgeParams(memory=4))
    single = []
    for k, u in enumerate([300.0, 340.0, 300.0, 340.0]):
        sc = draw_pipe_scene(np.random.default_rng(k), angle_deg=90.0, centre_px=(u, 241))
        det.detect(sc.image_bgr)
        fresh = EdgeDetector(EdgeParams(memory=1))
        fresh.detect(sc.image_bgr)
        assert det.primary is not None and fresh.primary is not None
        single.append(fresh.primary.u_px)
    assert single[1] - single[0] > 30.0  # each frame alone follows the pipe
    # the memory reports the mean of the four frames, not the last one
    assert det.primary.u_px == pytest.approx(float(np.mean(single)), abs=0.5)
    det.reset()
    assert det.primary is None

"""Pre-processing: area resampling against OpenCV's INTER_AREA, the fused letterbox blob
against the step-by-step letterbox."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from usm_autonomy.perception.boxes import letterbox
from usm_autonomy.perception.onnx_detector import OnnxDetector
from usm_autonomy.perception.preprocess import area_resize, area_taps, letterbox_blob


@pytest.mark.parametrize(("src_hw", "dst_hw", "channels"), [
    ((482, 644), (240, 320), 3),  # the camera frame into the detector's input
    ((241, 322), (240, 320), 3),  # a shrink barely below 1
    ((100, 77), (50, 33), 3),
    ((90, 120), (13, 17), 1),     # shrink factors near 7, mono
])
def test_area_resize_matches_opencv_inter_area(
    src_hw: tuple[int, int], dst_hw: tuple[int, int], channels: int
) -> None:
    rng = np.random.default_rng(7)
    shape = src_hw + ((channels,) if channels > 1 else ())
    img = rng.integers(0, 256, shape, dtype=np.uint8)
    ours = area_resize(img, dst_hw)
    ref = cv2.resize(img, (dst_hw[1], dst_hw[0]), interpolation=cv2.INTER_AREA)
    assert ours.shape == ref.shape and ours.dtype == np.uint8
    diff = np.abs(ours.astype(int) - ref.astype(int))
    assert diff.max() <= 1  # rounding of sums taken in another order, OpenCV's weights
    assert np.mean(diff > 0) < (1e-3 if src_hw == (482, 644) else 0.05)


def test_area_taps_weights_are_overlaps_summing_to_one() -> None:
    idx, w = area_taps(644, 320)
    assert np.allclose(w.sum(axis=1), 1.0, atol=1e-6)
    assert idx.min() >= 0 and idx.max() <= 643
    # output pixel 1 covers [2.0125, 4.025): a sliver of pixel 2, all of 3, a sliver of 4
    s = 644 / 320
    assert idx[1, 0] == 2 and w[1, 0] == pytest.approx((3 - s) / s, rel=1e-5)
    with pytest.raises(ValueError, match="shrinks"):
        area_taps(100, 200)
    with pytest.raises(ValueError, match="too large"):
        area_taps(1000, 10)


def test_letterbox_blob_equals_the_step_by_step_letterbox() -> None:
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (482, 644, 3), dtype=np.uint8)
    fused = letterbox_blob(img, (256, 320))
    assert fused is not None
    blob, scale, pad_x, pad_y = fused
    boxed, lb = letterbox(img, (256, 320))
    ref = cv2.cvtColor(boxed, cv2.COLOR_BGR2RGB).transpose(2, 0, 1)[None].astype(np.float32)
    ref *= np.float32(1.0 / 255.0)
    assert np.array_equal(blob, ref)
    assert (scale, float(pad_x), float(pad_y)) == (lb.scale, lb.pad_x, lb.pad_y)
    # enlarging is not its job: the detector falls back to the usual letterbox
    assert letterbox_blob(img[:100, :100], (256, 320)) is None


def test_detector_preprocess_uses_the_same_values_either_way() -> None:
    det = OnnxDetector()
    rng = np.random.default_rng(5)
    big = rng.integers(0, 256, (482, 644, 3), dtype=np.uint8)
    small = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)  # enlarged: no fused path
    for img in (big, small):
        blob, lb = det.preprocess(img)
        boxed, lb2 = letterbox(img, det.input_hw)
        ref = cv2.cvtColor(boxed, cv2.COLOR_BGR2RGB).transpose(2, 0, 1)[None].astype(np.float32)
        ref *= np.float32(1.0 / 255.0)
        assert blob.shape == (1, 3) + det.input_hw
        assert np.array_equal(blob, ref) and lb == lb2

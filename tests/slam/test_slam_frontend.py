"""Stereo front end on synthetic textured images with known motion and disparity."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from usm_autonomy.slam.frontend import (
    FrontendConfig,
    FrontendError,
    StereoFrontend,
    orb_descriptors,
    select_grid,
    stereo_match_rows,
    triangulate_rectified,
)

H, W = 482, 644


def _canvas(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.zeros((1000, 1400), np.float32)
    for _ in range(8000):
        x, y = rng.integers(0, 1400), rng.integers(0, 1000)
        cv2.circle(img, (int(x), int(y)), int(rng.integers(2, 9)), float(rng.uniform(60, 255)), -1)
    img = cv2.GaussianBlur(img, (0, 0), 1.2) + 30
    return np.clip(img, 0, 255).astype(np.uint8)


def _crop(canvas: np.ndarray, x: float, y: float) -> np.ndarray:
    M = np.array([[1.0, 0.0, -x], [0.0, 1.0, -y]])
    return cv2.warpAffine(canvas, M, (W, H), flags=cv2.INTER_LINEAR)


def test_stereo_match_subpixel_disparity() -> None:
    canvas = _canvas()
    d_true = 17.3
    left = _crop(canvas, 200.0, 150.0)
    right = _crop(canvas, 200.0 + d_true, 150.0)  # right sees the scene shifted left by d
    rng = np.random.default_rng(0)
    uv = np.column_stack([rng.uniform(150, 600, 200), rng.uniform(20, 460, 200)])
    disp, score = stereo_match_rows(left, right, uv)
    ok = np.isfinite(disp)
    assert ok.mean() > 0.5  # many random points sit on flat background and are rejected
    assert np.median(np.abs(disp[ok] - d_true)) < 0.1
    assert np.percentile(np.abs(disp[ok] - d_true), 95) < 0.35
    assert np.all(score[ok] >= 0.8)


def test_klt_tracking_and_stereo_over_frames() -> None:
    canvas = _canvas(1)
    cfg = FrontendConfig(n_features=200)
    fe = StereoFrontend(cfg)
    d_true = 24.0
    shifts = [(0.0, 0.0), (3.4, -2.1), (7.0, -3.9), (10.2, -5.0)]
    first = None
    for k, (sx, sy) in enumerate(shifts):
        left = _crop(canvas, 300 + sx, 200 + sy)
        right = _crop(canvas, 300 + sx + d_true, 200 + sy)
        f = fe.process(k, left, right)
        if first is None:
            first = f
            assert f.n_new == len(f.ids) >= 0.9 * cfg.n_features
            continue
        common, i0, i1 = np.intersect1d(first.ids, f.ids, return_indices=True)
        assert common.size > 0.85 * first.ids.size
        expected = first.uv[i0] - np.array([sx, sy])
        err = np.linalg.norm(f.uv[i1] - expected, axis=1)
        assert np.median(err) < 0.05 and np.percentile(err, 95) < 0.2
        ok = np.isfinite(f.disparity_px)
        assert ok.mean() > 0.8
        assert np.median(np.abs(f.disparity_px[ok] - d_true)) < 0.1
    assert set(f.timing_ms) == {"klt", "detect", "stereo"}


def test_grid_selection_distributes_features() -> None:
    cfg = FrontendConfig(n_features=96, grid_cols=8, grid_rows=6, min_distance_px=10)
    rng = np.random.default_rng(2)
    # candidates heavily concentrated in one corner plus a sparse spread elsewhere
    dense = np.column_stack([rng.uniform(0, 80, 3000), rng.uniform(0, 80, 3000)])
    spread = np.column_stack([rng.uniform(0, W, 2000), rng.uniform(0, H, 2000)])
    xy = np.vstack([dense, spread])
    score = np.r_[np.full(3000, 100.0), rng.uniform(10, 50, 2000)]
    idx = select_grid(xy, score, np.zeros((0, 2)), (H, W), cfg)
    sel = xy[idx]
    assert len(idx) == 96
    cells = {(min(int(p[1] * 6 / H), 5), min(int(p[0] * 8 / W), 7)) for p in sel}
    assert len(cells) >= 44  # nearly every one of the 48 cells used, not just the dense corner
    dmin = min(np.linalg.norm(sel[i] - sel[j]) for i in range(len(sel)) for j in range(i))
    assert dmin > 5.0
    # existing features count against the budget and block their neighbourhood
    idx2 = select_grid(xy, score, sel, (H, W), cfg)
    assert idx2.size == 0


def test_triangulation_and_orb() -> None:
    uv = np.array([[322.0, 241.0], [400.0, 300.0]])
    p = triangulate_rectified(uv, [20.0, 0.0], fx=400.0, cx=322.0, cy=241.0, baseline_m=0.1)
    np.testing.assert_allclose(p[0], [0.0, 0.0, 2.0])
    assert np.all(np.isnan(p[1]))
    img = _crop(_canvas(3), 100, 100)
    idx, desc = orb_descriptors(img, np.array([[5.0, 5.0], [300.0, 200.0], [320.0, 240.0]]))
    assert idx.tolist() == [1, 2] and desc.shape == (2, 32) and desc.dtype == np.uint8
    with pytest.raises(FrontendError):
        triangulate_rectified(uv, [1.0, 1.0], fx=400.0, cx=0, cy=0, baseline_m=0.0)


def test_featureless_and_bad_frames() -> None:
    fe = StereoFrontend()
    black = np.zeros((H, W), np.uint8)
    f = fe.process(0, black, black)
    assert f.ids.size == 0
    f = fe.process(1, black, None)  # dropped right image
    assert f.ids.size == 0
    with pytest.raises(FrontendError, match="uint8"):
        fe.process(2, np.zeros((H, W), np.float32), None)
    with pytest.raises(FrontendError, match="differs"):
        fe.process(3, black, np.zeros((H, W - 1), np.uint8))
    with pytest.raises(FrontendError):
        StereoFrontend(FrontendConfig(fast_init=10, fast_min=20))


def test_rectifier_identity_and_distorted() -> None:
    from usm_autonomy.slam.frontend import StereoRectifier

    K = np.array([[400.0, 0, 322.0], [0, 400.0, 241.0], [0, 0, 1]])
    img = _crop(_canvas(4), 50, 50)
    rect = StereoRectifier(K, np.zeros(4), K, np.zeros(4), np.eye(3), [-0.1, 0, 0], (W, H))
    assert rect.identity and rect.baseline_m == pytest.approx(0.1)
    a, b = rect.rectify(img, img)
    assert a is img and b is img
    rect2 = StereoRectifier(
        K, np.array([-0.2, 0.05, 0, 0]), K, np.array([-0.2, 0.05, 0, 0]),
        np.eye(3), [-0.1, 0, 0], (W, H),
    )  # fmt: skip
    assert not rect2.identity
    a, _ = rect2.rectify(img, img)
    assert a.shape == img.shape and not np.array_equal(a, img)

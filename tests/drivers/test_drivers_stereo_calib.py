"""Stereo calibration on synthetic board images rendered with known intrinsics."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from conftest import RIG, rays, render_views

from usm_autonomy.drivers.calibration.boards import (
    AprilGridSpec,
    BoardError,
    CharucoSpec,
    CheckerboardSpec,
    detect_board,
)
from usm_autonomy.drivers.calibration.stereo_calib import (
    CalibrationError,
    calibrate_camera,
    calibrate_stereo_images,
)


def test_checkerboard_stereo_recovers_intrinsics_and_baseline(
    checkerboard_views: tuple[Any, list[tuple]],
) -> None:
    board, pairs = checkerboard_views
    cal, found = calibrate_stereo_images(pairs, board)
    assert all(fl and fr for fl, fr in found)
    for cam, k in ((cal.left, RIG.k_left), (cal.right, RIG.k_right)):
        assert cam.fx == pytest.approx(k[0, 0], rel=0.01)  # fx within 1 %
        assert cam.fy == pytest.approx(k[1, 1], rel=0.01)
        assert cam.k_matrix[0, 2] == pytest.approx(k[0, 2], abs=3.0)
        assert cam.error_mean_px < 0.3 and cam.error_std_px < 0.3
        assert cam.n_views == len(pairs)
    assert cal.left.dist[0] == pytest.approx(RIG.d_left[0], abs=0.02)
    assert cal.baseline_m == pytest.approx(RIG.baseline_m, rel=0.01)
    assert cal.t_rl_m[0] == pytest.approx(-RIG.baseline_m, rel=0.01)
    np.testing.assert_allclose(cal.r_rl, np.eye(3), atol=5e-3)
    table = cal.table()
    assert "Left camera" in table and "Right camera" in table and "baseline" in table
    assert cal.to_dict()["baseline_m"] == pytest.approx(cal.baseline_m)


@pytest.mark.parametrize(
    "board",
    [AprilGridSpec(5, 4, 0.05, 0.3), CharucoSpec(7, 5, 0.05, 0.035)],
    ids=["aprilgrid", "charuco"],
)
def test_tag_boards_calibrate_one_camera(board: Any) -> None:
    views = [left for left, _ in render_views(board, n=8, seed=5, right=False)]
    dets = [detect_board(v, board) for v in views]
    assert all(d is not None for d in dets)
    cam = calibrate_camera(dets, RIG.size)
    assert cam.fx == pytest.approx(RIG.k_left[0, 0], rel=0.01)
    assert cam.error_mean_px < 0.5


def test_aprilgrid_partial_view_still_counts() -> None:
    from usm_autonomy.drivers.calibration.boards import render_board_view

    board = AprilGridSpec(5, 4, 0.05, 0.3)
    # the right part of the board is outside the image
    pose_t = np.array([0.14, -0.1, 0.5])
    img = render_board_view(board.texture(3000.0), rays("left"), np.eye(3), pose_t, RIG.size)
    det = detect_board(img, board)
    assert det is not None and 0 < det.ids.size < board.n_points
    assert np.isin(det.ids, np.arange(board.n_points)).all()


def test_errors() -> None:
    with pytest.raises(BoardError):
        CheckerboardSpec(1, 5, 0.1)
    with pytest.raises(BoardError):
        CharucoSpec(5, 5, 0.05, 0.06)
    blank = np.full((480, 640), 128, np.uint8)
    with pytest.raises(CalibrationError, match="at least 3"):
        calibrate_stereo_images([(blank, blank)] * 4, CheckerboardSpec(9, 6, 0.04))
    with pytest.raises(CalibrationError, match="same size"):
        calibrate_stereo_images([(blank, blank[:100])], CheckerboardSpec(9, 6, 0.04))

"""Fixtures of the driver tests: the STIM300 test vectors (copied from
shared/reference/stim300_vectors.json, generated independently from the datasheet) and
synthetic calibration-board views rendered with a known stereo camera model."""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

VECTORS_PATH = Path(__file__).parent / "data" / "stim300_vectors.json"


@pytest.fixture(scope="session")
def vectors() -> dict[str, Any]:
    data: dict[str, Any] = json.loads(VECTORS_PATH.read_text(encoding="utf-8"))
    return data


@dataclass(frozen=True)
class StereoRig:
    """Known intrinsics and extrinsic of a synthetic stereo pair, and views of a board."""

    size: tuple[int, int]
    k_left: np.ndarray
    d_left: np.ndarray
    k_right: np.ndarray
    d_right: np.ndarray
    baseline_m: float


RIG = StereoRig(
    size=(640, 480),
    k_left=np.array([[450.0, 0.0, 318.0], [0.0, 452.0, 242.0], [0.0, 0.0, 1.0]]),
    d_left=np.array([-0.12, 0.03, 4e-4, -3e-4]),
    k_right=np.array([[455.0, 0.0, 322.0], [0.0, 455.0, 238.0], [0.0, 0.0, 1.0]]),
    d_right=np.array([-0.10, 0.02, -2e-4, 3e-4]),
    baseline_m=0.12,
)


@functools.lru_cache(maxsize=2)
def rays(camera: str) -> np.ndarray:
    """Pixel rays of the left or right camera (computed once per test session)."""
    from usm_autonomy.drivers.calibration.boards import pixel_rays

    if camera == "left":
        return pixel_rays(RIG.k_left, RIG.d_left, RIG.size, 2)
    return pixel_rays(RIG.k_right, RIG.d_right, RIG.size, 2)


def render_views(board: Any, n: int = 10, seed: int = 3, right: bool = True) -> list[tuple]:
    """(left, right) images of ``board`` at ``n`` random poses 0.55-0.9 m in front of the rig."""
    import cv2

    from usm_autonomy.drivers.calibration.boards import render_board_view

    rng = np.random.default_rng(seed)
    tex = board.texture(px_per_m=3000.0)
    rays_l = rays("left")
    rays_r = rays("right") if right else None
    extent = board.object_points()[:, :2].max(axis=0)
    out = []
    for _ in range(n):
        rvec = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3)])
        r = cv2.Rodrigues(rvec)[0]
        centre = np.array(
            [rng.uniform(-0.1, 0.1), rng.uniform(-0.07, 0.07), rng.uniform(0.55, 0.9)]
        )
        t = centre - r @ np.array([extent[0] / 2, extent[1] / 2, 0.0])
        left = render_board_view(tex, rays_l, r, t, RIG.size)
        # the right camera sits baseline_m along +x of the left one: P_r = P_l - (b, 0, 0)
        rimg = (
            render_board_view(tex, rays_r, r, t - np.array([RIG.baseline_m, 0, 0]), RIG.size)
            if rays_r is not None
            else None
        )
        out.append((left, rimg))
    return out


@pytest.fixture(scope="session")
def checkerboard_views() -> tuple[Any, list[tuple]]:
    from usm_autonomy.drivers.calibration.boards import CheckerboardSpec

    board = CheckerboardSpec(9, 6, 0.04)
    return board, render_views(board, n=10)

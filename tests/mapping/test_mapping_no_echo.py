"""Idealised sonar: beams with no surface sample within the cone are free to the range."""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.mapping.perfect_perception import beam_directions, no_echo_points


def _seabed(depth_below_m: float, spacing_m: float = 0.2, half_m: float = 8.0) -> np.ndarray:
    g = np.arange(-half_m, half_m + 1e-9, spacing_m)
    x, y = np.meshgrid(g, g)
    return np.column_stack([x.ravel(), y.ravel(), np.full(x.size, depth_below_m)])


def test_beams_are_unit_and_cover_the_sphere() -> None:
    b = beam_directions(500)
    assert np.allclose(np.linalg.norm(b, axis=1), 1.0)
    assert abs(b.mean(axis=0)).max() < 0.01


def test_beams_into_the_seabed_echo_and_the_water_above_is_free() -> None:
    origin = np.zeros(3)
    seabed = _seabed(2.0)  # NED: 2 m below the sensor
    hits = seabed[np.linalg.norm(seabed, axis=1) <= 7.0]
    beams = beam_directions(2000)
    pts = no_echo_points(hits, origin, 7.0, beams, 0.2)
    d = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    assert np.allclose(np.linalg.norm(pts, axis=1), 7.35)
    # every beam that meets the seabed within range (down, elevation below asin(2/7)) echoes
    meets = beams[:, 2] > 2.0 / 7.0 + 0.05
    free_dirs = {tuple(v) for v in np.round(d, 9)}
    assert not any(tuple(v) in free_dirs for v in np.round(beams[meets], 9))
    # every beam pointing up (away from the seabed) is free
    up = beams[beams[:, 2] < 0.0]
    assert len(pts) >= len(up)
    assert all(tuple(v) in free_dirs for v in np.round(up, 9))


def test_no_hits_at_all_means_every_beam_is_free() -> None:
    beams = beam_directions(100)
    pts = no_echo_points(np.zeros((0, 3)), [1.0, 2.0, 3.0], 5.0, beams, 0.2)
    assert pts.shape == (100, 3)


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="range_m"):
        no_echo_points(np.zeros((0, 3)), np.zeros(3), 0.0, beam_directions(10), 0.2)
    with pytest.raises(ValueError, match="beam"):
        beam_directions(0)

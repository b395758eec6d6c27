"""Occupancy map: ray-cast insertion, labels, clamping, queries, and agreement with OctoMap."""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.mapping import synthetic
from usm_autonomy.mapping.occupancy import (
    LABEL_FREE,
    LABEL_OCCUPIED,
    LABEL_UNKNOWN,
    GridSpec,
    LogOddsParams,
    MapError,
    OccupancyMap,
)


def small_map(max_range_m: float = 7.0) -> OccupancyMap:
    return OccupancyMap(GridSpec.from_bounds([-10, -10, -5], [10, 10, 5], 0.5), None, max_range_m)


def test_single_ray_marks_free_cells_and_the_hit() -> None:
    m = small_map()
    res = m.insert_cloud([[4.1, 0.1, 0.1]], [0.1, 0.1, 0.1])
    xs = np.arange(0.25, 4.0, 0.5)
    along = np.column_stack([xs, np.full_like(xs, 0.1), np.full_like(xs, 0.1)])
    assert np.all(m.labels(along) == LABEL_FREE)
    assert m.labels([[4.1, 0.1, 0.1]])[0] == LABEL_OCCUPIED
    assert m.labels([[5.0, 0.1, 0.1], [0.1, 3.0, 0.1]]).tolist() == [LABEL_UNKNOWN] * 2
    assert res.n_hit_updates == 1 and res.n_free_updates == 8
    assert res.changed_flat.size == 9


def test_rays_beyond_max_range_only_mark_free_space() -> None:
    m = small_map(max_range_m=3.0)
    m.insert_cloud([[9.0, 0.1, 0.1]], [0.1, 0.1, 0.1])
    assert m.labels([[2.6, 0.1, 0.1]])[0] == LABEL_FREE
    assert m.labels([[3.4, 0.1, 0.1]])[0] == LABEL_UNKNOWN
    assert m.counts()["occupied"] == 0


def test_hits_win_over_misses_and_values_are_clamped() -> None:
    m = small_map()
    sensor = np.array([0.1, 0.1, 0.1])
    # the second ray passes through the first ray's end cell: that cell stays a hit
    for _ in range(30):
        m.insert_cloud([[2.1, 0.1, 0.1], [4.1, 0.1, 0.1]], sensor)
    p = m.params
    assert m.labels([[2.1, 0.1, 0.1]])[0] == LABEL_OCCUPIED
    assert np.nanmax(m.logodds) == pytest.approx(p.l_max, rel=1e-6)
    assert m.logodds[~np.isnan(m.logodds)].min() == pytest.approx(p.l_min, rel=1e-6)
    # a cell seen occupied once and then free many times turns free
    m2 = small_map()
    m2.insert_cloud([[2.1, 0.1, 0.1]], sensor)
    for _ in range(5):
        m2.insert_cloud([[4.1, 0.1, 0.1]], sensor)
    assert m2.labels([[2.1, 0.1, 0.1]])[0] == LABEL_FREE


def test_bad_input_is_rejected_or_skipped() -> None:
    m = small_map()
    with pytest.raises(MapError, match="sensor_m must be finite"):
        m.insert_cloud([[1.0, 1.0, 1.0]], [np.nan, 0, 0])
    with pytest.raises(MapError, match=r"shape \(N, 3\)"):
        m.insert_cloud(np.zeros((4, 2)), [0, 0, 0])
    res = m.insert_cloud([[np.nan, 1.0, 1.0], [2.1, 0.1, 0.1]], [0.1, 0.1, 0.1])
    assert res.n_hit_updates == 1
    assert m.insert_cloud(np.empty((0, 3)), [0, 0, 0]).changed_flat.size == 0
    with pytest.raises(MapError):
        GridSpec.from_bounds([0, 0, 0], [0, 1, 1], 0.5)
    with pytest.raises(MapError):
        LogOddsParams(p_hit=0.4)


def test_sensor_outside_the_grid_is_clipped() -> None:
    m = small_map()
    m.insert_cloud([[0.1, 0.1, 0.1]], [-14.0, 0.1, 0.1], max_range_m=-1.0)
    assert m.labels([[-9.9, 0.1, 0.1], [-3.0, 0.1, 0.1]]).tolist() == [LABEL_FREE] * 2
    assert m.labels([[0.1, 0.1, 0.1]])[0] == LABEL_OCCUPIED


def test_frontier_and_region_queries() -> None:
    m = small_map()
    m.insert_cloud([[4.1, 0.1, 0.1]], [0.1, 0.1, 0.1])
    f = m.frontier_cells()
    assert f.shape[0] == 8  # every free cell on the ray borders unknown space
    assert np.all(m.labels(f) == LABEL_FREE)
    assert m.frontier_cells([2.0, -1, -1], [10, 1, 1]).shape[0] == 4
    c, lab = m.region([0.0, 0.0, 0.0], [4.5, 0.5, 0.5])
    assert c.shape == (9, 3) and (lab == LABEL_OCCUPIED).sum() == 1


def test_agrees_with_pyoctomap_on_the_same_cloud() -> None:
    pyoctomap = pytest.importorskip("pyoctomap")
    spec = GridSpec.from_bounds([-16, -16, -16], [16, 16, 16], 0.5)
    m = OccupancyMap(spec)
    sensor = np.array([0.1, 0.2, 0.3])
    rays = synthetic.random_rays(sensor, 3000, 9.0, 1.0, seed=3)  # some beyond 7 m
    m.insert_cloud(rays, sensor)
    tree = pyoctomap.OcTree(0.5)
    tree.insertPointCloud(rays - spec.origin, sensor - spec.origin, max_range=7.0)
    centres = spec.centre_of(np.argwhere(np.ones(spec.shape, bool)))
    centres = centres[np.linalg.norm(centres - sensor, axis=1) < 9.5]
    ours = m.labels(centres)
    theirs = np.asarray(tree.getLabels(centres - spec.origin))
    assert np.array_equal(ours, theirs)
    assert (ours == LABEL_OCCUPIED).sum() > 100 and (ours == LABEL_FREE).sum() > 100

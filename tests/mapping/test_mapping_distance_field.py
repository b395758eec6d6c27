"""Distance field: incremental updates equal a rebuild; the clearance bound is a true bound."""

from __future__ import annotations

import numpy as np

from usm_autonomy.mapping.distance_field import DistanceField
from usm_autonomy.mapping.occupancy import GridSpec, OccupancyMap


def test_incremental_update_equals_full_rebuild() -> None:
    rng = np.random.default_rng(4)
    spec = GridSpec.from_bounds([0, 0, 0], [30, 20, 10], 0.5)
    occ = OccupancyMap(spec)
    field = DistanceField.from_map(occ, d_max_m=3.0)
    for k in range(6):
        sensor = rng.uniform([3, 3, 2], [27, 17, 8])
        pts = sensor + rng.normal(size=(300, 3)) * 3.0
        res = occ.insert_cloud(pts, sensor)
        field.update(occ, res.changed_flat)
        if k == 3:  # cells turning free again must raise distances too
            res = occ.set_occupied(pts[:50], occupied=False)
            field.update(occ, res.changed_flat)
        ref = DistanceField.from_map(occ, d_max_m=3.0)
        assert np.array_equal(field.dist_m, ref.dist_m)
    mask = occ.occupied_mask()
    f2 = DistanceField(spec, 3.0)
    f2.update_from_mask(mask, np.flatnonzero(mask))
    assert np.array_equal(f2.dist_m, field.dist_m)


def test_clearance_lower_bound_never_exceeds_the_true_distance() -> None:
    rng = np.random.default_rng(5)
    spec = GridSpec.from_bounds([0, 0, 0], [10, 10, 10], 0.5)
    occ = OccupancyMap(spec)
    occ.set_occupied(rng.uniform(0, 10, (60, 3)))
    field = DistanceField.from_map(occ, d_max_m=20.0)
    q = rng.uniform(0, 10, (3000, 3))
    lb = field.clearance(q)
    centres = occ.occupied_centres()
    h = 0.25
    gap = np.maximum(np.abs(q[:, None, :] - centres[None]) - h, 0.0)
    true = np.linalg.norm(gap, axis=2).min(axis=1)
    assert np.all(lb <= true + 1e-6)
    assert np.mean(true - lb) < 0.6  # and it is not uselessly loose
    assert np.all(field.clearance([[-1.0, 0, 0], [np.nan, 1, 1]]) == -1.0)

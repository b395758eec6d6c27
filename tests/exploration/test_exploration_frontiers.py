"""Incremental frontiers, clustering, Weiszfeld medians and goal candidates."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from usm_autonomy.exploration.frontiers import (
    FrontierParams,
    FrontierTracker,
    geometric_median,
)
from usm_autonomy.exploration.geofence import Geofence, GeofenceError
from usm_autonomy.mapping.occupancy import GridSpec, OccupancyMap


def _map() -> OccupancyMap:
    return OccupancyMap(GridSpec.from_bounds([-8, -8, 0], [8, 8, 6], 0.5), max_range_m=4.0)


def _reference(occ: OccupancyMap, gf: Geofence) -> np.ndarray:
    """Frontier mask straight from the definition, with unknown neighbours inside the box."""
    lo, hi = gf.index_box(occ.spec)
    box = np.zeros(occ.spec.shape, dtype=bool)
    box[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = True
    unk = occ.unknown_mask() & box
    near = np.zeros_like(unk)
    for ax in range(3):
        near |= np.roll(unk, 1, ax) & _valid(unk.shape, ax, 1)
        near |= np.roll(unk, -1, ax) & _valid(unk.shape, ax, -1)
    return occ.free_mask() & box & near


def _valid(shape: tuple[int, ...], ax: int, shift: int) -> np.ndarray:
    m = np.ones(shape, dtype=bool)
    sl = [slice(None)] * 3
    sl[ax] = slice(0, 1) if shift == 1 else slice(shape[ax] - 1, shape[ax])
    m[tuple(sl)] = False
    return m


def _scan(rng: np.random.Generator, centre: np.ndarray, n: int = 300) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return centre + d * rng.uniform(1.0, 5.0, size=(n, 1))


def test_incremental_update_matches_full_evaluation() -> None:
    occ = _map()
    rng = np.random.default_rng(3)
    whole = Geofence.of(occ.spec.lo_m, occ.spec.hi_m)
    inner = Geofence((-5.0, -5.0, 1.0), (5.0, 4.0, 5.0))
    t_whole = FrontierTracker(occ, whole)
    t_inner = FrontierTracker(occ, inner)
    assert t_whole.count() == 0
    for k in range(6):
        sensor = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), 3.0])
        res = occ.insert_cloud(_scan(rng, sensor), sensor)
        t_whole.update(res.changed_flat)
        t_inner.update(res.changed_flat)
        # whole-map geofence: the mapping module's own frontier definition
        assert np.array_equal(t_whole.frontier.astype(bool), occ.frontier_mask()), k
        assert np.array_equal(t_inner.frontier.astype(bool), _reference(occ, inner)), k
        assert np.array_equal(t_inner.cells(), np.flatnonzero(t_inner.frontier))
    assert t_inner.count() > 0
    assert np.all(inner.contains(occ.spec.centre_of(occ.spec.flat_to_index(t_inner.cells()))))


def test_reset_and_bad_geofences() -> None:
    occ = _map()
    with pytest.raises(GeofenceError, match="no volume"):
        Geofence((0, 0, 1), (1, 1, 1))
    with pytest.raises(GeofenceError, match="inverted"):
        Geofence((0, 2, 0), (1, 1, 1))
    with pytest.raises(GeofenceError, match="outside the map"):
        FrontierTracker(occ, Geofence((0, 0, 0), (20, 1, 1)))
    with pytest.raises(GeofenceError, match="finite"):
        Geofence((0, 0, float("nan")), (1, 1, 1))
    tr = FrontierTracker(occ, Geofence((-2, -2, 1), (2, 2, 4)))
    with pytest.raises(ValueError, match="outside the map"):
        tr.update([occ.spec.n_cells])


def test_geometric_median_matches_numerical_optimum() -> None:
    rng = np.random.default_rng(5)
    pts = np.vstack([rng.normal(size=(40, 3)), [[30.0, 30.0, 30.0]]])  # one outlier
    med, it = geometric_median(pts, tol_m=1e-9)
    assert it > 0

    def cost(y: np.ndarray) -> float:
        return float(np.linalg.norm(pts - y, axis=1).sum())

    ref = minimize(cost, pts.mean(axis=0), method="Nelder-Mead",
                   options={"xatol": 1e-8, "fatol": 1e-10, "maxiter": 20000}).x
    assert cost(med) <= cost(ref) + 1e-6
    assert np.linalg.norm(med) < np.linalg.norm(pts.mean(axis=0))  # robust to the outlier


def test_vardi_zhang_step_when_the_iterate_is_a_data_point() -> None:
    # the centroid is the data point at the origin: bare Weiszfeld divides by zero there
    star = np.array([[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 2, 0], [0, -2, 0]], float)
    med, it = geometric_median(star)
    assert np.all(np.isfinite(med)) and np.allclose(med, 0.0) and it >= 1
    # a point of multiplicity 2 that is the median although the centroid is elsewhere
    pts = np.array([[0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    med, it = geometric_median(pts, tol_m=1e-12, max_iter=10000)
    assert np.allclose(med, 0.0, atol=1e-6)
    with pytest.raises(ValueError, match="empty"):
        geometric_median(np.zeros((0, 3)))


def _slab_map() -> tuple[OccupancyMap, Geofence]:
    """Known free box with unknown all around and an occupied wall on one side."""
    occ = OccupancyMap(GridSpec.from_bounds([0, 0, 0], [20, 10, 4], 0.5))
    free = occ.spec.slices_of_box([2, 2, 1], [8, 8, 3])
    occ.logodds[free] = np.float32(occ.params.l_min)
    return occ, Geofence((0.0, 0.0, 0.0), (20.0, 10.0, 4.0))


def test_candidates_clusters_ig_and_obstacle_drop() -> None:
    occ, gf = _slab_map()
    prm = FrontierParams(chunk_m=0.0, min_cluster_cells=3)
    tr = FrontierTracker(occ, gf, prm)
    cand = tr.candidates()
    assert cand.n_clusters == 1 and cand.size == 1  # one closed frontier surface
    assert tr.is_frontier(cand.p_m[0])
    assert 0.0 < cand.info_gain[0] < 1.0
    # split into sensor-sized chunks: several candidates, all frontier cells
    tr2 = FrontierTracker(occ, gf, FrontierParams(chunk_m=2.0, min_cluster_cells=3))
    c2 = tr2.candidates()
    assert c2.size > 4
    assert all(tr2.is_frontier(p) for p in c2.p_m)
    # an obstacle right next to the whole frontier: every candidate too close is dropped
    occ.logodds[:, :, :] = np.where(
        np.isnan(occ.logodds), np.float32(occ.params.l_max), occ.logodds
    )
    occ.logodds[occ.spec.slices_of_box([8.25, 2, 1], [9.25, 8, 3])] = np.nan
    tr3 = FrontierTracker(occ, gf, FrontierParams(chunk_m=0.0, min_cluster_cells=1))
    assert tr3.count() > 0
    assert tr3.candidates().size == 0


def test_blocked_goal_and_recheck() -> None:
    occ, gf = _slab_map()
    tr = FrontierTracker(occ, gf, FrontierParams(chunk_m=0.0, min_cluster_cells=3,
                                                 safe_tries=1))
    p = tr.candidates().p_m[0]
    tr.block(p)
    assert tr.candidates().size == 0  # the only candidate member is near the blocked goal
    tr2 = FrontierTracker(occ, gf, FrontierParams(chunk_m=0.0, min_cluster_cells=3))
    goal = tr2.candidates().p_m[0]
    assert tr2.is_frontier(goal)
    res = occ.insert_cloud(goal + np.array([[3.0, 0, 0], [0, 3.0, 0], [0, -3.0, 0],
                                            [-3.0, 0, 0], [0, 0, 1.0], [0, 0, -1.0]]), goal)
    tr2.update(res.changed_flat)
    assert not tr2.is_frontier(goal)  # the repetitive re-check drops it

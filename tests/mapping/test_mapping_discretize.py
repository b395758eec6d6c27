"""Discretized scan insertion (OctoMap's ``discretize``) and the plane-crossing ray traversal."""

from __future__ import annotations

import math

import numpy as np
import pytest

from usm_autonomy.mapping import synthetic
from usm_autonomy.mapping.occupancy import LABEL_FREE, LABEL_OCCUPIED, GridSpec, OccupancyMap


def _map(max_range_m: float = 7.0) -> OccupancyMap:
    return OccupancyMap(GridSpec.from_bounds([-16, -16, -16], [16, 16, 16], 0.5), None, max_range_m)


def _walk(s: np.ndarray, e: np.ndarray) -> set[tuple[int, int, int]]:
    """Reference Amanatides-Woo walk in grid units: the cells from s's cell up to, without,
    e's cell."""
    i = [math.floor(v) for v in s]
    j = [math.floor(v) for v in e]
    d = e - s
    step = [1 if v > 0 else -1 for v in d]
    t_max = [((i[a] + (step[a] > 0)) - s[a]) / d[a] if d[a] != 0 else math.inf for a in range(3)]
    t_delta = [abs(1.0 / d[a]) if d[a] != 0 else math.inf for a in range(3)]
    out = set()
    for _ in range(sum(abs(j[a] - i[a]) for a in range(3))):
        out.add(tuple(i))
        a = int(np.argmin(t_max))
        t_max[a] += t_delta[a]
        i[a] += step[a]
    return out


def test_traversal_matches_a_reference_voxel_walk() -> None:
    m = _map()
    sensor = np.array([0.13, -0.21, 0.37])
    rng = np.random.default_rng(5)
    origin = m.spec.origin
    for _ in range(60):
        m.clear()
        u = rng.normal(size=3)
        end = sensor + u / np.linalg.norm(u) * rng.uniform(0.3, 6.9)  # within the 7 m range
        m.insert_cloud(end[None], sensor)
        free = {tuple(v) for v in np.argwhere(m.label_grid() == LABEL_FREE)}
        want = _walk((sensor - origin) / 0.5, (end - origin) / 0.5)
        want.discard(tuple(int(v) for v in m.spec.index_of(end)[0]))
        assert free == want


def test_batched_rays_match_the_reference_walk_cell_for_cell() -> None:
    """A whole cloud at once (the blocked, vectorised path): short rays that cross zero, one
    or a few cell boundaries, rays cut at the range and rays leaving the grid; the free cells
    must be the union of the reference walks, the occupied ones the end cells in range."""
    m = OccupancyMap(GridSpec.from_bounds([-4, -4, -4], [4, 4, 4], 0.5), None, 3.0)
    sensor = np.array([0.13, -0.21, 0.37])
    rng = np.random.default_rng(11)
    u = rng.normal(size=(700, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    ends = sensor + u * rng.uniform(0.05, 6.0, size=(700, 1))  # many cut, some leave the grid
    m.insert_cloud(ends, sensor)
    origin = m.spec.origin
    s = (sensor - origin) / 0.5
    hits: set[tuple[int, int, int]] = set()
    free_want: set[tuple[int, int, int]] = set()
    n = np.array(m.spec.shape)
    for e in ends:
        d = e - sensor
        r = float(np.linalg.norm(d))
        cut = r > 3.0
        e_cut = sensor + d * (3.0 / r) if cut else e
        g = (e_cut - origin) / 0.5
        # clip the segment to the grid box (the walk ends at the last cell inside)
        t1 = 1.0
        for a in range(3):
            if g[a] != s[a]:
                for bound in (0.0, float(n[a])):
                    t = (bound - s[a]) / (g[a] - s[a])
                    if 0.0 < t < t1:
                        t1 = t
        leaves = t1 < 1.0
        g_in = s + (g - s) * t1
        cells = _walk(s, g_in)
        j = tuple(min(max(math.floor(v), 0), int(n[a]) - 1) for a, v in enumerate(g_in))
        if leaves:
            cells.add(j)
        elif not cut:
            hits.add(j)
        free_want |= cells
    free_want -= hits
    got_free = {tuple(v) for v in np.argwhere(m.label_grid() == LABEL_FREE)}
    got_occ = {tuple(v) for v in np.argwhere(m.label_grid() == LABEL_OCCUPIED)}
    assert got_occ == hits
    assert got_free == free_want


def test_discretized_insertion_casts_one_ray_per_end_cell_to_its_centre() -> None:
    m = _map()
    sensor = np.array([0.1, 0.2, 0.3])
    rays = synthetic.random_rays(sensor, 4000, 6.0, 1.0, seed=8)
    res = m.insert_cloud(rays, sensor, discretize=True)
    idx = np.unique(m.spec.index_of(rays), axis=0)
    assert res.n_rays_cast == idx.shape[0] < rays.shape[0]
    ref = _map()
    ref_res = ref.insert_cloud(m.spec.centre_of(idx), sensor)
    assert np.array_equal(m.label_grid(), ref.label_grid())
    assert ref_res.n_rays_cast == idx.shape[0]
    assert res.n_hit_updates == idx.shape[0]
    # the exact insertion of the same cloud marks the same hits, free space differs slightly
    exact = _map()
    exact.insert_cloud(rays, sensor)
    assert np.array_equal(exact.occupied_mask(), m.occupied_mask())
    # the map-wide default applies when the call does not say
    d = OccupancyMap(m.spec, None, 7.0, discretize=True)
    assert d.insert_cloud(rays, sensor).n_rays_cast == idx.shape[0]
    assert d.copy().discretize


def test_discretized_insertion_agrees_with_pyoctomap_discretized() -> None:
    pyoctomap = pytest.importorskip("pyoctomap")
    m = _map()
    sensor = np.array([0.1, 0.2, 0.3])
    rays = synthetic.random_rays(sensor, 3000, 9.0, 1.0, seed=3)  # some beyond 7 m
    m.insert_cloud(rays, sensor, discretize=True)
    tree = pyoctomap.OcTree(0.5)
    o = m.spec.origin
    tree.insertPointCloud(rays - o, sensor - o, max_range=7.0, discretize=True)
    centres = m.spec.centre_of(np.argwhere(np.ones(m.spec.shape, bool)))
    centres = centres[np.linalg.norm(centres - sensor, axis=1) < 9.5]
    ours = m.labels(centres)
    theirs = np.asarray(tree.getLabels(centres - o))
    # the same hits; free space differs in ~0.2 % of the cells (near-tie crossings of rays to
    # cell centres, OctoMap computing in float32)
    assert np.array_equal(ours == LABEL_OCCUPIED, theirs == LABEL_OCCUPIED)
    assert np.mean(ours == theirs) > 0.995

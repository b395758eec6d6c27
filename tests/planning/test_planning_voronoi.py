"""Voronoi planner: pruning tests against the LP of eq. (14.4), Yen's k shortest paths."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from usm_autonomy.planning import voronoi as vo


def cluster_cloud(seed: int = 3, n: int = 12) -> np.ndarray:
    rng = np.random.default_rng(seed)
    cl = [c + rng.normal(scale=0.35, size=(60, 3))
          for c in rng.uniform([2, 2, 0.8], [13, 8, 3.2], (n, 3))]
    return np.concatenate(cl)


def test_vectorised_in_hull_test_matches_the_lp() -> None:
    pts = cluster_cloud()
    hulls = vo.hulls_of(pts, vo.cluster_dbscan(pts, 0.6, 5))
    assert len(hulls) >= 4
    q = np.random.default_rng(1).uniform([0, 0, 0], [15, 10, 4], (80, 3))
    q = np.vstack([q, np.concatenate([h.points[:5].mean(axis=0, keepdims=True) for h in hulls])])
    fast = vo.in_hulls(q, hulls)
    lp = np.array([any(vo.in_hull_lp(x, h.points) for h in hulls) for x in q])
    assert np.array_equal(fast, lp)
    assert fast.sum() >= len(hulls)


def test_segments_crossing_hulls() -> None:
    cube = np.array(list(itertools.product([0.0, 1.0], repeat=3)))
    hulls = vo.hulls_of(cube, np.zeros(8, np.int64))
    p0 = np.array([[-1.0, 0.5, 0.5], [-1.0, 2.0, 0.5], [0.2, 0.2, 0.2], [-1, -1, -1.0]])
    p1 = np.array([[2.0, 0.5, 0.5], [2.0, 2.0, 0.5], [0.4, 0.4, 0.4], [-0.5, -0.5, -0.5]])
    assert vo.segments_cross_hulls(p0, p1, hulls).tolist() == [True, False, True, False]


def test_yen_finds_the_k_shortest_loop_free_paths() -> None:
    rng = np.random.default_rng(0)
    n = 9
    adj: list[list[tuple[int, float]]] = [[] for _ in range(n)]
    for i, j in itertools.combinations(range(n), 2):
        if rng.random() < 0.45:
            w = float(rng.uniform(1, 5))
            adj[i].append((j, w))
            adj[j].append((i, w))
    # brute force over all simple paths 0 -> n-1
    def simple_paths(u: int, seen: list[int]) -> list[list[int]]:
        if u == n - 1:
            return [seen]
        return [p for v, _ in adj[u] if v not in seen for p in simple_paths(v, [*seen, v])]

    def cost(p: list[int]) -> float:
        return sum(min(w for v, w in adj[a] if v == b) for a, b in zip(p, p[1:], strict=False))

    ref = sorted(cost(p) for p in simple_paths(0, [0]))
    got = vo.yen_k_shortest(adj, 0, n - 1, 5)
    assert [round(c, 9) for c, _ in got] == [round(c, 9) for c in ref[:5]]
    assert all(len(set(p)) == len(p) for _, p in got)
    d, p = vo.dijkstra(adj, 0, n - 1)
    assert d == pytest.approx(ref[0]) and p == got[0][1]
    assert vo.dijkstra([[], []], 0, 1) == (math.inf, [])


@pytest.mark.parametrize("method", ["dbscan", "region"])
def test_plan_voronoi_avoids_the_hulls(method: str) -> None:
    pts = cluster_cloud(5)
    plan = vo.plan_voronoi(pts, [0, 0, 0], [15, 10, 4], [0.3, 0.3, 2.0], [14.7, 9.7, 2.0],
                           k=3, method=method, eps_m=0.6, min_points=5, seabed_band_m=None)
    assert len(plan.paths) == 3
    assert [c for c, _ in plan.paths] == sorted(c for c, _ in plan.paths)
    p = plan.chosen
    assert not vo.segments_cross_hulls(p[:-1], p[1:], plan.graph.hulls).any()
    assert not vo.in_hulls(plan.graph.vertices, plan.graph.hulls).any()
    assert plan.graph.prune_s < 5.0 and plan.n_clusters >= 3


def test_virtual_depth_generators_and_seabed_split() -> None:
    pts = cluster_cloud(7, 6)
    bed = np.stack(np.meshgrid(np.arange(0, 15, 0.5), np.arange(0, 10, 0.5), indexing="ij"),
                   axis=-1).reshape(-1, 2)
    bed = np.column_stack([bed, np.full(bed.shape[0], 3.9)])
    obstacles, seabed, top = vo.split_seabed(np.vstack([pts, bed]), 1.0, 0.3)
    assert seabed.shape[0] >= bed.shape[0] and top == pytest.approx(3.9)
    hulls = vo.hulls_of(obstacles, vo.cluster_dbscan(obstacles, 0.6, 5))
    g = vo.build_voronoi(hulls, [0, 0, 0], [15, 10, 3.6], depth_levels_m=[1.0, 2.5])
    assert g.vertices.shape[0] > 0 and np.all(g.vertices[:, 2] <= 3.6 + 1e-9)
    with pytest.raises(vo.VoronoiError, match="no obstacle hulls"):
        vo.build_voronoi([], [0, 0, 0], [1, 1, 1])
    with pytest.raises(vo.VoronoiError, match="no occupied points"):
        vo.plan_voronoi(np.empty((0, 3)), [0, 0, 0], [1, 1, 1], [0.1] * 3, [0.9] * 3)

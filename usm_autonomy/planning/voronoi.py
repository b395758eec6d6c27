"""Voronoi planner for known maps (section 14.1): clusters -> convex hulls -> generalized
Voronoi diagram -> pruning -> Dijkstra / Yen k-shortest paths.

1. Clustering of the map's occupied points (section 14.1.1): DBSCAN (Open3D) or region growing
   on surface normals (eq. 14.2: a neighbour joins the region when the angle between normals is
   below ``theta_th``; seeds in order of increasing surface variation).
2. Convex hull of every cluster (Qhull via SciPy, section 14.1.2).
3. Voronoi diagram (Qhull's qvoronoi) of the hull vertices, optionally with virtual generator
   points on depth levels (figure 14.14) and points on the region's border (as in [123]).
4. Pruning (section 14.1.3): vertices inside a hull, edges crossing a hull, unbounded edges and
   vertices outside the region are removed. The in-hull test is one vectorised half-space
   product against ``ConvexHull.equations`` (inside iff A x + b <= 0 for every facet); the LP of
   eq. (14.4) (is q a convex combination of the hull points?) is kept as ``in_hull_lp`` for
   reference; edges are tested by clipping the segment against each hull's half-spaces.
5. The graph (edge weight = Euclidean length) is searched with Dijkstra; Yen's algorithm gives
   the k shortest loop-free paths, so an inaccessible best path can fall back on the next.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, QhullError, Voronoi, cKDTree

__all__ = [
    "cluster_dbscan",
    "cluster_region_growing",
    "Hull",
    "hulls_of",
    "VoronoiGraph",
    "build_voronoi",
    "in_hulls",
    "segments_cross_hulls",
    "in_hull_lp",
    "dijkstra",
    "yen_k_shortest",
    "VoronoiError",
    "VoronoiPlan",
    "plan_voronoi",
    "split_seabed",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


class VoronoiError(ValueError):
    """Bad input to the Voronoi planner (no obstacles, start/goal not connectable)."""


def cluster_dbscan(points: npt.ArrayLike, eps_m: float = 1.0, min_points: int = 8) -> IntArray:
    """DBSCAN labels (N,) of the points; -1 = noise (Open3D's implementation)."""
    import open3d as o3d

    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if p.shape[0] == 0:
        return np.empty(0, np.int64)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    return np.asarray(pc.cluster_dbscan(eps=eps_m, min_points=min_points), dtype=np.int64)


def _normals(p: FloatArray, tree: cKDTree, k: int) -> tuple[FloatArray, FloatArray]:
    """Least-squares plane normals (eq. 14.3) and surface variation of each point."""
    k = min(k, p.shape[0])
    _, nb = tree.query(p, k=k)
    nb = nb.reshape(p.shape[0], -1)
    q = p[nb] - p[nb].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", q, q) / k
    w, v = np.linalg.eigh(cov)
    normals = v[:, :, 0]
    variation = w[:, 0] / np.maximum(w.sum(axis=1), 1e-12)
    return normals, variation


def cluster_region_growing(
    points: npt.ArrayLike,
    radius_m: float = 1.0,
    theta_th_rad: float = math.radians(20.0),
    curvature_th: float = 0.05,
    k_normals: int = 12,
    min_points: int = 8,
) -> IntArray:
    """Region growing on surface smoothness (eq. 14.2); -1 for points in too-small regions.

    A region grows from the flattest unassigned seed; a neighbour within ``radius_m`` joins when
    its normal is within ``theta_th_rad`` of the current point's, and becomes a further seed when
    its surface variation is below ``curvature_th``.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = p.shape[0]
    labels = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return labels
    tree = cKDTree(p)
    normals, variation = _normals(p, tree, k_normals)
    neighbours = tree.query_ball_point(p, r=radius_m)
    cos_th = math.cos(theta_th_rad)
    order = np.argsort(variation)
    region = 0
    for s in order:
        if labels[s] >= 0:
            continue
        labels[s] = region
        members = [s]
        seeds = [s]
        while seeds:
            c = seeds.pop()
            for j in neighbours[c]:
                if labels[j] >= 0:
                    continue
                if abs(float(normals[c] @ normals[j])) >= cos_th:
                    labels[j] = region
                    members.append(j)
                    if variation[j] < curvature_th:
                        seeds.append(j)
        if len(members) < min_points:
            labels[np.asarray(members)] = -2  # too small: noise, never a seed again
        else:
            region += 1
    labels[labels == -2] = -1
    return labels


@dataclass(frozen=True)
class Hull:
    """A convex hull: its vertices (V, 3) and facet half-spaces (F, 4): A x + b <= 0 inside."""

    vertices: FloatArray
    equations: FloatArray
    points: FloatArray


def hulls_of(points: npt.ArrayLike, labels: npt.ArrayLike, min_points: int = 4) -> list[Hull]:
    """Convex hull of every cluster (degenerate, e.g. flat, clusters are joggled: 'QJ')."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    lab = np.asarray(labels)
    out = []
    for c in np.unique(lab[lab >= 0]):
        q = p[lab == c]
        if q.shape[0] < min_points:
            continue
        try:
            h = ConvexHull(q)
        except QhullError:
            try:
                h = ConvexHull(q, qhull_options="QJ")
            except QhullError:
                continue
        out.append(Hull(q[h.vertices].copy(), h.equations.copy(), q))
    return out


def in_hulls(x: npt.ArrayLike, hulls: list[Hull], tol: float = 1e-9) -> npt.NDArray[np.bool_]:
    """Whether each point (N, 3) lies inside any hull (vectorised half-space test)."""
    q = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    inside = np.zeros(q.shape[0], dtype=bool)
    for h in hulls:
        a = h.equations[:, :3]
        b = h.equations[:, 3]
        inside |= np.all(q @ a.T + b <= tol, axis=1)
    return inside


def in_hull_lp(q: npt.ArrayLike, hull_points: npt.ArrayLike) -> bool:
    """Eq. (14.4): is q a convex combination of the hull points (LP feasibility)?"""
    p = np.asarray(hull_points, dtype=np.float64).reshape(-1, 3)
    qq = np.asarray(q, dtype=np.float64).reshape(3)
    n = p.shape[0]
    a_eq = np.vstack([p.T, np.ones((1, n))])
    b_eq = np.concatenate([qq, [1.0]])
    r = linprog(np.zeros(n), A_eq=a_eq, b_eq=b_eq, bounds=(0, None), method="highs")
    return bool(r.status == 0)


def segments_cross_hulls(
    p0: npt.ArrayLike, p1: npt.ArrayLike, hulls: list[Hull], tol: float = 1e-9
) -> npt.NDArray[np.bool_]:
    """Whether each segment p0[i]-p1[i] meets any hull (Cyrus-Beck clipping, vectorised)."""
    a0 = np.asarray(p0, dtype=np.float64).reshape(-1, 3)
    a1 = np.asarray(p1, dtype=np.float64).reshape(-1, 3)
    d = a1 - a0
    hit = np.zeros(a0.shape[0], dtype=bool)
    for h in hulls:
        a = h.equations[:, :3]
        b = h.equations[:, 3]
        num = -(a0 @ a.T + b[None, :])  # >= 0 where the start is inside facet i's half-space
        den = d @ a.T
        with np.errstate(divide="ignore", invalid="ignore"):
            t = num / den
        enter = np.where(den < -tol, t, -np.inf).max(axis=1, initial=-np.inf)
        leave = np.where(den > tol, t, np.inf).min(axis=1, initial=np.inf)
        parallel_out = np.any((np.abs(den) <= tol) & (num < -tol), axis=1)
        t0 = np.maximum(enter, 0.0)
        t1 = np.minimum(leave, 1.0)
        hit |= (t0 <= t1 + tol) & ~parallel_out
    return hit


@dataclass
class VoronoiGraph:
    """The pruned roadmap: vertices (V, 3), edges (E, 2) and adjacency with lengths."""

    vertices: FloatArray
    edges: IntArray
    hulls: list[Hull]
    generators: FloatArray
    n_raw_vertices: int
    n_raw_edges: int
    prune_s: float
    adjacency: list[list[tuple[int, float]]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.adjacency:
            self.adjacency = [[] for _ in range(self.vertices.shape[0])]
            for i, j in self.edges:
                w = float(np.linalg.norm(self.vertices[i] - self.vertices[j]))
                self.adjacency[i].append((int(j), w))
                self.adjacency[j].append((int(i), w))

    def connect(
        self,
        p: npt.ArrayLike,
        k: int = 8,
        segment_ok: Callable[[FloatArray, FloatArray], bool] | None = None,
    ) -> int:
        """Add a vertex at p joined to its k nearest graph vertices it can see (and, with
        ``segment_ok``, reach with clearance); its index."""
        q = np.asarray(p, dtype=np.float64).reshape(3)
        if self.vertices.shape[0] == 0:
            raise VoronoiError("the Voronoi graph has no vertices left after pruning")
        if in_hulls(q[None, :], self.hulls)[0]:
            raise VoronoiError(f"point {np.round(q, 2).tolist()} lies inside an obstacle hull")
        tree = cKDTree(self.vertices)
        kk = min(k, self.vertices.shape[0])
        _, nb = tree.query(q, k=kk)
        nb = np.atleast_1d(nb)
        ok = ~segments_cross_hulls(np.repeat(q[None], nb.size, 0), self.vertices[nb], self.hulls)
        if segment_ok is not None:
            ok &= np.array([segment_ok(q, self.vertices[j]) for j in nb], dtype=bool)
        if not np.any(ok):
            raise VoronoiError(
                f"point {np.round(q, 2).tolist()} sees none of its {kk} nearest graph vertices"
            )
        idx = self.vertices.shape[0]
        self.vertices = np.vstack([self.vertices, q])
        self.adjacency.append([])
        for j in nb[ok]:
            w = float(np.linalg.norm(self.vertices[j] - q))
            self.adjacency[idx].append((int(j), w))
            self.adjacency[int(j)].append((idx, w))
        return idx


def build_voronoi(
    hulls: list[Hull],
    lo_m: npt.ArrayLike,
    hi_m: npt.ArrayLike,
    depth_levels_m: npt.ArrayLike | None = None,
    virtual_spacing_m: float = 2.0,
    border_spacing_m: float = 2.0,
) -> VoronoiGraph:
    """Generalized Voronoi roadmap of the hulls inside the box [lo, hi] (pruned)."""
    import time

    lo = np.asarray(lo_m, dtype=np.float64).reshape(3)
    hi = np.asarray(hi_m, dtype=np.float64).reshape(3)
    if not hulls:
        raise VoronoiError("no obstacle hulls: the Voronoi planner needs a map with obstacles")
    gens = [h.vertices for h in hulls]
    # border generators on the box's edges bound the diagram to the region of interest
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        n = max(2, int(math.ceil((hi[axis] - lo[axis]) / border_spacing_m)) + 1)
        t = np.linspace(lo[axis], hi[axis], n)
        for u in (lo[others[0]], hi[others[0]]):
            for v in (lo[others[1]], hi[others[1]]):
                e = np.empty((n, 3))
                e[:, axis] = t
                e[:, others[0]] = u
                e[:, others[1]] = v
                gens.append(e)
    if depth_levels_m is not None:
        xs = np.arange(lo[0], hi[0] + 1e-9, virtual_spacing_m)
        ys = np.arange(lo[1], hi[1] + 1e-9, virtual_spacing_m)
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        for z in np.asarray(depth_levels_m, dtype=np.float64).reshape(-1):
            v = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], axis=1)
            gens.append(v[~in_hulls(v, hulls)])
    g = np.unique(np.concatenate(gens), axis=0)
    vor = Voronoi(g)
    t0 = time.perf_counter()
    verts = vor.vertices
    # finite edges of the ridge polygons; unbounded ones (index -1) are dropped
    pairs = []
    for rv in vor.ridge_vertices:
        if len(rv) < 2:
            continue
        r = np.asarray(rv)
        e = np.stack([r, np.roll(r, -1)], axis=1)
        pairs.append(e[(e[:, 0] >= 0) & (e[:, 1] >= 0)])
    edges = np.concatenate(pairs) if pairs else np.empty((0, 2), np.int64)
    edges = np.sort(edges, axis=1)
    edges = np.unique(edges[edges[:, 0] != edges[:, 1]], axis=0)
    n_raw_e = int(edges.shape[0])
    keep_v = np.all((verts >= lo) & (verts <= hi), axis=1) & ~in_hulls(verts, hulls)
    edges = edges[keep_v[edges[:, 0]] & keep_v[edges[:, 1]]]
    edges = edges[~segments_cross_hulls(verts[edges[:, 0]], verts[edges[:, 1]], hulls)]
    used = np.unique(edges)
    remap = -np.ones(verts.shape[0], dtype=np.int64)
    remap[used] = np.arange(used.size)
    prune_s = time.perf_counter() - t0
    return VoronoiGraph(
        verts[used].copy(), remap[edges], hulls, g, int(verts.shape[0]), n_raw_e, prune_s
    )


def dijkstra(
    adjacency: list[list[tuple[int, float]]],
    source: int,
    target: int,
    banned_nodes: set[int] | None = None,
    banned_edges: set[tuple[int, int]] | None = None,
) -> tuple[float, list[int]]:
    """Shortest path by Dijkstra's algorithm; (inf, []) when there is none."""
    bn = banned_nodes or set()
    be = banned_edges or set()
    dist = {source: 0.0}
    prev: dict[int, int] = {}
    heap = [(0.0, source)]
    done: set[int] = set()
    while heap:
        d, u = heapq.heappop(heap)
        if u in done:
            continue
        done.add(u)
        if u == target:
            path = [u]
            while path[-1] != source:
                path.append(prev[path[-1]])
            return d, path[::-1]
        for v, w in adjacency[u]:
            if v in bn or (u, v) in be or v in done:
                continue
            nd = d + w
            if nd < dist.get(v, math.inf):
                dist[v] = nd
                prev[v] = u
                heapq.heappush(heap, (nd, v))
    return math.inf, []


def _cost(adjacency: list[list[tuple[int, float]]], path: list[int]) -> float:
    total = 0.0
    for a, b in zip(path[:-1], path[1:], strict=True):
        total += min(w for v, w in adjacency[a] if v == b)
    return total


def yen_k_shortest(
    adjacency: list[list[tuple[int, float]]], source: int, target: int, k: int
) -> list[tuple[float, list[int]]]:
    """Yen's k shortest loop-free paths, cheapest first."""
    c, p = dijkstra(adjacency, source, target)
    if not p:
        return []
    found = [(c, p)]
    candidates: list[tuple[float, list[int]]] = []
    seen = {tuple(p)}
    while len(found) < k:
        last = found[-1][1]
        for i in range(len(last) - 1):
            spur = last[i]
            root = last[: i + 1]
            banned_e: set[tuple[int, int]] = set()
            for _, q in found:
                if q[: i + 1] == root and len(q) > i + 1:
                    banned_e.add((q[i], q[i + 1]))
                    banned_e.add((q[i + 1], q[i]))
            banned_n = set(root[:-1])
            sc, sp = dijkstra(adjacency, spur, target, banned_n, banned_e)
            if not sp:
                continue
            total = root[:-1] + sp
            key = tuple(total)
            if key in seen:
                continue
            seen.add(key)
            heapq.heappush(candidates, (_cost(adjacency, total), total))
        if not candidates:
            break
        found.append(heapq.heappop(candidates))
    return found


def split_seabed(
    points: npt.ArrayLike, cell_m: float = 1.0, band_m: float = 0.75
) -> tuple[FloatArray, FloatArray, float]:
    """Separate the seafloor from the obstacles (figure 12.11 filters it out before clustering).

    The seabed under each ``cell_m`` column is its deepest point; points within ``band_m`` above
    it are seabed. Returns (obstacle points, seabed points, the shallowest seabed depth).
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if p.shape[0] == 0:
        return p, p, math.inf
    ij = np.floor(p[:, :2] / cell_m).astype(np.int64)
    _, inv = np.unique(ij, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    deepest = np.full(inv.max() + 1, -np.inf)
    np.maximum.at(deepest, inv, p[:, 2])
    bed = p[:, 2] >= deepest[inv] - band_m
    return p[~bed], p[bed], float(deepest.min())


@dataclass
class VoronoiPlan:
    """Result of ``plan_voronoi``: the graph, the k shortest vertex paths and the chosen one."""

    graph: VoronoiGraph
    paths: list[tuple[float, FloatArray]]
    chosen: FloatArray
    n_clusters: int
    cluster_s: float
    hull_s: float
    voronoi_s: float


def plan_voronoi(
    occupied_m: npt.ArrayLike,
    lo_m: npt.ArrayLike,
    hi_m: npt.ArrayLike,
    start_m: npt.ArrayLike,
    goal_m: npt.ArrayLike,
    k: int = 3,
    method: Literal["dbscan", "region"] = "dbscan",
    eps_m: float = 1.0,
    min_points: int = 8,
    depth_levels_m: npt.ArrayLike | None = None,
    path_ok: Callable[[FloatArray], bool] | None = None,
    seabed_band_m: float | None = 0.75,
    segment_ok: Callable[[FloatArray, FloatArray], bool] | None = None,
) -> VoronoiPlan:
    """Full pipeline of section 14.1; ``path_ok`` rejects paths (e.g. a clearance check) and
    the next of the k shortest is taken, as Yen's paths are meant for. With ``seabed_band_m``
    the seafloor is split off first and the roadmap is kept above its shallowest point."""
    import time

    pts = np.asarray(occupied_m, dtype=np.float64).reshape(-1, 3)
    if pts.shape[0] == 0:
        raise VoronoiError("the map has no occupied points to build obstacles from")
    hi = np.asarray(hi_m, dtype=np.float64).reshape(3).copy()
    if seabed_band_m is not None:
        pts, _bed, top = split_seabed(pts, 1.0, seabed_band_m)
        if math.isfinite(top):
            hi[2] = min(hi[2], top - seabed_band_m)
        if pts.shape[0] == 0:
            raise VoronoiError("no obstacles above the seabed: plan a straight line instead")
    t0 = time.perf_counter()
    if method == "dbscan":
        labels = cluster_dbscan(pts, eps_m, min_points)
    elif method == "region":
        labels = cluster_region_growing(pts, radius_m=eps_m, min_points=min_points)
    else:
        raise VoronoiError(f"unknown clustering method {method!r} (dbscan, region)")
    t1 = time.perf_counter()
    hulls = hulls_of(pts, labels)
    t2 = time.perf_counter()
    graph = build_voronoi(hulls, lo_m, hi, depth_levels_m)
    t3 = time.perf_counter()
    s = graph.connect(start_m, 12, segment_ok)
    g = graph.connect(goal_m, 12, segment_ok)
    found = yen_k_shortest(graph.adjacency, s, g, k)
    if not found:
        raise VoronoiError("goal is not connected to the start in the pruned Voronoi graph")
    paths = [(c, graph.vertices[np.asarray(p)]) for c, p in found]
    chosen = None
    for _, p in paths:
        if path_ok is None or path_ok(p):
            chosen = p
            break
    if chosen is None:
        raise VoronoiError(f"none of the {len(paths)} shortest Voronoi paths passed the check")
    return VoronoiPlan(
        graph, paths, chosen, int(labels.max() + 1) if labels.size else 0, t1 - t0, t2 - t1, t3 - t2
    )

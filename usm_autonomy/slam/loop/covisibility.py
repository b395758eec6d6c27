"""Covisibility graph, spanning tree and essential graph (thesis section 8.1.1).

Keyframes are nodes; two keyframes are joined with a weight equal to the number of map points
both observe (here the odometry's track ids, plus the inlier count of verified loop matches,
which is how a loop fuses the two ends' points). The spanning tree links every keyframe to
the earlier keyframe it shares most points with; the essential graph is the spanning tree,
the covisibility edges with at least ``strong_min`` shared points, and the loop edges.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["CovisibilityGraph"]


class CovisibilityGraph:
    """Undirected weighted graph over keyframe ids with a spanning tree and loop edges."""

    def __init__(self) -> None:
        self.points: dict[int, npt.NDArray[np.int64]] = {}
        self.weights: dict[int, dict[int, int]] = {}
        self.parent: dict[int, int | None] = {}
        self.loops: set[tuple[int, int]] = set()
        self._observers: dict[int, list[int]] = {}

    def __contains__(self, kf_id: int) -> bool:
        return kf_id in self.points

    def add(self, kf_id: int, point_ids: npt.ArrayLike, link_parent: bool = True) -> None:
        """Insert a keyframe, connect it to every keyframe sharing points, choose its parent.

        With ``link_parent`` false (a keyframe after a tracking loss) it starts a new tree.
        """
        if kf_id in self.points:
            raise ValueError(f"keyframe {kf_id} is already in the graph")
        pids = np.unique(np.asarray(point_ids, dtype=np.int64))
        self.weights[kf_id] = {}
        best, best_w = None, 0
        shared: dict[int, int] = {}
        for p in pids.tolist():
            obs = self._observers.setdefault(p, [])
            for other in obs:
                shared[other] = shared.get(other, 0) + 1
            obs.append(kf_id)
        for other, w in shared.items():
            self.weights[kf_id][other] = w
            self.weights[other][kf_id] = w
            if w > best_w:
                best, best_w = other, w
        self.points[kf_id] = pids
        self.parent[kf_id] = best if link_parent else None

    def connect(self, a: int, b: int, weight: int, loop: bool = False) -> None:
        """Add weight to an edge (fused loop matches); ``loop`` records it as a loop edge."""
        if a not in self.points or b not in self.points or a == b:
            raise ValueError(f"cannot connect keyframes {a} and {b}")
        w = self.weights[a].get(b, 0) + int(weight)
        self.weights[a][b] = w
        self.weights[b][a] = w
        if loop:
            self.loops.add((min(a, b), max(a, b)))

    def set_parent(self, child: int, parent: int) -> None:
        """Attach a tree root (a segment's first keyframe) below ``parent`` (map merge)."""
        self.parent[child] = parent

    def neighbours(self, kf_id: int, min_weight: int = 1) -> list[int]:
        """Covisible keyframes by descending weight."""
        w = self.weights.get(kf_id, {})
        return [k for k, x in sorted(w.items(), key=lambda kv: -kv[1]) if x >= min_weight]

    def best_neighbours(self, kf_id: int, n: int) -> list[int]:
        """The ``n`` most covisible keyframes."""
        return self.neighbours(kf_id)[:n]

    def essential_edges(
        self, strong_min: int = 100, max_per_kf: int = 0
    ) -> list[tuple[int, int, str]]:
        """Edges ``(a, b, kind)`` with ``a < b``: kind ``tree``, ``covis`` or ``loop``.

        ``max_per_kf`` > 0 keeps only each keyframe's strongest covisibility edges.
        """
        out: dict[tuple[int, int], str] = {}
        for c, p in self.parent.items():
            if p is not None:
                out[(min(c, p), max(c, p))] = "tree"
        for e in self.loops:
            out.setdefault(e, "loop")
        for a, nb in self.weights.items():
            strong = sorted(((w, b) for b, w in nb.items() if w >= strong_min), reverse=True)
            if max_per_kf > 0:
                strong = strong[:max_per_kf]
            for _, b in strong:
                out.setdefault((min(a, b), max(a, b)), "covis")
        return [(a, b, k) for (a, b), k in sorted(out.items())]

    def to_arrays(self) -> dict[str, npt.NDArray[np.int64]]:
        """Edges, parents and loops as integer arrays (map files)."""
        e = sorted((a, b, w) for a, nb in self.weights.items() for b, w in nb.items() if a < b)
        par = sorted((c, -1 if p is None else p) for c, p in self.parent.items())
        return {
            "covis_edges": np.array(e, dtype=np.int64).reshape(-1, 3),
            "parents": np.array(par, dtype=np.int64).reshape(-1, 2),
            "loop_edges": np.array(sorted(self.loops), dtype=np.int64).reshape(-1, 2),
        }

    @classmethod
    def from_arrays(
        cls,
        points: dict[int, npt.NDArray[np.int64]],
        covis_edges: npt.NDArray[np.int64],
        parents: npt.NDArray[np.int64],
        loop_edges: npt.NDArray[np.int64],
    ) -> CovisibilityGraph:
        """Rebuild a graph written by :meth:`to_arrays`."""
        g = cls()
        for k, p in points.items():
            g.points[int(k)] = np.asarray(p, dtype=np.int64)
            g.weights[int(k)] = {}
            for q in g.points[int(k)].tolist():
                g._observers.setdefault(q, []).append(int(k))
        for a, b, w in covis_edges.tolist():
            g.weights[a][b] = w
            g.weights[b][a] = w
        for c, p in parents.tolist():
            g.parent[c] = None if p < 0 else p
        g.loops = {(a, b) for a, b in loop_edges.tolist()}
        return g

"""A fast grid planner for the exploration comparison runs (not the vehicle's planner).

The onboard planner is BIT* in R^3 with smoothing (``usm_autonomy.planning.ompl_planner``);
it spends a time budget per query, which is too slow for hundreds of goal changes in a
strategy comparison. The comparison therefore plans on the occupancy grid itself:

1. the straight segment to the goal when no known-occupied cell lies within
   ``clearance_m`` of it (sampled every quarter cell) -- nearly always in the open field;
2. otherwise A* over the 26-connected grid of cells farther than ``clearance_m`` from every
   known-occupied cell (unknown cells are traversable: optimistic planning, as in the
   thesis' exploration with the planner re-checking), Euclidean step costs and heuristic,
   followed by line-of-sight shortcutting of the cell path.
"""

from __future__ import annotations

import heapq
import math

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from usm_autonomy.mapping.occupancy import OccupancyMap

__all__ = ["GridPlanner"]

FloatArray = npt.NDArray[np.float64]

_OFFSETS = [
    (di, dj, dk)
    for di in (-1, 0, 1)
    for dj in (-1, 0, 1)
    for dk in (-1, 0, 1)
    if (di, dj, dk) != (0, 0, 0)
]


class GridPlanner:
    """Straight line if clear, else A* with shortcutting, on an occupancy map."""

    def __init__(self, occ: OccupancyMap, clearance_m: float = 0.75, max_expand: int = 200_000):
        if not clearance_m >= 0.0:
            raise ValueError(f"clearance_m must be >= 0, got {clearance_m}")
        self.occ = occ
        self.clearance_m = float(clearance_m)
        self.max_expand = int(max_expand)
        self.n_astar = 0
        self.n_straight = 0
        self._blocked: npt.NDArray[np.bool_] | None = None
        self._version = -1

    def blocked(self) -> npt.NDArray[np.bool_]:
        """Cells within the clearance of a known-occupied cell (cached per map version)."""
        if self._blocked is None or self._version != self.occ.version:
            occ = self.occ.occupied_mask()
            r = int(math.ceil(self.clearance_m / self.occ.spec.resolution_m))
            if r > 0 and occ.any():
                g = np.arange(-r, r + 1)
                ball = (g[:, None, None] ** 2 + g[None, :, None] ** 2 + g[None, None, :] ** 2) <= (
                    r * r
                )
                occ = ndimage.binary_dilation(occ, structure=ball)
            self._blocked = occ
            self._version = self.occ.version
        return self._blocked

    def segment_clear(self, a: FloatArray, b: FloatArray) -> bool:
        spec = self.occ.spec
        length = float(np.linalg.norm(b - a))
        n = max(int(math.ceil(length / (0.25 * spec.resolution_m))), 1)
        s = np.linspace(0.0, 1.0, n + 1)[:, None]
        pts = a[None, :] + s * (b - a)[None, :]
        idx = spec.index_of(pts)
        inside = spec.inside(idx)
        if not np.all(inside):
            return False
        blk = self.blocked()[idx[:, 0], idx[:, 1], idx[:, 2]]
        leaving = s[:, 0] * length <= self.clearance_m  # a start inside the margin may leave it
        return not bool(np.any(blk & ~leaving))

    def plan(self, start_m: npt.ArrayLike, goal_m: npt.ArrayLike) -> FloatArray | None:
        """Waypoints (N, 3) from start to goal, or None when no path exists."""
        a = np.asarray(start_m, dtype=np.float64).reshape(3)
        b = np.asarray(goal_m, dtype=np.float64).reshape(3)
        if self.segment_clear(a, b):
            self.n_straight += 1
            return np.vstack([a, b])
        cells = self._astar(a, b)
        if cells is None:
            return None
        self.n_astar += 1
        pts = [a, *self.occ.spec.centre_of(np.asarray(cells))[1:-1], b]
        return self._shortcut(np.asarray(pts))

    def _astar(self, a: FloatArray, b: FloatArray) -> list[tuple[int, int, int]] | None:
        spec = self.occ.spec
        blk = self.blocked()
        s = tuple(int(v) for v in spec.index_of(a)[0])
        g = tuple(int(v) for v in spec.index_of(b)[0])
        shape = spec.shape
        for c in (s, g):
            if not all(0 <= c[i] < shape[i] for i in range(3)):
                return None
        if blk[g]:
            return None
        cost = {s: 0.0}
        parent: dict[tuple[int, int, int], tuple[int, int, int]] = {}
        heap = [(0.0, s)]
        steps = [(o, math.sqrt(o[0] ** 2 + o[1] ** 2 + o[2] ** 2)) for o in _OFFSETS]
        closed: set[tuple[int, int, int]] = set()
        expanded = 0
        while heap:
            _, c = heapq.heappop(heap)
            if c in closed:
                continue
            if c == g:
                path = [c]
                while c in parent:
                    c = parent[c]
                    path.append(c)
                return path[::-1]
            closed.add(c)
            expanded += 1
            if expanded > self.max_expand:
                return None
            gc = cost[c]
            for (di, dj, dk), w in steps:
                n = (c[0] + di, c[1] + dj, c[2] + dk)
                if not (0 <= n[0] < shape[0] and 0 <= n[1] < shape[1] and 0 <= n[2] < shape[2]):
                    continue
                if blk[n] and n != s:
                    continue
                ng = gc + w
                if ng < cost.get(n, math.inf):
                    cost[n] = ng
                    parent[n] = c
                    h = math.sqrt((n[0] - g[0]) ** 2 + (n[1] - g[1]) ** 2 + (n[2] - g[2]) ** 2)
                    heapq.heappush(heap, (ng + h, n))
        return None

    def _shortcut(self, pts: FloatArray) -> FloatArray:
        out = [pts[0]]
        i = 0
        while i < len(pts) - 1:
            j = len(pts) - 1
            while j > i + 1 and not self.segment_clear(pts[i], pts[j]):
                j -= 1
            out.append(pts[j])
            i = j
        return np.asarray(out)

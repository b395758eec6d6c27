"""Incremental frontier tracking and goal candidates (section 14.4).

``FrontierTracker`` keeps a frontier flag per cell of an ``OccupancyMap`` inside a geofence.
After each map update only the dirty region is re-evaluated: the cells whose label changed
(``InsertResult.changed_flat``) and their face neighbours, because a cell's frontier status
depends on its own label and those of its six neighbours only. ``candidates()`` then

1. clusters the frontier cells (Euclidean clustering: cells within ``cluster_radius_cells``
   on every axis are connected, and only within the same ``chunk_m`` block, the divisive step
   of [169] that cuts the large frontier surfaces of a 3D map into sensor-sized clusters;
   clusters smaller than ``min_cluster_cells`` are dropped as pockets too small to visit),
2. computes each cluster's geometric median with Weiszfeld's algorithm (eq. 14.10, with the
   Vardi-Zhang step, :mod:`usm_autonomy.exploration.kernels`) and takes the cluster's cell
   nearest to it as the goal candidate (so the candidate is itself a frontier cell and the
   repetitive re-check of [170] is a constant-time look-up),
3. drops candidates with an occupied cell within ``obstacle_clearance_m`` (neighbouring-cell
   evaluation of the thesis) or near a goal already visited without clearing it; when the
   member nearest to the median fails, the next ``safe_tries`` nearest members are tried,
4. measures the information gain: the share of unknown cells in a box around the candidate,
   within the geofence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from usm_autonomy.exploration import kernels
from usm_autonomy.exploration.geofence import Geofence, GeofenceError
from usm_autonomy.mapping.occupancy import OccupancyMap

__all__ = ["FrontierParams", "Candidates", "FrontierTracker", "geometric_median"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class FrontierParams:
    """Clustering, candidate and information-gain settings."""

    cluster_radius_cells: int = 1
    min_cluster_cells: int = 6
    obstacle_clearance_m: float = 1.0
    info_box_half_m: float = 2.5
    weiszfeld_tol_m: float = 1e-3
    weiszfeld_max_iter: int = 200
    blocked_radius_m: float = 1.0
    chunk_m: float = 3.5
    safe_tries: int = 16

    def __post_init__(self) -> None:
        if self.cluster_radius_cells < 1:
            raise ValueError(f"cluster_radius_cells must be >= 1, got {self.cluster_radius_cells}")
        if self.min_cluster_cells < 1:
            raise ValueError(f"min_cluster_cells must be >= 1, got {self.min_cluster_cells}")
        for name in ("obstacle_clearance_m", "blocked_radius_m"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not self.chunk_m >= 0.0:
            raise ValueError(f"chunk_m must be >= 0 (0 = no split), got {self.chunk_m}")
        if self.safe_tries < 1:
            raise ValueError(f"safe_tries must be >= 1, got {self.safe_tries}")
        if not self.info_box_half_m > 0.0:
            raise ValueError(f"info_box_half_m must be > 0, got {self.info_box_half_m}")
        if not (self.weiszfeld_tol_m > 0.0 and self.weiszfeld_max_iter >= 1):
            raise ValueError("weiszfeld_tol_m must be > 0 and weiszfeld_max_iter >= 1")


@dataclass(frozen=True)
class Candidates:
    """Goal candidates, one per kept cluster (struct of arrays, K rows)."""

    p_m: FloatArray  # (K, 3) candidate cell centres (cluster cell nearest to the median)
    median_m: FloatArray  # (K, 3) geometric medians (eq. 14.10)
    n_cells: IntArray  # (K,) cluster sizes
    info_gain: FloatArray  # (K,) unknown / all cells in the box around the candidate
    cell_flat: IntArray  # (K,) flat index of the candidate cell
    n_clusters: int = 0  # clusters before the size / obstacle filters

    @property
    def size(self) -> int:
        return int(self.p_m.shape[0])

    @classmethod
    def empty(cls, n_clusters: int = 0) -> Candidates:
        z3 = np.zeros((0, 3))
        zi = np.zeros(0, np.int64)
        return cls(z3, z3.copy(), zi, np.zeros(0), zi.copy(), n_clusters)


def geometric_median(
    points_m: npt.ArrayLike, tol_m: float = 1e-6, max_iter: int = 500
) -> tuple[FloatArray, int]:
    """Geometric median of a point set (eq. 14.10); returns (median, iterations).

    The iteration count is negative when ``max_iter`` ran out before convergence.
    """
    p = np.ascontiguousarray(np.asarray(points_m, dtype=np.float64).reshape(-1, 3))
    if p.shape[0] == 0:
        raise ValueError("geometric median of an empty point set")
    if not np.all(np.isfinite(p)):
        raise ValueError("geometric median needs finite points")
    out = np.zeros((1, 3))
    iters = np.zeros(1, np.int64)
    kernels.geometric_medians(p, np.array([0, p.shape[0]], np.int64), tol_m, max_iter, out, iters)
    return out[0], int(iters[0])


class FrontierTracker:
    """Frontier flags of an occupancy map inside a geofence, updated incrementally."""

    def __init__(
        self, occ: OccupancyMap, geofence: Geofence, params: FrontierParams | None = None
    ) -> None:
        self.occ = occ
        self.params = params if params is not None else FrontierParams()
        self.frontier = np.zeros(occ.spec.shape, dtype=np.uint8)
        self._scratch = np.full(occ.spec.n_cells, -1, dtype=np.int32)
        self._shape = np.asarray(occ.spec.shape, dtype=np.int64)
        self.blocked_m: list[FloatArray] = []
        self._cells = np.zeros(0, np.int64)
        self.geofence = geofence
        self.lo_ijk, self.hi_ijk = self._set(geofence)

    @property
    def thres(self) -> float:
        return float(np.float32(self.occ.params.l_threshold))

    def _set(self, geofence: Geofence) -> tuple[IntArray, IntArray]:
        geofence.check_in_map(self.occ.spec)
        lo, hi = geofence.index_box(self.occ.spec)
        self.frontier.fill(0)
        ii, jj, kk = np.meshgrid(
            np.arange(lo[0], hi[0]), np.arange(lo[1], hi[1]), np.arange(lo[2], hi[2]),
            indexing="ij",
        )
        flat = np.ravel_multi_index((ii.ravel(), jj.ravel(), kk.ravel()), self.occ.spec.shape)
        flat = flat.astype(np.int64)
        on = np.empty(flat.size, np.int64)
        n_on, _ = kernels.frontier_update(
            self.occ.logodds, self.thres, self.frontier, lo, hi, flat, False, on, on
        )
        self._cells = np.sort(on[:n_on])
        return lo, hi

    def reset(self, geofence: Geofence) -> None:
        """A new geofence: full re-evaluation inside it; visited goals are forgotten."""
        if not isinstance(geofence, Geofence):
            raise GeofenceError(f"expected a Geofence, got {type(geofence).__name__}")
        self.lo_ijk, self.hi_ijk = self._set(geofence)
        self.geofence = geofence
        self.blocked_m = []

    def update(self, changed_flat: npt.ArrayLike) -> tuple[int, int]:
        """Re-evaluate the dirty region of one map update; returns (cells set, cleared)."""
        c = np.ascontiguousarray(np.asarray(changed_flat, dtype=np.int64).reshape(-1))
        if c.size == 0:
            return 0, 0
        if c.min() < 0 or c.max() >= self.occ.spec.n_cells:
            raise ValueError("changed cell index outside the map")
        on = np.empty(7 * c.size, np.int64)
        off = np.empty(7 * c.size, np.int64)
        n_on, n_off = kernels.frontier_update(
            self.occ.logodds, self.thres, self.frontier, self.lo_ijk, self.hi_ijk, c, True, on, off
        )
        if n_off:
            self._cells = np.setdiff1d(self._cells, off[:n_off], assume_unique=True)
        if n_on:
            self._cells = np.union1d(self._cells, on[:n_on])
        return int(n_on), int(n_off)

    def cells(self) -> IntArray:
        """Flat indices of the frontier cells (ascending), kept up to date by ``update``."""
        return self._cells

    def count(self) -> int:
        return int(self._cells.size)

    def is_frontier(self, p_m: npt.ArrayLike) -> bool:
        """Constant-time re-check of a goal: is its cell still a frontier cell?"""
        idx = self.occ.spec.index_of(np.asarray(p_m, dtype=np.float64).reshape(1, 3))
        if not self.occ.spec.inside(idx)[0]:
            return False
        return bool(self.frontier[idx[0, 0], idx[0, 1], idx[0, 2]])

    def block(self, p_m: npt.ArrayLike) -> None:
        """Remember a goal that was reached without clearing its frontier (no re-visit)."""
        self.blocked_m.append(np.asarray(p_m, dtype=np.float64).reshape(3).copy())

    def _first_safe(self, members: IntArray, seg: IntArray, idx: IntArray) -> IntArray:
        """Per cluster, the first of ``members`` (ordered by cluster) that has no occupied
        cell within the obstacle clearance and is not near a blocked goal; -1 where none."""
        prm = self.params
        spec = self.occ.spec
        n_k = int(seg.max()) + 1 if seg.size else 0
        out = np.full(n_k, -1, np.int64)
        if members.size == 0:
            return out
        m_idx = np.ascontiguousarray(idx[members])
        safe = np.ones(members.size, dtype=bool)
        if prm.obstacle_clearance_m > 0.0:
            half = np.full(3, int(math.ceil(prm.obstacle_clearance_m / spec.resolution_m)))
            cnt = np.zeros((members.size, 3), np.int64)
            kernels.box_counts(
                self.occ.logodds, self.thres, m_idx, half.astype(np.int64),
                np.zeros(3, np.int64), self._shape, cnt,
            )
            safe = cnt[:, 2] == 0
        if self.blocked_m and prm.blocked_radius_m > 0.0:
            b = np.asarray(self.blocked_m)
            p = spec.centre_of(m_idx)
            d = np.linalg.norm(p[:, None, :] - b[None, :, :], axis=2)
            safe &= np.all(d > prm.blocked_radius_m, axis=1)
        ok = members[safe]
        if ok.size:
            s_ok = seg[ok]
            first = np.r_[True, s_ok[1:] != s_ok[:-1]]
            out[s_ok[first]] = ok[first]
        return out

    def candidates(self) -> Candidates:
        """Cluster the frontier cells and return one goal candidate per cluster."""
        prm = self.params
        spec = self.occ.spec
        cells = self.cells()
        if cells.size == 0:
            return Candidates.empty()
        labels = np.empty(cells.size, np.int64)
        chunk = int(round(prm.chunk_m / spec.resolution_m)) if prm.chunk_m > 0.0 else 0
        n_cl = int(
            kernels.label_clusters(
                cells, self._shape, self._scratch, prm.cluster_radius_cells, chunk, labels
            )
        )
        idx = spec.flat_to_index(cells)
        n_sub = int(labels.max()) + 1
        sizes = np.bincount(labels, minlength=n_sub)
        keep_cl = sizes >= prm.min_cluster_cells
        if not np.any(keep_cl):
            return Candidates.empty(n_cl)
        sel = keep_cl[labels]
        cells, labels, idx = cells[sel], labels[sel], idx[sel]
        order = np.argsort(labels, kind="stable")
        cells, labels, idx = cells[order], labels[order], idx[order]
        kept_ids = np.flatnonzero(keep_cl)
        n_k = kept_ids.size
        counts = sizes[kept_ids]
        starts = np.zeros(n_k + 1, np.int64)
        np.cumsum(counts, out=starts[1:])
        pts = spec.centre_of(idx)
        med = np.zeros((n_k, 3))
        iters = np.zeros(n_k, np.int64)
        kernels.geometric_medians(
            pts, starts, prm.weiszfeld_tol_m, prm.weiszfeld_max_iter, med, iters
        )
        seg = np.repeat(np.arange(n_k), counts)
        d2 = np.sum((pts - med[seg]) ** 2, axis=1)
        ranked = np.lexsort((d2, seg))  # per cluster, members by distance to the median
        rank = np.arange(cells.size) - starts[seg[ranked]]
        # the member nearest to the median first; only where it is unsafe the next few
        choice = self._first_safe(ranked[rank == 0], seg, idx)
        retry = np.flatnonzero(choice < 0)
        if retry.size and prm.safe_tries > 1:
            more = ranked[(rank > 0) & (rank < prm.safe_tries) & np.isin(seg[ranked], retry)]
            choice2 = self._first_safe(more, seg, idx)
            choice[retry] = choice2[retry]
        keep = np.flatnonzero(choice >= 0)
        if keep.size == 0:
            return Candidates.empty(n_cl)
        members = choice[keep]
        cand_idx = np.ascontiguousarray(idx[members])
        p_c = spec.centre_of(cand_idx)
        cand_flat = cells[members]
        half_ig = np.full(3, max(int(round(prm.info_box_half_m / spec.resolution_m)), 1))
        cnt = np.zeros((cand_idx.shape[0], 3), np.int64)
        kernels.box_counts(
            self.occ.logodds, self.thres, cand_idx, half_ig.astype(np.int64),
            self.lo_ijk, self.hi_ijk, cnt,
        )
        total = np.maximum(cnt.sum(axis=1), 1)
        return Candidates(
            p_m=p_c,
            median_m=med[keep],
            n_cells=counts[keep].astype(np.int64),
            info_gain=cnt[:, 0] / total,
            cell_flat=cand_flat.astype(np.int64),
            n_clusters=n_cl,
        )

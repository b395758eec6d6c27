"""A 3D probabilistic occupancy map on a dense voxel grid (section 12.2.1).

Each cell holds the log-odds ``l = log(p / (1 - p))`` of being occupied, NaN while it has never
been observed. Sensor scans update it by ray casting (``raycast.insert_scan``): cells along a
ray get the miss update ``log(p_miss / (1 - p_miss))``, the end-point cell the hit update, and
the value is clamped to ``[l(clamp_min), l(clamp_max)]``. A cell is *occupied* when
``l >= l(occupancy_threshold)``, *free* below it and *unknown* while NaN; the defaults are
OctoMap's (p_hit 0.7, p_miss 0.4, clamping 0.1192/0.971, threshold 0.5) at the thesis' 0.5 m
resolution with a 7 m maximum range.

The grid is bounded: ``GridSpec`` fixes the origin (minimum corner), resolution and shape in the
map frame (NED, metres). Rays are clipped to it. ``frontier_cells`` gives free cells with an
unknown face neighbour (section 14.4); ``region`` returns the labels of an axis-aligned box.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from usm_autonomy.mapping import raycast

__all__ = [
    "GridSpec",
    "LogOddsParams",
    "InsertResult",
    "OccupancyMap",
    "MapError",
    "logit",
    "LABEL_UNKNOWN",
    "LABEL_FREE",
    "LABEL_OCCUPIED",
]

LABEL_UNKNOWN = raycast.LABEL_UNKNOWN
LABEL_FREE = raycast.LABEL_FREE
LABEL_OCCUPIED = raycast.LABEL_OCCUPIED

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
_MAX_CELLS = 400_000_000


class MapError(ValueError):
    """Bad input to the occupancy map (shape, NaN, out-of-range parameters)."""


def logit(p: float) -> float:
    """Log-odds of a probability in (0, 1)."""
    if not 0.0 < p < 1.0:
        raise MapError(f"probability must be in (0, 1), got {p}")
    return math.log(p / (1.0 - p))


def _as_points(points: npt.ArrayLike, name: str = "points") -> FloatArray:
    a = np.asarray(points, dtype=np.float64)
    if a.ndim == 1 and a.shape[0] == 3:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != 3:
        raise MapError(f"{name} must have shape (N, 3), got {a.shape}")
    return np.ascontiguousarray(a)


def _as_vec3(v: npt.ArrayLike, name: str) -> FloatArray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,):
        raise MapError(f"{name} must be a 3-vector, got shape {np.shape(v)}")
    if not np.all(np.isfinite(a)):
        raise MapError(f"{name} must be finite, got {a.tolist()}")
    return a


@dataclass(frozen=True)
class GridSpec:
    """Geometry of the voxel grid: cell (i, j, k) spans origin + [i, i+1) * resolution."""

    origin_m: tuple[float, float, float]
    resolution_m: float
    shape: tuple[int, int, int]

    def __post_init__(self) -> None:
        if not (math.isfinite(self.resolution_m) and self.resolution_m > 0.0):
            raise MapError(f"resolution_m must be > 0, got {self.resolution_m}")
        if len(self.shape) != 3 or any(int(n) < 1 for n in self.shape):
            raise MapError(f"grid shape must be three positive sizes, got {self.shape}")
        if len(self.origin_m) != 3 or not all(math.isfinite(float(v)) for v in self.origin_m):
            raise MapError(f"grid origin must be a finite 3-vector, got {self.origin_m}")
        if math.prod(int(n) for n in self.shape) > _MAX_CELLS:
            raise MapError(f"grid of shape {self.shape} exceeds {_MAX_CELLS} cells")

    @classmethod
    def from_bounds(cls, lo_m: npt.ArrayLike, hi_m: npt.ArrayLike, resolution_m: float) -> GridSpec:
        """Smallest grid with the given resolution covering the box [lo, hi]."""
        lo = _as_vec3(lo_m, "lo_m")
        hi = _as_vec3(hi_m, "hi_m")
        if np.any(hi <= lo):
            raise MapError(f"bounds must satisfy lo < hi on every axis, got {lo} / {hi}")
        if not resolution_m > 0.0:
            raise MapError(f"resolution_m must be > 0, got {resolution_m}")
        shape = np.ceil((hi - lo) / resolution_m - 1e-9).astype(int)
        return cls(
            (float(lo[0]), float(lo[1]), float(lo[2])),
            float(resolution_m),
            (int(shape[0]), int(shape[1]), int(shape[2])),
        )

    @property
    def origin(self) -> FloatArray:
        return np.asarray(self.origin_m, dtype=np.float64)

    @property
    def lo_m(self) -> FloatArray:
        return self.origin

    @property
    def hi_m(self) -> FloatArray:
        return self.origin + np.asarray(self.shape, dtype=np.float64) * self.resolution_m

    @property
    def n_cells(self) -> int:
        return int(math.prod(self.shape))

    def index_of(self, points_m: npt.ArrayLike) -> IntArray:
        """Integer cell indices (N, 3) of points; may lie outside the grid."""
        p = _as_points(points_m)
        return np.floor((p - self.origin) / self.resolution_m).astype(np.int64)

    def inside(self, idx: IntArray) -> npt.NDArray[np.bool_]:
        return np.all((idx >= 0) & (idx < np.asarray(self.shape)), axis=1)

    def contains(self, points_m: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Whether each point lies within the grid box."""
        p = _as_points(points_m)
        return np.all((p >= self.lo_m) & (p < self.hi_m), axis=1) & np.all(np.isfinite(p), axis=1)

    def centre_of(self, idx: npt.ArrayLike) -> FloatArray:
        """Cell centres (N, 3) of integer indices (N, 3)."""
        i = np.asarray(idx, dtype=np.float64).reshape(-1, 3)
        return self.origin + (i + 0.5) * self.resolution_m

    def flat_to_index(self, flat: npt.ArrayLike) -> IntArray:
        f = np.asarray(flat, dtype=np.int64)
        return np.stack(np.unravel_index(f, self.shape), axis=-1).astype(np.int64)

    def slices_of_box(self, lo_m: npt.ArrayLike, hi_m: npt.ArrayLike) -> tuple[slice, slice, slice]:
        """Index slices of the cells whose centres lie in the box [lo, hi] (clipped)."""
        lo = _as_vec3(lo_m, "lo_m")
        hi = _as_vec3(hi_m, "hi_m")
        a = np.ceil((lo - self.origin) / self.resolution_m - 0.5).astype(int)
        b = np.floor((hi - self.origin) / self.resolution_m - 0.5).astype(int) + 1
        a = np.clip(a, 0, self.shape)
        b = np.clip(b, 0, self.shape)
        b = np.maximum(a, b)
        return (slice(a[0], b[0]), slice(a[1], b[1]), slice(a[2], b[2]))


@dataclass(frozen=True)
class LogOddsParams:
    """Sensor model of the map in probabilities (OctoMap's defaults)."""

    p_hit: float = 0.7
    p_miss: float = 0.4
    clamp_min: float = 0.1192
    clamp_max: float = 0.971
    occupancy_threshold: float = 0.5

    def __post_init__(self) -> None:
        for name in ("p_hit", "p_miss", "clamp_min", "clamp_max", "occupancy_threshold"):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise MapError(f"{name} must be in (0, 1), got {v}")
        if not self.p_hit > 0.5 > self.p_miss:
            raise MapError("need p_hit > 0.5 > p_miss")
        if not self.clamp_min < self.occupancy_threshold < self.clamp_max:
            raise MapError("need clamp_min < occupancy_threshold < clamp_max")

    @property
    def l_hit(self) -> float:
        return logit(self.p_hit)

    @property
    def l_miss(self) -> float:
        return logit(self.p_miss)

    @property
    def l_min(self) -> float:
        return logit(self.clamp_min)

    @property
    def l_max(self) -> float:
        return logit(self.clamp_max)

    @property
    def l_threshold(self) -> float:
        return logit(self.occupancy_threshold)


@dataclass(frozen=True)
class InsertResult:
    """What one scan changed: flat indices of cells whose label changed, and counts."""

    changed_flat: IntArray
    n_rays: int
    n_free_updates: int
    n_hit_updates: int
    version: int = 0
    n_rays_cast: int = 0


class OccupancyMap:
    """Dense log-odds voxel map with ray-cast scan insertion and label queries."""

    def __init__(
        self,
        spec: GridSpec,
        params: LogOddsParams | None = None,
        max_range_m: float = 7.0,
        discretize: bool = False,
    ) -> None:
        if not (max_range_m > 0.0 or max_range_m == -1.0):
            raise MapError(f"max_range_m must be > 0 (or -1 for unlimited), got {max_range_m}")
        self.spec = spec
        self.discretize = bool(discretize)
        self.params = params if params is not None else LogOddsParams()
        self.max_range_m = float(max_range_m)
        self.logodds = np.full(spec.shape, np.nan, dtype=np.float32)
        self.version = 0

    # -- updates ---------------------------------------------------------------------------
    def insert_cloud(
        self,
        points_m: npt.ArrayLike,
        sensor_m: npt.ArrayLike,
        max_range_m: float | None = None,
        discretize: bool | None = None,
    ) -> InsertResult:
        """Ray-cast one point cloud taken from ``sensor_m`` into the map.

        Non-finite points are skipped; a non-finite sensor position is an error. With
        ``discretize`` (default: the map's setting) every end point is moved to the centre of
        its cell and one ray is cast per end cell, as OctoMap's ``insertPointCloud(...,
        discretize=True)``: far fewer rays for dense clouds, and free space traced to cell
        centres instead of the exact points.
        """
        pts = _as_points(points_m)
        sensor = _as_vec3(sensor_m, "sensor_m")
        rng = self.max_range_m if max_range_m is None else float(max_range_m)
        if not (rng > 0.0 or rng == -1.0):
            raise MapError(f"max_range_m must be > 0 (or -1 for unlimited), got {rng}")
        n = pts.shape[0]
        if n == 0:
            return InsertResult(np.empty(0, np.int64), 0, 0, 0, self.version)
        if rng > 0.0:
            span = int(math.ceil(2.0 * rng / self.spec.resolution_m)) + 4
            cap = min(span**3, self.spec.n_cells)
        else:
            cap = self.spec.n_cells
        changed = np.empty(cap, dtype=np.int64)
        p = self.params
        disc = self.discretize if discretize is None else bool(discretize)
        n_changed, n_free, n_hit, n_cast = raycast.insert_scan(
            self.logodds,
            self.spec.origin,
            self.spec.resolution_m,
            pts,
            sensor,
            rng,
            p.l_hit,
            p.l_miss,
            p.l_min,
            p.l_max,
            p.l_threshold,
            changed,
            disc,
        )
        self.version += 1
        ch = changed[:n_changed].copy()
        return InsertResult(ch, n, int(n_free), int(n_hit), self.version, int(n_cast))

    def set_occupied(self, points_m: npt.ArrayLike, occupied: bool = True) -> InsertResult:
        """Mark the cells holding ``points_m`` as certainly occupied (or free), no ray casting.

        For maps built from known geometry (a priori maps, perfect-perception worlds).
        """
        pts = _as_points(points_m)
        idx = self.spec.index_of(pts)
        idx = np.unique(idx[self.spec.inside(idx) & np.all(np.isfinite(pts), axis=1)], axis=0)
        if idx.shape[0] == 0:
            return InsertResult(np.empty(0, np.int64), pts.shape[0], 0, 0, self.version)
        flat = np.ravel_multi_index(idx.T, self.spec.shape)
        before = self._labels_flat(flat)
        value = self.params.l_max if occupied else self.params.l_min
        self.logodds.reshape(-1)[flat] = np.float32(value)
        after = self._labels_flat(flat)
        ch = flat[before != after].astype(np.int64)
        self.version += 1
        n_occ = int(flat.size) if occupied else 0
        return InsertResult(ch, pts.shape[0], int(flat.size) - n_occ, n_occ, self.version)

    def clear(self) -> None:
        """Forget everything (all cells unknown)."""
        self.logodds.fill(np.nan)
        self.version += 1

    # -- queries ---------------------------------------------------------------------------
    def _labels_of_values(self, v: npt.NDArray[np.float32]) -> npt.NDArray[np.int8]:
        out = np.full(v.shape, LABEL_UNKNOWN, dtype=np.int8)
        known = ~np.isnan(v)
        out[known] = np.where(v[known] >= self.params.l_threshold, LABEL_OCCUPIED, LABEL_FREE)
        return out

    def _labels_flat(self, flat: IntArray) -> npt.NDArray[np.int8]:
        return self._labels_of_values(self.logodds.reshape(-1)[flat])

    def labels(self, points_m: npt.ArrayLike) -> npt.NDArray[np.int8]:
        """Label of the cell holding each point: -1 unknown, 0 free, 1 occupied.

        Points outside the grid or non-finite are unknown (as ``OcTree.getLabels``).
        """
        pts = _as_points(points_m)
        v = raycast.lookup(self.logodds, self.spec.origin, self.spec.resolution_m, pts, np.nan)
        return self._labels_of_values(v)

    def probability(self, points_m: npt.ArrayLike) -> FloatArray:
        """Occupancy probability at each point (NaN where unknown or outside)."""
        pts = _as_points(points_m)
        v = raycast.lookup(self.logodds, self.spec.origin, self.spec.resolution_m, pts, np.nan)
        return 1.0 / (1.0 + np.exp(-v.astype(np.float64)))

    def label_grid(self) -> npt.NDArray[np.int8]:
        """Labels of every cell, shape ``spec.shape``."""
        return self._labels_of_values(self.logodds)

    def occupied_mask(self, unknown_is_occupied: bool = False) -> npt.NDArray[np.bool_]:
        occ = self.logodds >= np.float32(self.params.l_threshold)  # NaN compares False
        if unknown_is_occupied:
            occ |= np.isnan(self.logodds)
        return occ

    def free_mask(self) -> npt.NDArray[np.bool_]:
        return self.logodds < np.float32(self.params.l_threshold)

    def unknown_mask(self) -> npt.NDArray[np.bool_]:
        return np.isnan(self.logodds)

    def occupied_centres(self) -> FloatArray:
        """Centres (N, 3) of the occupied cells."""
        return self.spec.centre_of(np.argwhere(self.occupied_mask()))

    def counts(self) -> dict[str, int]:
        unknown = int(np.count_nonzero(self.unknown_mask()))
        occ = int(np.count_nonzero(self.occupied_mask()))
        return {"occupied": occ, "free": self.spec.n_cells - unknown - occ, "unknown": unknown}

    def region(
        self, lo_m: npt.ArrayLike, hi_m: npt.ArrayLike
    ) -> tuple[FloatArray, npt.NDArray[np.int8]]:
        """Centres (M, 3) and labels (M,) of the cells whose centres lie in the box [lo, hi]."""
        sl = self.spec.slices_of_box(lo_m, hi_m)
        sub = self.logodds[sl]
        ii, jj, kk = np.meshgrid(
            np.arange(sl[0].start, sl[0].stop),
            np.arange(sl[1].start, sl[1].stop),
            np.arange(sl[2].start, sl[2].stop),
            indexing="ij",
        )
        idx = np.stack([ii.ravel(), jj.ravel(), kk.ravel()], axis=1)
        return self.spec.centre_of(idx), self._labels_of_values(sub.reshape(-1))

    def frontier_mask(
        self, lo_m: npt.ArrayLike | None = None, hi_m: npt.ArrayLike | None = None
    ) -> npt.NDArray[np.bool_]:
        """Free cells with at least one unknown face neighbour (section 14.4).

        Cells on the grid boundary do not count the outside as unknown. With a box, only
        cells whose centres lie inside it are reported.
        """
        free = self.free_mask()
        unk = self.unknown_mask()
        near_unknown = np.zeros_like(free)
        for axis in range(3):
            n = free.shape[axis]
            if n < 2:
                continue
            a = [slice(None)] * 3
            b = [slice(None)] * 3
            a[axis] = slice(0, n - 1)
            b[axis] = slice(1, n)
            near_unknown[tuple(a)] |= unk[tuple(b)]
            near_unknown[tuple(b)] |= unk[tuple(a)]
        mask = free & near_unknown
        if lo_m is not None or hi_m is not None:
            lo = self.spec.lo_m if lo_m is None else lo_m
            hi = self.spec.hi_m if hi_m is None else hi_m
            box = np.zeros_like(mask)
            box[self.spec.slices_of_box(lo, hi)] = True
            mask &= box
        return mask

    def frontier_cells(
        self, lo_m: npt.ArrayLike | None = None, hi_m: npt.ArrayLike | None = None
    ) -> FloatArray:
        """Centres (N, 3) of the frontier cells (optionally within a box)."""
        return self.spec.centre_of(np.argwhere(self.frontier_mask(lo_m, hi_m)))

    def copy(self) -> OccupancyMap:
        m = OccupancyMap(self.spec, self.params, self.max_range_m, self.discretize)
        m.logodds[...] = self.logodds
        m.version = self.version
        return m

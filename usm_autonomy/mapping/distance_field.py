"""Truncated Euclidean distance field of the occupancy map, kept up to date where it changed.

``dist_m[i, j, k]`` is the distance from the centre of cell (i, j, k) to the centre of the nearest
obstacle cell (occupied, or also unknown when ``unknown_is_occupied``), capped at ``d_max_m``;
obstacle cells hold 0. Built with SciPy's exact EDT.

Incremental update: a change of cell c can only alter distances within ``d_max`` of c, and a
cell whose capped distance is below ``d_max`` has its nearest obstacle within ``d_max``. So after
a scan it is enough to recompute the EDT on the changed cells' bounding box grown by
``2 * d_max`` and write back the box grown by ``d_max``: the result equals a full rebuild.

``clearance_lower_bound`` turns the centre-to-centre field into a guaranteed lower bound on the
distance from an arbitrary point to the union of obstacle *cubes*: for a point q in cell c and
any obstacle centre o, ``dist(q, cube(o)) >= |c - o| - |q - c| - (sqrt(3)/2) * res``. That bound
is what the fast collision checks of ``usm_autonomy.planning.validity`` build on.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numba
import numpy as np
import numpy.typing as npt
from scipy import ndimage

from usm_autonomy.mapping.occupancy import GridSpec, MapError, OccupancyMap

__all__ = ["DistanceField", "clearance_lower_bound", "clearance_lb_batch"]

FloatArray = npt.NDArray[np.float64]
HALF_DIAG = math.sqrt(3.0) / 2.0


@numba.njit(cache=True, nogil=True, inline="always")
def clearance_lower_bound(
    dist_m: npt.NDArray[np.float32],
    ox: float,
    oy: float,
    oz: float,
    res: float,
    x: float,
    y: float,
    z: float,
) -> float:
    """Lower bound on the distance from (x, y, z) to the nearest obstacle cube; -1 off-grid."""
    fx = (x - ox) / res
    fy = (y - oy) / res
    fz = (z - oz) / res
    if not (fx >= 0.0 and fy >= 0.0 and fz >= 0.0):  # also catches NaN
        return -1.0
    ix = int(fx)
    iy = int(fy)
    iz = int(fz)
    nx, ny, nz = dist_m.shape
    if ix >= nx or iy >= ny or iz >= nz:
        return -1.0
    d = dist_m[ix, iy, iz]
    if d <= 0.0:
        return 0.0
    cx = (ix + 0.5) - fx
    cy = (iy + 0.5) - fy
    cz = (iz + 0.5) - fz
    off = math.sqrt(cx * cx + cy * cy + cz * cz) * res
    v = d - off - HALF_DIAG * res
    return v if v > 0.0 else 0.0


@numba.njit(cache=True, nogil=True)
def clearance_lb_batch(
    dist_m: npt.NDArray[np.float32],
    origin: npt.NDArray[np.float64],
    res: float,
    points_m: npt.NDArray[np.float64],
) -> npt.NDArray[np.float64]:
    """``clearance_lower_bound`` for every row of ``points_m`` (N, 3)."""
    n = points_m.shape[0]
    out = np.empty(n, np.float64)
    for i in range(n):
        out[i] = clearance_lower_bound(
            dist_m,
            origin[0],
            origin[1],
            origin[2],
            res,
            points_m[i, 0],
            points_m[i, 1],
            points_m[i, 2],
        )
    return out


def _edt(obstacle: npt.NDArray[np.bool_], res: float, d_max: float) -> npt.NDArray[np.float32]:
    if not obstacle.any():
        return np.full(obstacle.shape, d_max, dtype=np.float32)
    d = ndimage.distance_transform_edt(~obstacle, sampling=res)
    return np.minimum(d, d_max).astype(np.float32)


class DistanceField:
    """Capped EDT of an ``OccupancyMap`` (see the module docstring)."""

    def __init__(
        self, spec: GridSpec, d_max_m: float = 5.0, unknown_is_occupied: bool = False
    ) -> None:
        if not (math.isfinite(d_max_m) and d_max_m > 0.0):
            raise MapError(f"d_max_m must be > 0, got {d_max_m}")
        self.spec = spec
        self.d_max_m = float(d_max_m)
        self.unknown_is_occupied = bool(unknown_is_occupied)
        self.dist_m = np.full(spec.shape, self.d_max_m, dtype=np.float32)
        self.version = 0

    @classmethod
    def from_map(
        cls, occ: OccupancyMap, d_max_m: float = 5.0, unknown_is_occupied: bool = False
    ) -> DistanceField:
        f = cls(occ.spec, d_max_m, unknown_is_occupied)
        f.rebuild(occ)
        return f

    @classmethod
    def from_obstacles(
        cls, spec: GridSpec, obstacle: npt.NDArray[np.bool_], d_max_m: float = 5.0
    ) -> DistanceField:
        if obstacle.shape != spec.shape:
            raise MapError(f"obstacle mask shape {obstacle.shape} != grid shape {spec.shape}")
        f = cls(spec, d_max_m)
        f.dist_m = _edt(obstacle, spec.resolution_m, f.d_max_m)
        return f

    def _check(self, occ: OccupancyMap) -> None:
        if occ.spec != self.spec:
            raise MapError("distance field and occupancy map have different grids")

    def rebuild(self, occ: OccupancyMap) -> None:
        """Recompute the whole field from the map."""
        self._check(occ)
        self.dist_m = _edt(
            occ.occupied_mask(self.unknown_is_occupied), self.spec.resolution_m, self.d_max_m
        )
        self.version = occ.version

    def update(
        self, occ: OccupancyMap, changed_flat: npt.ArrayLike
    ) -> tuple[slice, slice, slice] | None:
        """Bring the field up to date after the cells ``changed_flat`` changed label.

        Returns the index slices that were rewritten (None when nothing could change).
        """
        self._check(occ)
        thr = np.float32(occ.params.l_threshold)

        def obstacles(sl: tuple[slice, slice, slice]) -> npt.NDArray[np.bool_]:
            sub = occ.logodds[sl]
            obst = sub >= thr
            if self.unknown_is_occupied:
                obst |= np.isnan(sub)
            return obst

        self.version = occ.version
        return self._update_window(obstacles, changed_flat)

    def update_from_mask(
        self, obstacle: npt.NDArray[np.bool_], changed_flat: npt.ArrayLike
    ) -> tuple[slice, slice, slice] | None:
        """As ``update``, with the obstacle cells given as a boolean grid."""
        if obstacle.shape != self.spec.shape:
            raise MapError(f"obstacle mask shape {obstacle.shape} != grid shape {self.spec.shape}")
        self.version += 1
        return self._update_window(lambda sl: obstacle[sl], changed_flat)

    def _update_window(
        self,
        obstacles: Callable[[tuple[slice, slice, slice]], npt.NDArray[np.bool_]],
        changed_flat: npt.ArrayLike,
    ) -> tuple[slice, slice, slice] | None:
        flat = np.asarray(changed_flat, dtype=np.int64).reshape(-1)
        if flat.size == 0:
            return None
        idx = self.spec.flat_to_index(flat)
        shape = np.asarray(self.spec.shape)
        r = int(math.ceil(self.d_max_m / self.spec.resolution_m)) + 1
        lo = idx.min(axis=0)
        hi = idx.max(axis=0) + 1
        w_lo = np.maximum(lo - r, 0)
        w_hi = np.minimum(hi + r, shape)
        c_lo = np.maximum(lo - 2 * r, 0)
        c_hi = np.minimum(hi + 2 * r, shape)
        comp = (
            slice(int(c_lo[0]), int(c_hi[0])),
            slice(int(c_lo[1]), int(c_hi[1])),
            slice(int(c_lo[2]), int(c_hi[2])),
        )
        d = _edt(obstacles(comp), self.spec.resolution_m, self.d_max_m)
        inner = tuple(
            slice(int(a - c), int(b - c)) for a, b, c in zip(w_lo, w_hi, c_lo, strict=True)
        )
        write = (
            slice(int(w_lo[0]), int(w_hi[0])),
            slice(int(w_lo[1]), int(w_hi[1])),
            slice(int(w_lo[2]), int(w_hi[2])),
        )
        self.dist_m[write] = d[inner]
        return write

    def clearance(self, points_m: npt.ArrayLike) -> FloatArray:
        """Guaranteed lower bound on the obstacle distance of each point (-1 off the grid)."""
        p = np.ascontiguousarray(np.asarray(points_m, dtype=np.float64).reshape(-1, 3))
        return clearance_lb_batch(self.dist_m, self.spec.origin, self.spec.resolution_m, p)

    def obstacle_mask(self) -> npt.NDArray[np.bool_]:
        return self.dist_m <= 0.0

"""Numba kernels of the occupancy map: scan insertion by ray casting and batched look-ups.

The grid is a dense ``float32`` array of log-odds with NaN marking never-observed (unknown)
cells. A scan is inserted the way OctoMap's ``insertPointCloud`` does it: every cell a ray
crosses on its way from the sensor to the end point is a *miss*, the end-point cell a *hit*,
each cell updated at most once per scan and hits winning over misses; rays longer than the
maximum range are cut at it and then only mark free space. Cells are traversed with the
Amanatides-Woo voxel walk. Log-odds are clamped (OctoMap's ``clamping_thres_min/max``) so the
map stays updatable.

Kernels are few on purpose (compile time counts): ``insert_scan`` and ``lookup``.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

__all__ = ["insert_scan", "lookup", "LABEL_UNKNOWN", "LABEL_FREE", "LABEL_OCCUPIED"]

LABEL_UNKNOWN = -1
LABEL_FREE = 0
LABEL_OCCUPIED = 1


@numba.njit(cache=True, nogil=True, inline="always")
def _label(v: float, thres: float) -> int:
    if math.isnan(v):
        return -1
    return 1 if v >= thres else 0


@numba.njit(cache=True, nogil=True, inline="always")
def _update(
    flat: npt.NDArray[np.float32],
    c: int,
    delta: float,
    l_min: float,
    l_max: float,
    thres: float,
    changed: npt.NDArray[np.int64],
    n_changed: int,
) -> int:
    v = flat[c]
    before = _label(v, thres)
    if math.isnan(v):
        v = 0.0
    v += delta
    if v < l_min:
        v = l_min
    elif v > l_max:
        v = l_max
    flat[c] = v
    if (1 if v >= thres else 0) != before:
        changed[n_changed] = c
        n_changed += 1
    return n_changed


@numba.njit(cache=True, nogil=True)
def insert_scan(
    logodds: npt.NDArray[np.float32],
    origin_grid_m: npt.NDArray[np.float64],
    resolution_m: float,
    points_m: npt.NDArray[np.float64],
    sensor_m: npt.NDArray[np.float64],
    max_range_m: float,
    l_hit: float,
    l_miss: float,
    l_min: float,
    l_max: float,
    thres: float,
    changed: npt.NDArray[np.int64],
) -> tuple[int, int, int]:
    """Insert one scan; returns (changed-label count, cells missed, cells hit).

    ``logodds`` is the C-contiguous 3D grid. ``changed`` receives the flat indices of cells
    whose label changed and must hold one entry per cell the scan can touch. Per-scan "seen"
    marks live in a small int8 window spanning the rays' bounding box (cache-resident), so
    every cell is updated once per scan. ``max_range_m <= 0`` means no range limit.
    """
    nx, ny, nz = logodds.shape
    flat = logodds.ravel()
    inv = 1.0 / resolution_m
    sx = (sensor_m[0] - origin_grid_m[0]) * inv
    sy = (sensor_m[1] - origin_grid_m[1]) * inv
    sz = (sensor_m[2] - origin_grid_m[2]) * inv
    n = points_m.shape[0]
    rng = max_range_m * inv
    # pass 0: ray ends in grid units (cut at the maximum range) and the window they span
    ends = np.empty((n, 3), np.float64)
    keep = np.zeros(n, np.uint8)  # 0 skip, 1 free-only (cut), 2 ends in a hit
    lo0, lo1, lo2 = sx, sy, sz
    hi0, hi1, hi2 = sx, sy, sz
    for i in range(n):
        ex = (points_m[i, 0] - origin_grid_m[0]) * inv
        ey = (points_m[i, 1] - origin_grid_m[1]) * inv
        ez = (points_m[i, 2] - origin_grid_m[2]) * inv
        dx = ex - sx
        dy = ey - sy
        dz = ez - sz
        if not (math.isfinite(dx) and math.isfinite(dy) and math.isfinite(dz)):
            continue
        length = math.sqrt(dx * dx + dy * dy + dz * dz)
        if length == 0.0:
            continue
        kind = 2
        if max_range_m > 0.0 and length > rng:
            f = rng / length
            ex = sx + dx * f
            ey = sy + dy * f
            ez = sz + dz * f
            kind = 1
        ends[i, 0] = ex
        ends[i, 1] = ey
        ends[i, 2] = ez
        keep[i] = kind
        lo0 = min(lo0, ex)
        lo1 = min(lo1, ey)
        lo2 = min(lo2, ez)
        hi0 = max(hi0, ex)
        hi1 = max(hi1, ey)
        hi2 = max(hi2, ez)
    wx0 = min(max(int(math.floor(lo0)) - 1, 0), nx)
    wy0 = min(max(int(math.floor(lo1)) - 1, 0), ny)
    wz0 = min(max(int(math.floor(lo2)) - 1, 0), nz)
    wx1 = min(max(int(math.floor(hi0)) + 2, 0), nx)
    wy1 = min(max(int(math.floor(hi1)) + 2, 0), ny)
    wz1 = min(max(int(math.floor(hi2)) + 2, 0), nz)
    wx = wx1 - wx0
    wy = wy1 - wy0
    wz = wz1 - wz0
    if wx <= 0 or wy <= 0 or wz <= 0:
        return 0, 0, 0
    seen = np.zeros(wx * wy * wz, np.uint8)  # 1 free this scan, 2 occupied this scan
    # pass 1: end-point cells of the rays within range (hits win over misses)
    for i in range(n):
        if keep[i] != 2:
            continue
        ix = int(math.floor(ends[i, 0]))
        iy = int(math.floor(ends[i, 1]))
        iz = int(math.floor(ends[i, 2]))
        if ix < 0 or iy < 0 or iz < 0 or ix >= nx or iy >= ny or iz >= nz:
            continue
        seen[((ix - wx0) * wy + (iy - wy0)) * wz + (iz - wz0)] = 2
    # pass 2: free cells along every ray, clipped to the grid box; a hit's end cell excluded
    for i in range(n):
        if keep[i] == 0:
            continue
        ex = ends[i, 0]
        ey = ends[i, 1]
        ez = ends[i, 2]
        dx = ex - sx
        dy = ey - sy
        dz = ez - sz
        ix = int(math.floor(sx))
        iy = int(math.floor(sy))
        iz = int(math.floor(sz))
        jx = int(math.floor(ex))
        jy = int(math.floor(ey))
        jz = int(math.floor(ez))
        start_in = ix >= 0 and iy >= 0 and iz >= 0 and ix < nx and iy < ny and iz < nz
        end_in = jx >= 0 and jy >= 0 and jz >= 0 and jx < nx and jy < ny and jz < nz
        extra = 0
        if not (start_in and end_in):
            # slab clipping of the segment sensor -> end to the box [0, n] (grid units)
            t0 = 0.0
            t1 = 1.0
            ok = True
            for a in range(3):
                if a == 0:
                    p0, d, hi = sx, dx, float(nx)
                elif a == 1:
                    p0, d, hi = sy, dy, float(ny)
                else:
                    p0, d, hi = sz, dz, float(nz)
                if d == 0.0:
                    if p0 < 0.0 or p0 >= hi:
                        ok = False
                else:
                    ta = (0.0 - p0) / d
                    tb = (hi - p0) / d
                    if ta > tb:
                        ta, tb = tb, ta
                    if ta > t0:
                        t0 = ta
                    if tb < t1:
                        t1 = tb
            if not ok or t0 >= t1:
                continue
            if not start_in:
                ix = min(max(int(math.floor(sx + dx * t0)), 0), nx - 1)
                iy = min(max(int(math.floor(sy + dy * t0)), 0), ny - 1)
                iz = min(max(int(math.floor(sz + dz * t0)), 0), nz - 1)
            if not end_in:
                # the ray leaves the grid: its last cell inside is free too
                jx = min(max(int(math.floor(sx + dx * t1)), 0), nx - 1)
                jy = min(max(int(math.floor(sy + dy * t1)), 0), ny - 1)
                jz = min(max(int(math.floor(sz + dz * t1)), 0), nz - 1)
                extra = 1
        big = 1e300
        tmx = ((ix + (1 if dx > 0 else 0)) - sx) / dx if dx != 0.0 else big
        tmy = ((iy + (1 if dy > 0 else 0)) - sy) / dy if dy != 0.0 else big
        tmz = ((iz + (1 if dz > 0 else 0)) - sz) / dz if dz != 0.0 else big
        tdx = abs(1.0 / dx) if dx != 0.0 else big
        tdy = abs(1.0 / dy) if dy != 0.0 else big
        tdz = abs(1.0 / dz) if dz != 0.0 else big
        stx = 1 if dx > 0 else -1
        sty = 1 if dy > 0 else -1
        stz = 1 if dz > 0 else -1
        lx = ix - wx0
        ly = iy - wy0
        lz = iz - wz0
        steps = abs(jx - ix) + abs(jy - iy) + abs(jz - iz) + extra
        for _ in range(steps):
            if lx < 0 or ly < 0 or lz < 0 or lx >= wx or ly >= wy or lz >= wz:
                break
            lc = (lx * wy + ly) * wz + lz
            if seen[lc] == 0:
                seen[lc] = 1
            if tmx < tmy:
                if tmx < tmz:
                    tmx += tdx
                    lx += stx
                else:
                    tmz += tdz
                    lz += stz
            elif tmy < tmz:
                tmy += tdy
                ly += sty
            else:
                tmz += tdz
                lz += stz
    # pass 3: apply the updates in memory order (the window's rows are contiguous in the grid)
    n_changed = 0
    n_free = 0
    n_hits = 0
    lc = 0
    for a in range(wx):
        for b in range(wy):
            g = ((a + wx0) * ny + (b + wy0)) * nz + wz0
            for _ in range(wz):
                m = seen[lc]
                if m == 1:
                    n_free += 1
                    n_changed = _update(flat, g, l_miss, l_min, l_max, thres, changed, n_changed)
                elif m == 2:
                    n_hits += 1
                    n_changed = _update(flat, g, l_hit, l_min, l_max, thres, changed, n_changed)
                lc += 1
                g += 1
    return n_changed, n_free, n_hits


@numba.njit(cache=True, nogil=True)
def lookup(
    grid: npt.NDArray[np.float32],
    origin_grid_m: npt.NDArray[np.float64],
    resolution_m: float,
    points_m: npt.NDArray[np.float64],
    outside: float,
) -> npt.NDArray[np.float32]:
    """Values of ``grid`` at the cells holding ``points_m`` (N, 3); ``outside`` off the grid."""
    nx, ny, nz = grid.shape
    inv = 1.0 / resolution_m
    n = points_m.shape[0]
    out = np.empty(n, np.float32)
    for i in range(n):
        fx = (points_m[i, 0] - origin_grid_m[0]) * inv
        fy = (points_m[i, 1] - origin_grid_m[1]) * inv
        fz = (points_m[i, 2] - origin_grid_m[2]) * inv
        if not (math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)):
            out[i] = outside
            continue
        ix = int(math.floor(fx))
        iy = int(math.floor(fy))
        iz = int(math.floor(fz))
        if ix < 0 or iy < 0 or iz < 0 or ix >= nx or iy >= ny or iz >= nz:
            out[i] = outside
        else:
            out[i] = grid[ix, iy, iz]
    return out

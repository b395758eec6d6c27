"""Numba kernels of the occupancy map: scan insertion by ray casting and batched look-ups.

The grid is a dense ``float32`` array of log-odds with NaN marking never-observed (unknown)
cells. A scan is inserted the way OctoMap's ``insertPointCloud`` does it: every cell a ray
crosses on its way from the sensor to the end point is a *miss*, the end-point cell a *hit*,
each cell updated at most once per scan and hits winning over misses; rays longer than the
maximum range are cut at it and then only mark free space. Log-odds are clamped (OctoMap's
``clamping_thres_min/max``) so the map stays updatable.

Traversal: the cells of the Amanatides-Woo voxel walk, generated per axis instead of step by
step. The walk enters a new cell at every crossing of a grid plane; the crossings of the planes
normal to one axis are an arithmetic sequence in the ray parameter, and the cell entered there
has that axis' next index and the floors of the other two coordinates. Three branch-free loops
(one per axis) thus mark the same cells as the walk without its per-step choice of the axis,
an unpredictable branch. Marks go to two per-scan uint8 windows (free, hit) spanning the rays'
bounding box, written with plain stores, and are applied to the grid in memory order at the
end. With ``discretize`` (OctoMap's option of the same name)
end points are moved to their cell centres and one ray is cast per end cell.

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


@numba.njit(cache=True, nogil=True, inline="always")
def _mark_crossings(
    free: npt.NDArray[np.uint8],
    n_cross: int,
    t_first: float,
    t_step: float,
    ia: int,
    step_a: int,
    sb: float,
    db: float,
    sc: float,
    dc: float,
    n_a: int,
    n_b: int,
    n_c: int,
    stride_a: int,
    stride_b: int,
    stride_c: int,
) -> None:
    """Mark free the cells a ray enters through its ``n_cross`` crossings of planes normal to
    axis a (parameters ``t_first + p * t_step`` along the ray); the other two cell indices
    are the floors of the ray's coordinates there. All indices are window-relative; ``ia`` is
    the start cell's index on axis a. Branch-light: no per-step choice of the axis."""
    # floor by truncation of a shifted positive value (window coordinates are > -1)
    fb = sb + 1024.0
    fc = sc + 1024.0
    ca = ia
    for p in range(n_cross):
        t = t_first + p * t_step
        ca += step_a
        cb = int(fb + db * t) - 1024
        cc = int(fc + dc * t) - 1024
        if (ca | cb | cc) < 0 or ca >= n_a or cb >= n_b or cc >= n_c:
            continue
        free[ca * stride_a + cb * stride_b + cc * stride_c] = 1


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
    discretize: bool,
) -> tuple[int, int, int, int]:
    """Insert one scan; returns (changed-label count, cells missed, cells hit, rays cast).

    ``logodds`` is the C-contiguous 3D grid. ``changed`` receives the flat indices of cells
    whose label changed and must hold one entry per cell the scan can touch. Per-scan marks
    live in two small uint8 windows (free, hit) spanning the rays' bounding box
    (cache-resident), so every cell is updated once per scan. ``max_range_m <= 0`` means no
    range limit. With ``discretize`` every end point is first moved to the centre of its cell
    and rays to an end cell already cast are skipped (OctoMap's ``discretize`` option).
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
        if not (math.isfinite(ex) and math.isfinite(ey) and math.isfinite(ez)):
            continue
        if discretize:
            ex = math.floor(ex) + 0.5
            ey = math.floor(ey) + 0.5
            ez = math.floor(ez) + 0.5
        dx = ex - sx
        dy = ey - sy
        dz = ez - sz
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
        return 0, 0, 0, 0
    free = np.zeros(wx * wy * wz, np.uint8)
    hit = np.zeros(wx * wy * wz, np.uint8)
    # pass 1: end-point cells of the rays within range (hits win over misses)
    for i in range(n):
        if keep[i] != 2:
            continue
        ix = int(math.floor(ends[i, 0]))
        iy = int(math.floor(ends[i, 1]))
        iz = int(math.floor(ends[i, 2]))
        if ix < 0 or iy < 0 or iz < 0 or ix >= nx or iy >= ny or iz >= nz:
            continue
        lc = ((ix - wx0) * wy + (iy - wy0)) * wz + (iz - wz0)
        if discretize and hit[lc]:
            keep[i] = 0  # the same ray was cast already
        hit[lc] = 1
    # pass 2: free cells along every ray, clipped to the grid box; a ray's end cell excluded
    # unless the ray leaves the grid (its last cell inside is then free)
    n_cast = 0
    big = 1e300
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
        extra = False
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
                jx = min(max(int(math.floor(sx + dx * t1)), 0), nx - 1)
                jy = min(max(int(math.floor(sy + dy * t1)), 0), ny - 1)
                jz = min(max(int(math.floor(sz + dz * t1)), 0), nz - 1)
                extra = True
        n_cast += 1
        # the end cell is not free unless the ray leaves the grid: keep its mark as it was
        skip = -1 if extra else ((jx - wx0) * wy + (jy - wy0)) * wz + (jz - wz0)
        kept = free[skip] if skip >= 0 else 0
        free[((ix - wx0) * wy + (iy - wy0)) * wz + (iz - wz0)] = 1
        stx = 1 if dx > 0 else -1
        sty = 1 if dy > 0 else -1
        stz = 1 if dz > 0 else -1
        # parameter of the first plane crossing on each axis, and between crossings
        rx = 1.0 / dx if dx != 0.0 else big
        ry = 1.0 / dy if dy != 0.0 else big
        rz = 1.0 / dz if dz != 0.0 else big
        tmx = ((ix + (1 if dx > 0 else 0)) - sx) * rx
        tmy = ((iy + (1 if dy > 0 else 0)) - sy) * ry
        tmz = ((iz + (1 if dz > 0 else 0)) - sz) * rz
        # window-relative start cell and sensor
        ax, ay, az = ix - wx0, iy - wy0, iz - wz0
        vx, vy, vz = sx - wx0, sy - wy0, sz - wz0
        s_x = wy * wz
        _mark_crossings(free, abs(jx - ix), tmx, abs(rx), ax, stx, vy, dy, vz, dz,
                        wx, wy, wz, s_x, wz, 1)
        _mark_crossings(free, abs(jy - iy), tmy, abs(ry), ay, sty, vx, dx, vz, dz,
                        wy, wx, wz, wz, s_x, 1)
        _mark_crossings(free, abs(jz - iz), tmz, abs(rz), az, stz, vx, dx, vy, dy,
                        wz, wx, wy, 1, s_x, wz)
        if skip >= 0:
            free[skip] = kept
    # pass 3: apply the updates in memory order (the window's rows are contiguous in the grid)
    n_changed = 0
    n_free = 0
    n_hits = 0
    lc = 0
    for a in range(wx):
        for b in range(wy):
            g = ((a + wx0) * ny + (b + wy0)) * nz + wz0
            for _ in range(wz):
                if hit[lc]:
                    n_hits += 1
                    n_changed = _update(flat, g, l_hit, l_min, l_max, thres, changed, n_changed)
                elif free[lc]:
                    n_free += 1
                    n_changed = _update(flat, g, l_miss, l_min, l_max, thres, changed, n_changed)
                lc += 1
                g += 1
    return n_changed, n_free, n_hits, n_cast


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

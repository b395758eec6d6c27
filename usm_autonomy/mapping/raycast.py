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
has that axis' next index and the floors of the other two coordinates. Three loops (one per
axis) thus mark the same cells as the walk without its per-step choice of the axis, an
unpredictable branch; the end cell, entered at the last crossing of all, is left out by
dropping that crossing. Rays are set up in blocks by a branch-free loop the compiler
vectorises (SIMD divisions and floors for many rays at once). Marks go to two per-scan uint8
windows (free, hit) spanning the rays' bounding box within the grid plus a margin the walk
can round into, so the marking loops need no bounds checks; they are applied to the grid in
memory order at the end. With ``discretize`` (OctoMap's option of the same name) end points
are moved to their cell centres and one ray is cast per end cell.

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
def _clip_to_box(
    sx: float, sy: float, sz: float, dx: float, dy: float, dz: float, nx: int, ny: int, nz: int
) -> tuple[float, float]:
    """Slab clipping of the segment s + t d, t in [0, 1], to the box [0, n] (grid units):
    the parameter interval inside it (empty when t0 >= t1)."""
    t0 = 0.0
    t1 = 1.0
    for a in range(3):
        if a == 0:
            p0, d, hi = sx, dx, float(nx)
        elif a == 1:
            p0, d, hi = sy, dy, float(ny)
        else:
            p0, d, hi = sz, dz, float(nz)
        if d == 0.0:
            if p0 < 0.0 or p0 >= hi:
                return 1.0, 0.0
        else:
            ta = (0.0 - p0) / d
            tb = (hi - p0) / d
            if ta > tb:
                ta, tb = tb, ta
            t0 = max(t0, ta)
            t1 = min(t1, tb)
    return t0, t1


@numba.njit(cache=True, nogil=True, inline="always")
def _walk_ray(
    free: npt.NDArray[np.uint8],
    sx: float,
    sy: float,
    sz: float,
    ex: float,
    ey: float,
    ez: float,
    nx: int,
    ny: int,
    nz: int,
    wx0: int,
    wy0: int,
    wz0: int,
    wy: int,
    wz: int,
) -> int:
    """Mark free, in the window ``free``, the cells the ray from s to e crosses, clipped to
    the grid; the end cell is left out unless the ray leaves the grid (its last cell inside
    is then free). Grid units; returns 1 if the ray touched the grid, else 0. The general
    (slow) path, for rays that need clipping; ``insert_scan`` casts the others in blocks."""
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
    leaves = False
    if not (start_in and end_in):
        t0, t1 = _clip_to_box(sx, sy, sz, dx, dy, dz, nx, ny, nz)
        if t0 >= t1:
            return 0
        if not start_in:
            ix = min(max(int(math.floor(sx + dx * t0)), 0), nx - 1)
            iy = min(max(int(math.floor(sy + dy * t0)), 0), ny - 1)
            iz = min(max(int(math.floor(sz + dz * t0)), 0), nz - 1)
        if not end_in:
            jx = min(max(int(math.floor(sx + dx * t1)), 0), nx - 1)
            jy = min(max(int(math.floor(sy + dy * t1)), 0), ny - 1)
            jz = min(max(int(math.floor(sz + dz * t1)), 0), nz - 1)
            leaves = True
    cx = abs(jx - ix)
    cy = abs(jy - iy)
    cz = abs(jz - iz)
    s_x = wy * wz
    ax, ay, az = ix - wx0, iy - wy0, iz - wz0
    if cx + cy + cz == 0:
        if leaves:
            free[ax * s_x + ay * wz + az] = 1
        return 1
    big = 1e300
    rx = 1.0 / dx if dx != 0.0 else big
    ry = 1.0 / dy if dy != 0.0 else big
    rz = 1.0 / dz if dz != 0.0 else big
    tmx = ((ix + (1 if dx > 0 else 0)) - sx) * rx
    tmy = ((iy + (1 if dy > 0 else 0)) - sy) * ry
    tmz = ((iz + (1 if dz > 0 else 0)) - sz) * rz
    rx = abs(rx)
    ry = abs(ry)
    rz = abs(rz)
    if not leaves:
        cx, cy, cz = _drop_last_crossing(cx, cy, cz, tmx, tmy, tmz, rx, ry, rz)
    vx, vy, vz = sx - wx0, sy - wy0, sz - wz0  # the sensor in window coordinates
    free[ax * s_x + ay * wz + az] = 1
    _mark_crossings(free, cx, ax, 1 if dx > 0 else -1, vy + dy * tmx, dy * rx,
                    vz + dz * tmx, dz * rx, s_x, wz, 1)
    _mark_crossings(free, cy, ay, 1 if dy > 0 else -1, vx + dx * tmy, dx * ry,
                    vz + dz * tmy, dz * ry, wz, s_x, 1)
    _mark_crossings(free, cz, az, 1 if dz > 0 else -1, vx + dx * tmz, dx * rz,
                    vy + dy * tmz, dy * rz, 1, s_x, wz)
    return 1


@numba.njit(cache=True, nogil=True, inline="always")
def _drop_last_crossing(
    cx: int, cy: int, cz: int, tmx: float, tmy: float, tmz: float, rx: float, ry: float,
    rz: float,
) -> tuple[int, int, int]:
    """Crossing counts without the last crossing of all, the one that enters the end cell
    (a hit, or not free when the ray was cut at the maximum range). Branch-free."""
    lx = tmx + (cx - 1) * rx if cx > 0 else -1.0
    ly = tmy + (cy - 1) * ry if cy > 0 else -1.0
    lz = tmz + (cz - 1) * rz if cz > 0 else -1.0
    last_x = (lx >= ly) & (lx >= lz)
    last_y = (~last_x) & (ly >= lz)
    last_z = (~last_x) & (~last_y)
    return cx - int(last_x), cy - int(last_y), cz - int(last_z)


@numba.njit(cache=True, nogil=True, inline="always")
def _mark_crossings(
    free: npt.NDArray[np.uint8],
    n_cross: int,
    ca: int,
    step_a: int,
    b0: float,
    db: float,
    c0: float,
    dc: float,
    stride_a: int,
    stride_b: int,
    stride_c: int,
) -> None:
    """Mark free the cells a ray enters through its ``n_cross`` crossings of the planes normal
    to axis a: crossing p enters the cell with that axis' next index (from the start cell's
    ``ca``) and the floors of the other two coordinates there, ``b0 + p db`` and
    ``c0 + p dc`` (window units). The window has a margin around every cell a ray can reach,
    so there are no bounds checks; window coordinates are positive, so truncation is the
    floor."""
    k = ca * stride_a
    inc = step_a * stride_a
    for p in range(n_cross):  # no loop-carried floating-point chain
        k += inc
        free[np.uint64(k + int(b0 + p * db) * stride_b + int(c0 + p * dc) * stride_c)] = 1


BLOCK = 128  # rays per block of the vectorised set-up


@numba.njit(cache=True, nogil=True, error_model="numpy")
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
    live in two small uint8 windows (free, hit) spanning the rays' bounding box within the
    grid plus a margin (cache-resident), so every cell is updated once per scan.
    ``max_range_m <= 0`` means no range limit. With ``discretize`` every end point is first
    moved to the centre of its cell and rays to an end cell already cast are skipped
    (OctoMap's ``discretize`` option).

    Rays from a sensor inside the grid to an end inside it (nearly all) are cast in blocks:
    a branch-free, vectorised set-up per block (crossing counts and the first crossing of
    each axis), then the marking loops; the others take the general path ``_walk_ray``.
    """
    nx, ny, nz = logodds.shape
    flat = logodds.ravel()
    inv = 1.0 / resolution_m
    ox, oy, oz = origin_grid_m[0], origin_grid_m[1], origin_grid_m[2]
    sx = (sensor_m[0] - ox) * inv
    sy = (sensor_m[1] - oy) * inv
    sz = (sensor_m[2] - oz) * inv
    n = points_m.shape[0]
    limited = max_range_m > 0.0
    rng = max_range_m * inv
    # pass 1: ray ends in grid units, cut at the maximum range (kind 0 skip, 1 cut: free
    # space only, 2 ends in a hit), and the box they span; branch-free, so it vectorises
    end_x = np.empty(n, np.float64)
    end_y = np.empty(n, np.float64)
    end_z = np.empty(n, np.float64)
    kind = np.empty(n, np.uint8)
    lo0, lo1, lo2 = sx, sy, sz
    hi0, hi1, hi2 = sx, sy, sz
    rng2 = rng * rng if limited else np.inf
    for i in range(n):
        ex = (points_m[i, 0] - ox) * inv
        ey = (points_m[i, 1] - oy) * inv
        ez = (points_m[i, 2] - oz) * inv
        if discretize:
            ex = math.floor(ex) + 0.5
            ey = math.floor(ey) + 0.5
            ez = math.floor(ez) + 0.5
        dx = ex - sx
        dy = ey - sy
        dz = ez - sz
        ll = dx * dx + dy * dy + dz * dz
        # NaN or infinite coordinates make ll NaN or inf: no ray (comparisons are false)
        ok = (ll > 0.0) & (ll < np.inf)
        cut = ll > rng2
        f = rng / math.sqrt(ll) if cut else 1.0
        ex = sx + dx * f if ok else sx
        ey = sy + dy * f if ok else sy
        ez = sz + dz * f if ok else sz
        end_x[i] = ex
        end_y[i] = ey
        end_z[i] = ez
        kind[i] = (1 if cut else 2) if ok else 0
        lo0 = ex if ex < lo0 else lo0
        lo1 = ey if ey < lo1 else lo1
        lo2 = ez if ez < lo2 else lo2
        hi0 = ex if ex > hi0 else hi0
        hi1 = ey if ey > hi1 else hi1
        hi2 = ez if ez > hi2 else hi2
    # the window: that box within the grid (cells g0..g1), plus a margin of two cells the
    # walk may round into; window coordinate = grid coordinate - w0
    margin = 2
    gx0 = max(int(math.floor(lo0)), 0)
    gy0 = max(int(math.floor(lo1)), 0)
    gz0 = max(int(math.floor(lo2)), 0)
    gx1 = min(int(math.floor(hi0)), nx - 1)
    gy1 = min(int(math.floor(hi1)), ny - 1)
    gz1 = min(int(math.floor(hi2)), nz - 1)
    if gx1 < gx0 or gy1 < gy0 or gz1 < gz0:
        return 0, 0, 0, 0
    wx0, wy0, wz0 = gx0 - margin, gy0 - margin, gz0 - margin
    wx = gx1 - gx0 + 1 + 2 * margin
    wy = gy1 - gy0 + 1 + 2 * margin
    wz = gz1 - gz0 + 1 + 2 * margin
    s_x = wy * wz
    free = np.zeros(wx * wy * wz, np.uint8)
    hit = np.zeros(wx * wy * wz, np.uint8)
    # pass 2: per block of rays, the end cells of the rays within range (hits win over
    # misses) and the free cells along every ray
    isx = int(math.floor(sx))
    isy = int(math.floor(sy))
    isz = int(math.floor(sz))
    sensor_in = isx >= 0 and isy >= 0 and isz >= 0 and isx < nx and isy < ny and isz < nz
    vx, vy, vz = sx - wx0, sy - wy0, sz - wz0  # the sensor in window coordinates
    ax, ay, az = isx - wx0, isy - wy0, isz - wz0  # and its cell
    big = 1e300
    b_fast = np.empty(BLOCK, np.bool_)
    b_moves = np.empty(BLOCK, np.bool_)
    b_hit = np.empty(BLOCK, np.int64)  # window index of the end cell, -1 off the grid
    b_c = np.empty((3, BLOCK), np.int64)
    b_step = np.empty((3, BLOCK), np.int64)  # direction of the walk per axis, +-1
    b_0 = np.empty((6, BLOCK), np.float64)  # the other two coordinates at the first crossing
    b_d = np.empty((6, BLOCK), np.float64)  # and their change between crossings
    n_cast = 0
    for blk in range(0, n, BLOCK):
        m = min(BLOCK, n - blk)
        # set-up of the block's rays: branch-free, so it vectorises
        for q in range(m):
            ex = end_x[blk + q]
            ey = end_y[blk + q]
            ez = end_z[blk + q]
            dx = ex - sx
            dy = ey - sy
            dz = ez - sz
            fx = math.floor(ex)
            fy = math.floor(ey)
            fz = math.floor(ez)
            inside = (fx >= 0.0) & (fy >= 0.0) & (fz >= 0.0) & (fx < nx) & (fy < ny) & (fz < nz)
            b_fast[q] = inside & sensor_in
            b_hit[q] = int((fx - wx0) * s_x + (fy - wy0) * wz + (fz - wz0)) if inside else -1
            cx = int(abs(fx - isx)) if inside else 0
            cy = int(abs(fy - isy)) if inside else 0
            cz = int(abs(fz - isz)) if inside else 0
            rx = abs(1.0 / dx) if dx != 0.0 else big
            ry = abs(1.0 / dy) if dy != 0.0 else big
            rz = abs(1.0 / dz) if dz != 0.0 else big
            tmx = (isx + 1 - sx) * rx if dx > 0.0 else (sx - isx) * rx
            tmy = (isy + 1 - sy) * ry if dy > 0.0 else (sy - isy) * ry
            tmz = (isz + 1 - sz) * rz if dz > 0.0 else (sz - isz) * rz
            b_moves[q] = cx + cy + cz > 0  # the ray leaves the sensor's cell
            cx, cy, cz = _drop_last_crossing(cx, cy, cz, tmx, tmy, tmz, rx, ry, rz)
            b_c[0, q] = cx
            b_c[1, q] = cy
            b_c[2, q] = cz
            b_step[0, q] = 1 if dx > 0.0 else -1
            b_step[1, q] = 1 if dy > 0.0 else -1
            b_step[2, q] = 1 if dz > 0.0 else -1
            b_0[0, q] = vy + dy * tmx
            b_0[1, q] = vz + dz * tmx
            b_0[2, q] = vx + dx * tmy
            b_0[3, q] = vz + dz * tmy
            b_0[4, q] = vx + dx * tmz
            b_0[5, q] = vy + dy * tmz
            b_d[0, q] = dy * rx
            b_d[1, q] = dz * rx
            b_d[2, q] = dx * ry
            b_d[3, q] = dz * ry
            b_d[4, q] = dx * rz
            b_d[5, q] = dy * rz
        for q in range(m):
            i = blk + q
            if kind[i] == 0:
                continue
            lc = b_hit[q]
            if kind[i] == 2 and lc >= 0:
                if discretize and hit[lc]:
                    continue  # a ray to this end cell was cast already
                hit[lc] = 1
            if not b_fast[q]:
                n_cast += _walk_ray(free, sx, sy, sz, end_x[i], end_y[i], end_z[i],
                                    nx, ny, nz, wx0, wy0, wz0, wy, wz)
                continue
            n_cast += 1
            if not b_moves[q]:
                continue
            free[ax * s_x + ay * wz + az] = 1
            cx = b_c[0, q]
            cy = b_c[1, q]
            cz = b_c[2, q]
            _mark_crossings(free, cx, ax, b_step[0, q], b_0[0, q], b_d[0, q], b_0[1, q],
                            b_d[1, q], s_x, wz, 1)
            _mark_crossings(free, cy, ay, b_step[1, q], b_0[2, q], b_d[2, q], b_0[3, q],
                            b_d[3, q], wz, s_x, 1)
            _mark_crossings(free, cz, az, b_step[2, q], b_0[4, q], b_d[4, q], b_0[5, q],
                            b_d[5, q], 1, s_x, wz)
    # pass 3: apply the updates in memory order (the window's rows are contiguous in the grid)
    n_changed = 0
    n_free = 0
    n_hits = 0
    for a in range(margin, wx - margin):
        for b in range(margin, wy - margin):
            g = ((a + wx0) * ny + (b + wy0)) * nz + gz0
            lc = a * s_x + b * wz + margin
            for _ in range(wz - 2 * margin):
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

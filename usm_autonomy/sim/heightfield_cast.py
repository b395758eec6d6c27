"""Ray casting a seabed height field: safe marching, Newton refinement, coarse-to-fine levels.

The seabed is a bilinear height field (depth positive down). A ray hits it where the clearance
c(t) = H(x(t), y(t)) - z(t) first becomes negative.

- ``march``: safe stepping for a Lipschitz surface. c shrinks at most at rate G |d_xy| + d_z
  (G the largest slope within one block of the current block), so a step of c / (G |d_xy| +
  d_z), never longer than one block, cannot pass through the surface; a floor on the step
  length (1 cm + 0.6 % of range) bounds the cost, and a bracketed false-position step
  refines the crossing.
- ``newton``: from a predicted range, Newton iterations on c(t) with the bilinear gradient,
  accepted only inside a bracket around the prediction.
- ``seed_level`` / ``refine_level``: every 16th pixel marches from the camera; every 8th and
  every 4th pixel refine the range interpolated harmonically (1/t is near-linear over a
  plane) from the level above, marching only where the four parents are not near-planar.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["FAST_MATH", "hf_height", "hf_eval", "newton", "march", "seed_level", "refine_level"]

#: fast-math flags of the simulator's kernels, without 'nnan'/'ninf': they use inf as 'no hit'
FAST_MATH = {"nsz", "arcp", "contract", "afn", "reassoc"}


@numba.njit(cache=True, nogil=True, inline="always")
def hf_height(hf, x0, y0, inv_cell, x, y):
    """Bilinear seabed depth at (x, y), the edge value continuing outside the grid."""
    ny, nx = hf.shape
    fx = (x - x0) * inv_cell
    fy = (y - y0) * inv_cell
    if fx < 0.0:
        fx = 0.0
    if fy < 0.0:
        fy = 0.0
    if fx > nx - 1.0001:
        fx = nx - 1.0001
    if fy > ny - 1.0001:
        fy = ny - 1.0001
    ix = int(fx)
    iy = int(fy)
    tx = fx - ix
    ty = fy - iy
    a = hf[iy, ix] + tx * (hf[iy, ix + 1] - hf[iy, ix])
    b = hf[iy + 1, ix] + tx * (hf[iy + 1, ix + 1] - hf[iy + 1, ix])
    return a + ty * (b - a)


@numba.njit(cache=True, nogil=True, inline="always")
def hf_eval(hf, x0, y0, inv_cell, x, y):
    """Bilinear height and its gradient (d/dx, d/dy) at (x, y)."""
    ny, nx = hf.shape
    fx = (x - x0) * inv_cell
    fy = (y - y0) * inv_cell
    if fx < 0.0:
        fx = 0.0
    if fy < 0.0:
        fy = 0.0
    if fx > nx - 1.0001:
        fx = nx - 1.0001
    if fy > ny - 1.0001:
        fy = ny - 1.0001
    ix = int(fx)
    iy = int(fy)
    tx = fx - ix
    ty = fy - iy
    h00 = hf[iy, ix]
    h01 = hf[iy, ix + 1]
    h10 = hf[iy + 1, ix]
    h11 = hf[iy + 1, ix + 1]
    a = h00 + tx * (h01 - h00)
    b = h10 + tx * (h11 - h10)
    gx = ((1.0 - ty) * (h01 - h00) + ty * (h11 - h10)) * inv_cell
    gy = (b - a) * inv_cell
    return a + ty * (b - a), gx, gy


@numba.njit(cache=True, nogil=True, inline="always")
def newton(hf, meta, ox, oy, oz, dx, dy, dz, tp, t_lo, t_hi):
    """Newton iterations on c(t) = H(x(t), y(t)) - z(t) from a predicted hit ``tp``.

    Converged roots inside [t_lo, t_hi] are returned; otherwise inf (the caller then marches).
    """
    x0 = meta[0]
    y0 = meta[1]
    inv_cell = 1.0 / meta[2]
    t = tp
    for _ in range(3):
        h, gx, gy = hf_eval(hf, x0, y0, inv_cell, ox + t * dx, oy + t * dy)
        c = h - (oz + t * dz)
        dcdt = gx * dx + gy * dy - dz
        if dcdt > -1e-3:
            return np.inf
        step = c / dcdt
        t = t - step
        if t < t_lo or t > t_hi:
            return np.inf
        # Newton's error after a step of s is ~ kappa s^2: below 1e-4 m for these steps
        if abs(step) < 0.01 + 0.003 * t:
            return t
    return np.inf


@numba.njit(cache=True, nogil=True)  # not inlined: four call sites, compile time
def march(hf, meta, slope_grid, ox, oy, oz, dx, dy, dz, t_start, t_end):
    """Nearest t in [t_start, t_end] where the ray goes below the seabed, or inf.

    Steps are safe for a Lipschitz height field: the clearance c above the seabed shrinks at
    most at rate G |d_xy| + d_z, with G the largest slope within one block of the current block
    (``slope_grid[..., 0]``, blocks of ``meta[7]`` cells), and a step never exceeds one block
    length. Where the ray stays above the block's shallowest node (``slope_grid[..., 1]``, a
    one-level min-depth map: the bilinear surface never rises above its nodes) until it leaves
    the block, it skips to the block's exit in one step.
    """
    x0 = meta[0]
    y0 = meta[1]
    inv_cell = 1.0 / meta[2]
    hmin = meta[3]
    hmax = meta[4]
    blk_m = meta[2] * meta[7]
    inv_block = 1.0 / blk_m
    t = t_start
    # clip to the slab hmin <= z <= hmax
    if dz > 1e-9:
        t_in = (hmin - oz) / dz
        t_out = (hmax - oz) / dz
        if t_in > t:
            t = t_in
        if t_out < t_end:
            t_end = t_out + 1e-3
    elif dz < -1e-9:
        t_out = (hmin - oz) / dz
        if t_out < t_end:
            t_end = t_out
        if oz < hmin:
            return np.inf
    elif oz < hmin:
        return np.inf
    if t >= t_end:
        return np.inf
    dxy = math.sqrt(dx * dx + dy * dy)
    dzp = max(dz, 0.0) + 1e-6
    max_step = meta[2] * meta[7] / max(dxy, 1e-6)
    nby = slope_grid.shape[0]
    nbx = slope_grid.shape[1]
    t_prev = t
    c_prev = 0.0
    for _ in range(256):
        z = oz + t * dz
        c = hf_height(hf, x0, y0, inv_cell, ox + t * dx, oy + t * dy) - z
        if c <= 0.0:
            if t == t_prev:
                return t
            # bracketed: one false-position refinement, then the final secant
            lo = t_prev
            hi = t
            c_lo = c_prev
            c_hi = c
            for _k in range(1):
                mid = lo + (hi - lo) * c_lo / (c_lo - c_hi)
                cm = hf_height(hf, x0, y0, inv_cell, ox + mid * dx, oy + mid * dy) - (
                    oz + mid * dz
                )
                if cm <= 0.0:
                    hi = mid
                    c_hi = cm
                else:
                    lo = mid
                    c_lo = cm
            return lo + (hi - lo) * c_lo / (c_lo - c_hi)
        if t >= t_end:
            return np.inf
        fbx = (ox + t * dx - x0) * inv_block
        fby = (oy + t * dy - y0) * inv_block
        bx = min(max(int(fbx), 0), nbx - 1)
        by = min(max(int(fby), 0), nby - 1)
        if fbx >= 0.0 and fby >= 0.0 and fbx < nbx and fby < nby:
            # min-depth skip: above the block's shallowest node all the way to its exit
            te = np.inf
            if dx > 1e-12:
                te = (x0 + (bx + 1) * blk_m - ox) / dx
            elif dx < -1e-12:
                te = (x0 + bx * blk_m - ox) / dx
            if dy > 1e-12:
                te = min(te, (y0 + (by + 1) * blk_m - oy) / dy)
            elif dy < -1e-12:
                te = min(te, (y0 + by * blk_m - oy) / dy)
            z_deep = oz + (te if dz > 0.0 else t) * dz
            if z_deep < slope_grid[by, bx, 1]:
                t = max(te, t) + 1e-6
                if t > t_end:
                    t = t_end
                t_prev = t  # no crossing before t: a hit at the next sample is at t
                c_prev = 0.0
                continue
        step = c / (slope_grid[by, bx, 0] * dxy + dzp)
        if step > max_step:
            step = max_step
        min_step = 0.01 + 0.006 * t
        if step < min_step:
            step = min_step
        t_prev = t
        c_prev = c
        t = t + step
        if t > t_end:
            t = t_end
    return np.inf


@numba.njit(cache=True, nogil=True, fastmath=FAST_MATH)
def seed_level(rays, R_wc, ox, oy, oz, hf, hf_meta, hf_slope, stride, max_range):
    """Range to the seabed of every ``stride``-th pixel by safe marching from the camera."""
    H = rays.shape[0]
    W = rays.shape[1]
    n_v = (H - 1 + stride - 1) // stride + 1
    n_u = (W - 1 + stride - 1) // stride + 1
    out = np.full((n_v, n_u), np.inf)
    for i in range(n_v):
        v = min(i * stride, H - 1)
        for j in range(n_u):
            u = min(j * stride, W - 1)
            rx = rays[v, u, 0]
            ry = rays[v, u, 1]
            rz = rays[v, u, 2]
            dx = R_wc[0, 0] * rx + R_wc[0, 1] * ry + R_wc[0, 2] * rz
            dy = R_wc[1, 0] * rx + R_wc[1, 1] * ry + R_wc[1, 2] * rz
            dz = R_wc[2, 0] * rx + R_wc[2, 1] * ry + R_wc[2, 2] * rz
            out[i, j] = march(hf, hf_meta, hf_slope, ox, oy, oz, dx, dy, dz, 0.0, max_range)
    return out


@numba.njit(cache=True, nogil=True, fastmath=FAST_MATH)
def refine_level(rays, R_wc, ox, oy, oz, hf, hf_meta, hf_slope, parent, stride, max_range):
    """Range of every ``stride``-th pixel from the ``2 stride`` level ``parent``.

    Where the four parents lie on a near-plane (1/t bilinear within 6 %), Newton refines the
    harmonic interpolation; elsewhere the ray marches from just before the nearest parent hit.
    Where all four parents miss, the ray counts as a miss (features narrower than 2 strides
    between missing rays are lost).
    """
    H = rays.shape[0]
    W = rays.shape[1]
    n_v = (H - 1 + stride - 1) // stride + 1
    n_u = (W - 1 + stride - 1) // stride + 1
    pv = parent.shape[0]
    pu = parent.shape[1]
    out = np.full((n_v, n_u), np.inf)
    for ci in range(n_v):
        v = min(ci * stride, H - 1)
        si0 = min(ci // 2, pv - 1)
        si1 = min(si0 + 1, pv - 1)
        fv = 0.5 * (ci - 2 * si0)
        for cj in range(n_u):
            u = min(cj * stride, W - 1)
            sj0 = min(cj // 2, pu - 1)
            sj1 = min(sj0 + 1, pu - 1)
            s00 = parent[si0, sj0]
            s01 = parent[si0, sj1]
            s10 = parent[si1, sj0]
            s11 = parent[si1, sj1]
            smin = min(min(s00, s01), min(s10, s11))
            if smin == np.inf:
                continue
            rx = rays[v, u, 0]
            ry = rays[v, u, 1]
            rz = rays[v, u, 2]
            dx = R_wc[0, 0] * rx + R_wc[0, 1] * ry + R_wc[0, 2] * rz
            dy = R_wc[1, 0] * rx + R_wc[1, 1] * ry + R_wc[1, 2] * rz
            dz = R_wc[2, 0] * rx + R_wc[2, 1] * ry + R_wc[2, 2] * rz
            smax = max(max(s00, s01), max(s10, s11))
            tc = np.inf
            if smax < np.inf and abs(1.0 / s00 + 1.0 / s11 - 1.0 / s01 - 1.0 / s10) < (
                0.06 / smin
            ):
                fu = 0.5 * (cj - 2 * sj0)
                it_ = ((1.0 - fv) * ((1.0 - fu) / s00 + fu / s01)
                       + fv * ((1.0 - fu) / s10 + fu / s11))
                tc = newton(hf, hf_meta, ox, oy, oz, dx, dy, dz, 1.0 / it_, 0.8 * smin,
                             1.2 * smax)
            if tc == np.inf:
                ts0 = smin * 0.97 - 0.02
                if ts0 < 0.0:
                    ts0 = 0.0
                tc = march(hf, hf_meta, hf_slope, ox, oy, oz, dx, dy, dz, ts0, max_range)
            out[ci, cj] = tc
    return out

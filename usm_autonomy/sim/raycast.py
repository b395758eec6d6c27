"""Numba ray caster: height field + analytic primitives + underwater image formation per pixel.

One kernel, :func:`cast_frame`, renders one camera: it culls primitives per 16 x 16 pixel tile,
ray-marches the seabed height field coarse-to-fine (rays of every 16th pixel march from the
camera; every 8th, every 4th and finally every pixel refine the range interpolated from the
level above with Newton steps, marching only where the surface is not smooth), intersects
cylinders, spheres, oriented boxes, the pool's inverted box and the docking-entrance portals,
shades the nearest hit and applies the revised formation model (detection.md section 6):

    J_c  = albedo_c (E_day,c caustic + E_lamp,c)
    I_c  = J_c exp(-beta^D_c z) + B_c (1 - exp(-beta^B_c z)) + lamp backscatter,

with E_day,c = E_0 exp(-K_d,c depth) (ambient + (1 - ambient) max(0, n . up)) and the lamp a
spot light with cone and inverse-square falloff attenuated over the lamp-object path. Outputs are
linear radiance (before the camera's response), z-depth in the camera frame and the instance
label of each pixel.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from usm_autonomy.sim.heightfield_cast import (
    FAST_MATH,
    march,
    newton,
    refine_level,
    seed_level,
)
from usm_autonomy.sim.textures import mip_level, sample_caustic, sample_texture

__all__ = [
    "cast_frame", "encode_signal", "encode_pixel", "bin_snow", "snow_at", "tile_size", "OPT",
    "OPTICS_LEN", "TILE_PX", "TILE_MAX", "LUT_STEP",
]

TILE_PX = 16
TILE_MAX = 48
COARSE = 4

#: indices into the optics parameter vector of :func:`cast_frame`
OPT = {
    "beta_d": 0,
    "beta_b": 3,
    "k_d": 6,
    "veil": 9,
    "e0": 12,
    "ambient": 13,
    "caustics": 14,
    "time": 15,
    "lamp_power": 16,
    "lamp_cos_outer": 17,
    "lamp_cos_inner": 18,
    "lamp_pos": 19,
    "lamp_axis": 22,
    "max_range": 25,
    "exposure": 26,
    "lamp_backscatter": 27,
    "focal_px": 28,
    "sky": 29,
    "lut_per_m": 30,
}
OPTICS_LEN = 32


@numba.njit(cache=True, nogil=True, inline="always")
def _hit_prim(row, ox, oy, oz, dx, dy, dz):
    """Ray parameter of the first hit with a primitive row (inf if none)."""
    kind = int(row[0])
    if kind == 0:  # cylinder, open ended
        ax = row[6] - row[3]
        ay = row[7] - row[4]
        az = row[8] - row[5]
        L = math.sqrt(ax * ax + ay * ay + az * az)
        ax /= L
        ay /= L
        az /= L
        wx = ox - row[3]
        wy = oy - row[4]
        wz = oz - row[5]
        dd = dx * ax + dy * ay + dz * az
        wd = wx * ax + wy * ay + wz * az
        px = dx - dd * ax
        py = dy - dd * ay
        pz = dz - dd * az
        qx = wx - wd * ax
        qy = wy - wd * ay
        qz = wz - wd * az
        a = px * px + py * py + pz * pz
        if a < 1e-12:
            return np.inf
        b = 2.0 * (px * qx + py * qy + pz * qz)
        c = qx * qx + qy * qy + qz * qz - row[9] * row[9]
        disc = b * b - 4.0 * a * c
        if disc < 0.0 or c < 0.0:
            return np.inf
        sq = math.sqrt(disc)
        t = (-b - sq) / (2.0 * a)
        if t <= 1e-4:
            return np.inf
        s = wd + t * dd
        if s < 0.0 or s > L:
            return np.inf
        return t
    if kind == 1:  # sphere
        wx = ox - row[3]
        wy = oy - row[4]
        wz = oz - row[5]
        b = wx * dx + wy * dy + wz * dz
        c = wx * wx + wy * wy + wz * wz - row[9] * row[9]
        if c < 0.0:
            return np.inf
        disc = b * b - c
        if disc < 0.0:
            return np.inf
        t = -b - math.sqrt(disc)
        return t if t > 1e-4 else np.inf
    if kind == 2:  # oriented box (yaw about z)
        cs = row[9]
        sn = row[10]
        wx = ox - row[3]
        wy = oy - row[4]
        lo_x = cs * wx + sn * wy
        lo_y = -sn * wx + cs * wy
        lo_z = oz - row[5]
        ld_x = cs * dx + sn * dy
        ld_y = -sn * dx + cs * dy
        ld_z = dz
        tn = -np.inf
        tf = np.inf
        for k in range(3):
            if k == 0:
                o_ = lo_x
                d_ = ld_x
            elif k == 1:
                o_ = lo_y
                d_ = ld_y
            else:
                o_ = lo_z
                d_ = ld_z
            h = row[6 + k]
            if abs(d_) < 1e-12:
                if o_ < -h or o_ > h:
                    return np.inf
                continue
            t1 = (-h - o_) / d_
            t2 = (h - o_) / d_
            if t1 > t2:
                t1, t2 = t2, t1
            if t1 > tn:
                tn = t1
            if t2 < tf:
                tf = t2
            if tn > tf:
                return np.inf
        if tn <= 1e-4:
            return np.inf
        return tn
    # portal: quad with centre, normal, u axis, half sizes
    nx = row[6]
    ny = row[7]
    nz = row[8]
    den = dx * nx + dy * ny + dz * nz
    if abs(den) < 1e-9:
        return np.inf
    t = ((row[3] - ox) * nx + (row[4] - oy) * ny + (row[5] - oz) * nz) / den
    if t <= 1e-4:
        return np.inf
    px = ox + t * dx - row[3]
    py = oy + t * dy - row[4]
    pz = oz + t * dz - row[5]
    ux = row[11]
    uy = row[12]
    uz = row[13]
    pu = px * ux + py * uy + pz * uz
    vx = ny * uz - nz * uy
    vy = nz * ux - nx * uz
    vz = nx * uy - ny * ux
    pv = px * vx + py * vy + pz * vz
    if abs(pu) > row[9] or abs(pv) > row[10]:
        return np.inf
    return t


LUT_STEP = 16.0  # entries per DN of the noise and gamma tables


@numba.njit(cache=True, nogil=True, inline="always")
def encode_signal(x, n, sigma_lut, gamma_lut):
    """Linear signal (1.0 = full scale) to a gamma-encoded DN with photon and read noise.

    ``sigma_lut`` and ``gamma_lut`` are tabulated at LUT_STEP entries per DN (4097 entries);
    ``gamma_lut`` maps 0 DN to 0 and 255 DN to 255, so clamping the noisy signal to [0, 255]
    before the look-up saturates it. Written without branches (clamps as min/max): the
    encoding of a whole image runs about 1.5x faster than with early returns.
    """
    s = max(x * 255.0, 0.0)
    i = min(int(s * LUT_STEP), 4095)
    s = min(max(s + sigma_lut[i] * n, 0.0), 255.0)
    return gamma_lut[int(s * LUT_STEP)]


@numba.njit(cache=True, nogil=True, inline="always")
def encode_pixel(out_img, v, u, r, g, b, gain, noise, nidx, sigma_lut, gamma_lut, mono):
    """Gain, noise (three draws from ``noise`` at ``nidx``, wrapping), gamma and quantisation of
    one pixel into ``out_img[v, u]`` (grey from the encoded RGB when ``mono``); returns the next
    noise index."""
    if nidx + 3 > noise.shape[0]:
        nidx = 0
    e_r = encode_signal(r * gain, noise[nidx], sigma_lut, gamma_lut)
    e_g = encode_signal(g * gain, noise[nidx + 1], sigma_lut, gamma_lut)
    e_b = encode_signal(b * gain, noise[nidx + 2], sigma_lut, gamma_lut)
    if mono:
        out_img[v, u, 0] = np.uint8(min(0.299 * e_r + 0.587 * e_g + 0.114 * e_b + 0.5, 255.0))
    else:
        out_img[v, u, 0] = np.uint8(min(e_r + 0.5, 255.0))
        out_img[v, u, 1] = np.uint8(min(e_g + 0.5, 255.0))
        out_img[v, u, 2] = np.uint8(min(e_b + 0.5, 255.0))
    return nidx + 3


@numba.njit(cache=True, nogil=True)
def tile_size(W):
    """Pixels per side of the culling / marine-snow tiles: 16 px at 644 columns (the tiles keep
    their angular size when the resolution changes)."""
    return max(4, (TILE_PX * W + 322) // 644)


@numba.njit(cache=True, nogil=True)
def bin_snow(snow, tile, ntx, nty):
    """Marine-snow particles (rows u, v, radius px, depth, r, g, b) binned to the tiles their
    discs touch: (count per tile, particle indices per tile)."""
    snow_n = np.zeros(ntx * nty, np.int64)
    snow_items = np.empty((ntx * nty, TILE_MAX), np.int64)
    for k in range(snow.shape[0]):
        reach = 2.0 * snow[k, 2] + 1.0
        tx0 = max(int((snow[k, 0] - reach) // tile), 0)
        tx1 = min(int((snow[k, 0] + reach) // tile), ntx - 1)
        ty0 = max(int((snow[k, 1] - reach) // tile), 0)
        ty1 = min(int((snow[k, 1] + reach) // tile), nty - 1)
        for ty in range(ty0, ty1 + 1):
            for tx in range(tx0, tx1 + 1):
                kk = ty * ntx + tx
                if snow_n[kk] < TILE_MAX:
                    snow_items[kk, snow_n[kk]] = k
                    snow_n[kk] += 1
    return snow_n, snow_items


@numba.njit(cache=True, nogil=True)
def snow_at(snow, snow_n, snow_items, k_tile, u, v, d_here):
    """Radiance (r, g, b) the marine-snow discs in front of depth ``d_here`` add at (u, v)."""
    r = 0.0
    g = 0.0
    b = 0.0
    for j in range(snow_n[k_tile]):
        q = snow_items[k_tile, j]
        if snow[q, 3] >= d_here:
            continue
        d2 = ((u - snow[q, 0]) ** 2 + (v - snow[q, 1]) ** 2) / (snow[q, 2] ** 2)
        if d2 < 4.0:
            a = math.exp(-d2)
            r += a * snow[q, 4]
            g += a * snow[q, 5]
            b += a * snow[q, 6]
    return r, g, b


@numba.njit(cache=True, nogil=True, inline="always")
def _smooth(e0, e1, x):
    t = (x - e0) / (e1 - e0)
    if t < 0.0:
        t = 0.0
    if t > 1.0:
        t = 1.0
    return t * t * (3.0 - 2.0 * t)


@numba.njit(cache=True, nogil=True, fastmath=FAST_MATH)
def cast_frame(
    rays, R_wc, o_w, hf, hf_meta, hf_slope, hf_mat, seabed_rgb, room, prims, materials,
    tex_data, tex_levels, tex_info, tex_texel, caustic, lut_t, lut_z, optics, snow,
    gain, noise, noise_off, sigma_lut, gamma_lut, encode, mask, out_rgb, out_depth, out_label,
    out_img, out_scene,
):
    """Render one camera into ``out_rgb`` (H, W, 3), ``out_depth`` (H, W), ``out_label``.

    ``lut_t[i]`` (range t = i / lut_per_m): exp(-beta^D t) (3), veiling light
    B (1 - exp(-beta^B t)) (3), 1 - exp(-2 beta^B min(t, 4 m)) (3). ``lut_z[j]`` (depth
    j / lut_per_m, the last entry for anything deeper): daylight E_0 exp(-K_d depth) (3).
    ``snow`` rows are (u, v, radius px, depth, r, g, b): marine-snow discs added to the
    radiance where they are in front of the scene. With ``encode`` the camera response is
    applied in the same pass: gain, photon/read noise (``sigma_lut``, ``noise`` from
    ``noise_off``), gamma (``gamma_lut``), quantisation into ``out_img`` (H, W, 1 or 3);
    ``out_rgb`` always receives the linear radiance before the gain.

    ``mask`` (H, W) uint8 restricts the per-pixel pass to its non-zero pixels (the others are
    left untouched); an empty (0, 0) mask renders every pixel. ``out_scene`` (H, W, 3), unless
    empty (0, 0, 3), receives the radiance J leaving the hit surface towards the camera, before
    the water path (0 where nothing is hit): what a second view re-projects and then attenuates
    over its own range (:mod:`usm_autonomy.sim.view_warp`).
    """
    H = rays.shape[0]
    W = rays.shape[1]
    ox = o_w[0]
    oy = o_w[1]
    oz = o_w[2]
    max_range = optics[25]
    focal = optics[28]
    n_prim = prims.shape[0]
    # --- per-primitive pre-cull (camera frame bounding spheres) ------------------------------
    cand = np.empty(n_prim, np.int64)
    pc = np.empty((n_prim, 5))
    n_cand = 0
    for i in range(n_prim):
        wx = prims[i, 15] - ox
        wy = prims[i, 16] - oy
        wz = prims[i, 17] - oz
        cx = R_wc[0, 0] * wx + R_wc[1, 0] * wy + R_wc[2, 0] * wz
        cy = R_wc[0, 1] * wx + R_wc[1, 1] * wy + R_wc[2, 1] * wz
        cz = R_wc[0, 2] * wx + R_wc[1, 2] * wy + R_wc[2, 2] * wz
        r = prims[i, 18]
        dist = math.sqrt(cx * cx + cy * cy + cz * cz)
        if dist - r > max_range or cz < -r:
            continue
        cand[n_cand] = i
        pc[n_cand, 0] = cx / max(dist, 1e-9)
        pc[n_cand, 1] = cy / max(dist, 1e-9)
        pc[n_cand, 2] = cz / max(dist, 1e-9)
        if dist <= r * 1.02:
            pc[n_cand, 3] = -2.0  # inside the bounding sphere: visible everywhere
            pc[n_cand, 4] = 0.0
        else:
            s = r / dist
            pc[n_cand, 3] = math.sqrt(1.0 - s * s)  # cos of the angular radius
            pc[n_cand, 4] = s
        n_cand += 1
    # --- tiles: cone of rays and the candidate primitives overlapping it -------------------
    # (tiles keep their angular size when the resolution changes: 16 px at 644 columns)
    tile = tile_size(W)
    ntx = (W + tile - 1) // tile
    nty = (H + tile - 1) // tile
    tile_n = np.zeros(ntx * nty, np.int64)
    tile_items = np.empty((ntx * nty, TILE_MAX), np.int64)
    for ty in range(nty):
        for tx in range(ntx):
            u0 = tx * tile
            v0 = ty * tile
            u1 = min(u0 + tile - 1, W - 1)
            v1 = min(v0 + tile - 1, H - 1)
            ax = rays[v0, u0, 0] + rays[v0, u1, 0] + rays[v1, u0, 0] + rays[v1, u1, 0]
            ay = rays[v0, u0, 1] + rays[v0, u1, 1] + rays[v1, u0, 1] + rays[v1, u1, 1]
            az = rays[v0, u0, 2] + rays[v0, u1, 2] + rays[v1, u0, 2] + rays[v1, u1, 2]
            an = math.sqrt(ax * ax + ay * ay + az * az)
            ax /= an
            ay /= an
            az /= an
            cmin = 1.0
            for (vv, uu) in ((v0, u0), (v0, u1), (v1, u0), (v1, u1)):
                c = ax * rays[vv, uu, 0] + ay * rays[vv, uu, 1] + az * rays[vv, uu, 2]
                if c < cmin:
                    cmin = c
            cmin = cmin - 0.002  # margin for the pixels' own extent
            smin = math.sqrt(max(1.0 - cmin * cmin, 0.0))
            k = ty * ntx + tx
            cnt = 0
            for j in range(n_cand):
                ok = True
                if pc[j, 3] > -1.0:
                    # angle(axis, centre) <= tile half angle + angular radius
                    c_ang = ax * pc[j, 0] + ay * pc[j, 1] + az * pc[j, 2]
                    cos_sum = cmin * pc[j, 3] - smin * pc[j, 4]
                    if pc[j, 3] * smin + pc[j, 4] * cmin >= 1.0 or cmin < 0.0:
                        cos_sum = -1.0
                    ok = c_ang >= cos_sum
                if ok:
                    if cnt < TILE_MAX:
                        tile_items[k, cnt] = cand[j]
                    cnt += 1
            tile_n[k] = cnt
    # --- coarse height-field pass ---------------------------------------------------------
    hf_on = hf_meta[6] > 0.5
    Hc = (H - 1 + COARSE - 1) // COARSE + 1
    Wc = (W - 1 + COARSE - 1) // COARSE + 1
    coarse = np.full((Hc, Wc), np.inf)
    czinv = np.zeros((Hc, Wc))
    if hf_on:
        # 16-px rays march from the camera; 8- and 4-px rays refine the interpolated range
        s16 = seed_level(rays, R_wc, ox, oy, oz, hf, hf_meta, hf_slope, 4 * COARSE, max_range)
        s8 = refine_level(rays, R_wc, ox, oy, oz, hf, hf_meta, hf_slope, s16, 2 * COARSE,
                           max_range)
        coarse = refine_level(rays, R_wc, ox, oy, oz, hf, hf_meta, hf_slope, s8, COARSE,
                               max_range)
        for ci in range(Hc):
            v = min(ci * COARSE, H - 1)
            for cj in range(Wc):
                u = min(cj * COARSE, W - 1)
                if coarse[ci, cj] < np.inf:
                    czinv[ci, cj] = 1.0 / (coarse[ci, cj] * rays[v, u, 2])
    # --- constants --------------------------------------------------------------------------
    amb = optics[13]
    caus = optics[14]
    lp = optics[16]
    lco = optics[17]
    lci = optics[18]
    lx = optics[19]
    ly = optics[20]
    lz = optics[21]
    lax = optics[22]
    lay = optics[23]
    laz = optics[24]
    expo = optics[26]
    lbs = optics[27]
    sky = optics[29]
    room_on = room[6] > 0.5
    lut_k = optics[30]
    n_t = lut_t.shape[0]
    n_z = lut_z.shape[0]
    # --- marine snow: particles binned to the tiles their discs touch ----------------------
    snow_n, snow_items = bin_snow(snow, tile, ntx, nty)
    n_noise = noise.shape[0]
    nidx = noise_off % n_noise
    mono = out_img.shape[2] == 1
    use_mask = mask.shape[0] == H
    keep_scene = out_scene.shape[0] == H
    # --- per pixel ---------------------------------------------------------------------------
    for v in range(H):
        ci0 = v // COARSE
        ci1 = min(ci0 + 1, Hc - 1)
        for u in range(W):
            if use_mask and mask[v, u] == 0:
                continue
            rx = rays[v, u, 0]
            ry = rays[v, u, 1]
            rz = rays[v, u, 2]
            dx = R_wc[0, 0] * rx + R_wc[0, 1] * ry + R_wc[0, 2] * rz
            dy = R_wc[1, 0] * rx + R_wc[1, 1] * ry + R_wc[1, 2] * rz
            dz = R_wc[2, 0] * rx + R_wc[2, 1] * ry + R_wc[2, 2] * rz
            t_best = max_range
            hit = -1  # -1 none, -2 seabed, -3 room floor, -4 room wall, -5 surface, >=0 prim
            face = 0
            if room_on:
                tr = np.inf
                for k in range(3):
                    o_ = ox if k == 0 else (oy if k == 1 else oz)
                    d_ = dx if k == 0 else (dy if k == 1 else dz)
                    if d_ > 1e-12:
                        tt = (room[2 * k + 1] - o_) / d_
                        f = 2 * k + 1
                    elif d_ < -1e-12:
                        tt = (room[2 * k] - o_) / d_
                        f = 2 * k
                    else:
                        continue
                    if tt < tr:
                        tr = tt
                        face = f
                if tr < t_best:
                    t_best = tr
                    hit = -3 if face == 5 else (-5 if face == 4 else -4)
            if hf_on:
                cj0 = u // COARSE
                cj1 = min(cj0 + 1, Wc - 1)
                c00 = coarse[ci0, cj0]
                c01 = coarse[ci0, cj1]
                c10 = coarse[ci1, cj0]
                c11 = coarse[ci1, cj1]
                tmin = min(min(c00, c01), min(c10, c11))
                th = np.inf
                tmax = max(max(c00, c01), max(c10, c11))
                if tmax < np.inf:
                    z00 = czinv[ci0, cj0]
                    z01 = czinv[ci0, cj1]
                    z10 = czinv[ci1, cj0]
                    z11 = czinv[ci1, cj1]
                    resid = abs(z00 + z11 - z01 - z10)
                    zm = 0.25 * (z00 + z01 + z10 + z11)
                    if resid < 0.06 * zm:
                        # smooth patch: interpolate 1/z-depth (linear in the image for a plane)
                        fu = (u - cj0 * COARSE) / COARSE
                        fv = (v - ci0 * COARSE) / COARSE
                        iz = ((1.0 - fv) * ((1.0 - fu) * z00 + fu * z01)
                              + fv * ((1.0 - fu) * z10 + fu * z11))
                        if resid < 0.004 * zm:
                            # planar to 0.4 %: the interpolation is within a fraction of that
                            th = 1.0 / (iz * rz)
                        else:
                            th = newton(hf, hf_meta, ox, oy, oz, dx, dy, dz, 1.0 / (iz * rz),
                                         0.8 * tmin, 1.2 * tmax)
                if th == np.inf and tmin < np.inf:
                    ts = tmin * 0.985 - 0.01
                    if ts < 0.0:
                        ts = 0.0
                    th = march(hf, hf_meta, hf_slope, ox, oy, oz, dx, dy, dz, ts, t_best)
                if th < t_best:
                    t_best = th
                    hit = -2
            k_tile = (v // tile) * ntx + (u // tile)
            cnt = tile_n[k_tile]
            t_portal = np.inf
            portal_id = 0
            if cnt > TILE_MAX:
                cnt_loop = n_cand
            else:
                cnt_loop = cnt
            for j in range(cnt_loop):
                i = cand[j] if cnt > TILE_MAX else tile_items[k_tile, j]
                tt = _hit_prim(prims[i], ox, oy, oz, dx, dy, dz)
                if int(prims[i, 0]) == 3:
                    if tt < t_portal:
                        t_portal = tt
                        portal_id = int(prims[i, 1])
                elif tt < t_best:
                    t_best = tt
                    hit = i
            # --- shade ----------------------------------------------------------------------
            vig = rays[v, u, 3]
            r_l = 0.0
            g_l = 0.0
            b_l = 0.0
            label = 0
            if hit != -1:
                px = ox + t_best * dx
                py = oy + t_best * dy
                pz = oz + t_best * dz
                nx = 0.0
                ny = 0.0
                nz = -1.0
                ar = 0.5
                ag = 0.5
                ab = 0.5
                emissive = False
                if hit == -2:
                    x0 = hf_meta[0]
                    y0 = hf_meta[1]
                    cell = hf_meta[2]
                    nyy, nxx = hf.shape
                    fx = min(max((px - x0) / cell, 0.0), nxx - 1.0001)
                    fy = min(max((py - y0) / cell, 0.0), nyy - 1.0001)
                    ix = int(fx)
                    iy = int(fy)
                    tx = fx - ix
                    ty = fy - iy
                    w00 = (1.0 - tx) * (1.0 - ty)
                    w01 = tx * (1.0 - ty)
                    w10 = (1.0 - tx) * ty
                    w11 = tx * ty
                    # smooth shading: node gradients (central differences) interpolated
                    gx = (w00 * hf_mat[iy, ix, 4] + w01 * hf_mat[iy, ix + 1, 4]
                          + w10 * hf_mat[iy + 1, ix, 4] + w11 * hf_mat[iy + 1, ix + 1, 4])
                    gy = (w00 * hf_mat[iy, ix, 5] + w01 * hf_mat[iy, ix + 1, 5]
                          + w10 * hf_mat[iy + 1, ix, 5] + w11 * hf_mat[iy + 1, ix + 1, 5])
                    nn = 1.0 / math.sqrt(gx * gx + gy * gy + 1.0)
                    nx = gx * nn
                    ny = gy * nn
                    nz = -nn
                    ws = (w00 * hf_mat[iy, ix, 0] + w01 * hf_mat[iy, ix + 1, 0]
                          + w10 * hf_mat[iy + 1, ix, 0] + w11 * hf_mat[iy + 1, ix + 1, 0])
                    wg = (w00 * hf_mat[iy, ix, 1] + w01 * hf_mat[iy, ix + 1, 1]
                          + w10 * hf_mat[iy + 1, ix, 1] + w11 * hf_mat[iy + 1, ix + 1, 1])
                    wr = (w00 * hf_mat[iy, ix, 2] + w01 * hf_mat[iy, ix + 1, 2]
                          + w10 * hf_mat[iy + 1, ix, 2] + w11 * hf_mat[iy + 1, ix + 1, 2])
                    br = (w00 * hf_mat[iy, ix, 3] + w01 * hf_mat[iy, ix + 1, 3]
                          + w10 * hf_mat[iy + 1, ix, 3] + w11 * hf_mat[iy + 1, ix + 1, 3])
                    texel = tex_texel[0]
                    cosi = abs(dx * nx + dy * ny + dz * nz)
                    fp = t_best / (focal * texel * max(cosi, 0.25))
                    lod = mip_level(fp)
                    s_, g_, k_ = sample_texture(tex_data, tex_levels, tex_info, 0, px / texel,
                                                py / texel, lod)
                    s_ *= 1.0 / 128.0
                    g_ *= 1.0 / 128.0
                    k_ *= 1.0 / 128.0
                    ar = br * (ws * s_ * seabed_rgb[0, 0] + wg * g_ * seabed_rgb[1, 0]
                               + wr * k_ * seabed_rgb[2, 0])
                    ag = br * (ws * s_ * seabed_rgb[0, 1] + wg * g_ * seabed_rgb[1, 1]
                               + wr * k_ * seabed_rgb[2, 1])
                    ab = br * (ws * s_ * seabed_rgb[0, 2] + wg * g_ * seabed_rgb[1, 2]
                               + wr * k_ * seabed_rgb[2, 2])
                elif hit == -3:  # pool floor: baked texture
                    texel = tex_texel[3]
                    fp = t_best / (focal * texel * max(abs(dz), 0.25))
                    lod = mip_level(fp)
                    r_, g_, b_ = sample_texture(tex_data, tex_levels, tex_info, 3,
                                                (px - room[0]) / texel, (py - room[2]) / texel,
                                                lod)
                    ar = r_ * (1.0 / 255.0)
                    ag = g_ * (1.0 / 255.0)
                    ab = b_ * (1.0 / 255.0)
                elif hit == -5:  # water surface seen from below: Snell's window
                    emissive = True
                    c_up = -dz
                    bright = sky if c_up > 0.66 else 0.25 * sky * c_up
                    ar = bright * materials[3, 0]
                    ag = bright * materials[3, 1]
                    ab = bright * materials[3, 2]
                else:
                    if hit == -4:
                        m = 2
                        if face == 0 or face == 1:
                            nx = 1.0 if face == 0 else -1.0
                            nz = 0.0
                            tu = py
                            tv = pz
                        else:
                            ny = 1.0 if face == 2 else -1.0
                            nz = 0.0
                            tu = px
                            tv = pz
                        fouling = 0.0
                    else:
                        row = prims[hit]
                        m = int(row[2])
                        label = int(row[1])
                        fouling = materials[m, 6]
                        kind = int(row[0])
                        if kind == 0:
                            ax_ = row[6] - row[3]
                            ay_ = row[7] - row[4]
                            az_ = row[8] - row[5]
                            L = math.sqrt(ax_ * ax_ + ay_ * ay_ + az_ * az_)
                            ax_ /= L
                            ay_ /= L
                            az_ /= L
                            s = (px - row[3]) * ax_ + (py - row[4]) * ay_ + (pz - row[5]) * az_
                            nx = (px - row[3] - s * ax_) / row[9]
                            ny = (py - row[4] - s * ay_) / row[9]
                            nz = (pz - row[5] - s * az_) / row[9]
                            # e1 = a x z (horizontal), e2 = a x e1
                            e1x = ay_
                            e1y = -ax_
                            e1n = math.sqrt(e1x * e1x + e1y * e1y)
                            if e1n < 1e-6:
                                e1x = 1.0
                                e1y = 0.0
                                e1n = 1.0
                            e1x /= e1n
                            e1y /= e1n
                            c1 = nx * e1x + ny * e1y
                            c2 = nz
                            tu = s
                            tv = math.atan2(c2, c1) * row[9]
                        elif kind == 1:
                            nx = (px - row[3]) / row[9]
                            ny = (py - row[4]) / row[9]
                            nz = (pz - row[5]) / row[9]
                            tu = math.atan2(ny, nx) * row[9]
                            tv = math.acos(min(max(nz, -1.0), 1.0)) * row[9]
                        else:
                            cs = row[9]
                            sn = row[10]
                            wx = px - row[3]
                            wy = py - row[4]
                            lxx = (cs * wx + sn * wy) / row[6]
                            lyy = (-sn * wx + cs * wy) / row[7]
                            lzz = (pz - row[5]) / row[8]
                            if abs(lxx) >= abs(lyy) and abs(lxx) >= abs(lzz):
                                sg = 1.0 if lxx > 0 else -1.0
                                nx = sg * cs
                                ny = sg * sn
                                nz = 0.0
                                tu = lyy * row[7]
                                tv = lzz * row[8]
                            elif abs(lyy) >= abs(lzz):
                                sg = 1.0 if lyy > 0 else -1.0
                                nx = -sg * sn
                                ny = sg * cs
                                nz = 0.0
                                tu = lxx * row[6]
                                tv = lzz * row[8]
                            else:
                                nz = 1.0 if lzz > 0 else -1.0
                                tu = lxx * row[6]
                                tv = lyy * row[7]
                    texel = materials[m, 4]
                    cosi = abs(dx * nx + dy * ny + dz * nz)
                    fp = t_best / (focal * texel * max(cosi, 0.25))
                    lod = mip_level(fp)
                    cov, gro, gri = sample_texture(tex_data, tex_levels, tex_info, 1, tu / texel,
                                         tv / texel, lod)
                    gm = 1.0 + materials[m, 5] * (gri * (1.0 / 128.0) - 1.0)
                    ar = materials[m, 0] * gm
                    ag = materials[m, 1] * gm
                    ab = materials[m, 2] * gm
                    if fouling > 0.0:
                        cf = _smooth(1.0 - fouling - 0.08, 1.0 - fouling + 0.08,
                                     cov * (1.0 / 255.0))
                        gro *= 1.0 / 128.0
                        ar = (1.0 - cf) * ar + cf * materials[m, 9] * gro
                        ag = (1.0 - cf) * ag + cf * materials[m, 10] * gro
                        ab = (1.0 - cf) * ab + cf * materials[m, 11] * gro
                it = int(t_best * lut_k + 0.5)
                if it > n_t - 1:
                    it = n_t - 1
                if emissive:
                    r_l = ar * lut_t[it, 0]
                    g_l = ag * lut_t[it, 1]
                    b_l = ab * lut_t[it, 2]
                else:
                    # daylight, diffuse + directional part, with caustics near the surface
                    depth_p = pz if pz > 0.0 else 0.0
                    facing = -nz if nz < 0.0 else 0.0
                    sh = amb + (1.0 - amb) * facing
                    if caus > 0.0 and facing > 0.2:
                        cval = sample_caustic(caustic, px, py)
                        amp = caus / (0.33 + 0.67 * depth_p)
                        if amp > 1.5 * caus:
                            amp = 1.5 * caus
                        sh = sh + (1.0 - amb) * facing * amp * (cval - 1.0)
                        if sh < 0.0:
                            sh = 0.0
                    iz = int(depth_p * lut_k + 0.5)
                    if iz > n_z - 1:
                        iz = n_z - 1
                    kr = sh * lut_z[iz, 0] * lut_t[it, 0]
                    kg = sh * lut_z[iz, 1] * lut_t[it, 1]
                    kb = sh * lut_z[iz, 2] * lut_t[it, 2]
                    if lp > 0.0:
                        vx = lx - px
                        vy = ly - py
                        vz = lz - pz
                        dl = math.sqrt(vx * vx + vy * vy + vz * vz) + 1e-6
                        vx /= dl
                        vy /= dl
                        vz /= dl
                        cosl = -(vx * lax + vy * lay + vz * laz)
                        cone = _smooth(lco, lci, cosl)
                        lam = vx * nx + vy * ny + vz * nz
                        if cone > 0.0 and lam > 0.0:
                            el = lp * cone * lam / (dl * dl + 0.05)
                            ip = int((dl + t_best) * lut_k + 0.5)
                            if ip > n_t - 1:
                                ip = n_t - 1
                            kr += el * lut_t[ip, 0]
                            kg += el * lut_t[ip, 1]
                            kb += el * lut_t[ip, 2]
                    r_l = ar * kr
                    g_l = ag * kg
                    b_l = ab * kb
                out_depth[v, u] = t_best * rz
                if keep_scene:
                    # what leaves the surface towards the camera (before the water path)
                    out_scene[v, u, 0] = r_l / lut_t[it, 0]
                    out_scene[v, u, 1] = g_l / lut_t[it, 1]
                    out_scene[v, u, 2] = b_l / lut_t[it, 2]
            else:
                out_depth[v, u] = np.inf
                it = n_t - 1
                if keep_scene:
                    out_scene[v, u, 0] = 0.0
                    out_scene[v, u, 1] = 0.0
                    out_scene[v, u, 2] = 0.0
            # veiling light and lamp backscatter along the ray
            r_l += lut_t[it, 3]
            g_l += lut_t[it, 4]
            b_l += lut_t[it, 5]
            if lp > 0.0 and lbs > 0.0:
                cosr = dx * lax + dy * lay + dz * laz
                cone = _smooth(lco, lci, cosr)
                if cone > 0.0:
                    k_ = lp * lbs * cone
                    r_l += k_ * lut_t[it, 6]
                    g_l += k_ * lut_t[it, 7]
                    b_l += k_ * lut_t[it, 8]
            if t_portal < t_best:
                label = portal_id
            if snow_n[k_tile] > 0:
                d_here = t_best * rz if hit != -1 else np.inf
                sr, sg, sb = snow_at(snow, snow_n, snow_items, k_tile, u, v, d_here)
                r_l += sr
                g_l += sg
                b_l += sb
            sc = expo * vig
            r_l *= sc
            g_l *= sc
            b_l *= sc
            out_rgb[v, u, 0] = r_l
            out_rgb[v, u, 1] = g_l
            out_rgb[v, u, 2] = b_l
            out_label[v, u] = label
            if encode:
                nidx = encode_pixel(out_img, v, u, r_l, g_l, b_l, gain, noise, nidx, sigma_lut,
                                    gamma_lut, mono)

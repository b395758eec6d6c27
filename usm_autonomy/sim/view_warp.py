"""Second stereo view by depth-image-based rendering: re-project the first view, cast the rest.

The right camera of the rig sees almost the same surfaces as the left one, 0.12 m away. Rather
than ray-casting it completely, :func:`warp_view` re-projects what leaves the left view's
surfaces, the radiance J before the water path (``cast_frame``'s ``out_scene``), through the
left z-depth into the right camera: each left pixel's point X_l = d r / r_z (r the pixel's ray,
d its z-depth) goes to X_r = R_rl X_l + t_rl, with (R_rl, t_rl) from the two cameras' actual
poses, and through the right camera's pinhole-radtan model (eq. (4.6), distortion of section
4.4.1); points at infinity (open water) map by the rotation alone.

- Rectified pair (the projection keeps every pixel on its row, checked to 1e-3 px: same
  orientation and intrinsics, baseline along x, no distortion, as the configured rig): each
  right pixel's surface point lies on the same left row, so the rows are warped one by one;
  a segment between horizontal neighbours is used when both carry the same instance label, are
  both hit (or both open water) and its length differs from 1 px by at most ``max_spread``
  (a depth edge changes the disparity by f b (1/z_near - 1/z_far)); it fills the right pixels
  between its ends, resampled with Catmull-Rom weights where the outer neighbours lie on the
  same surface (as sharp as a ray-cast view), linearly otherwise.
- Otherwise the left pixel grid is a mesh: each 2 x 2 quad passing the same tests (motion of
  its four corners within ``max_spread`` in u and v) is rasterised bilinearly.

Both are z-buffered (the nearest surface wins). Right pixels nothing covers (disocclusions,
depth edges, the strip of the right image the left camera does not see) are holes; the
renderer ray-casts exactly those (``cast_frame`` with a mask). :func:`respond_frame` then puts
the water path back over each right pixel's own range and ray (direct attenuation, veiling
light, lamp backscatter) and applies the right camera's own response: its marine snow,
vignetting, gain, its own photon/read noise stream, gamma and quantisation.

The shading is Lambertian and the lamp is one lamp (``lights.offset_m`` in the left camera's
frame, lighting both views), so J does not depend on the viewpoint: what differs from a
ray-cast right view is the resampling of the left view's point samples of the textures (and
the mip level chosen for the left range). :func:`view_difference` quantifies it.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from usm_autonomy.sim.heightfield_cast import FAST_MATH
from usm_autonomy.sim.raycast import _smooth, bin_snow, encode_pixel, snow_at, tile_size

__all__ = ["warp_view", "respond_frame", "relative_pose", "view_difference", "MAX_SPREAD_PX"]

#: largest disagreement of neighbouring pixels' image motion (px) for them to be warped as one
#: surface: across a depth edge the disparity jumps by f b (1/z_near - 1/z_far), on a smooth
#: surface it changes by a small fraction of a pixel per pixel; whatever fails is ray-cast, so
#: the bound trades speed, not correctness
MAX_SPREAD_PX = 0.75
_EDGE_EPS = 1e-3  # quads are widened by this fraction so that neighbours overlap
_ROW_TOL_PX = 1e-3  # largest row change of a rectified pair
_BACKGROUND_Z = 1e30  # z-buffer value of open water (farther than any surface)


def relative_pose(T_w_src: np.ndarray, T_w_dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) taking source-camera coordinates to destination-camera coordinates."""
    T = np.linalg.inv(T_w_dst) @ T_w_src
    return np.ascontiguousarray(T[:3, :3], np.float64), np.ascontiguousarray(T[:3, 3], np.float64)


@numba.njit(cache=True, nogil=True, fastmath=FAST_MATH)
def _project_row(depth, rays, R, t, cam, v, pu, pv, pz):
    """Pixels (pu, pv) and z (``_BACKGROUND_Z`` for open water, -1 behind the camera) in the
    destination camera of the source pixels of row ``v``; returns the largest |pv - v|."""
    row_dev = 0.0
    distorted = cam[4] != 0.0 or cam[5] != 0.0 or cam[6] != 0.0 or cam[7] != 0.0
    for u in range(depth.shape[1]):
        d = depth[v, u]
        rx = rays[v, u, 0]
        ry = rays[v, u, 1]
        rz = rays[v, u, 2]
        if d < 1e30:
            s = d / rz
            X = rx * s
            Y = ry * s
            Z = rz * s
            Xr = R[0, 0] * X + R[0, 1] * Y + R[0, 2] * Z + t[0]
            Yr = R[1, 0] * X + R[1, 1] * Y + R[1, 2] * Z + t[1]
            Zr = R[2, 0] * X + R[2, 1] * Y + R[2, 2] * Z + t[2]
            zz = Zr
        else:  # a point at infinity moves with the rotation only
            Xr = R[0, 0] * rx + R[0, 1] * ry + R[0, 2] * rz
            Yr = R[1, 0] * rx + R[1, 1] * ry + R[1, 2] * rz
            Zr = R[2, 0] * rx + R[2, 1] * ry + R[2, 2] * rz
            zz = _BACKGROUND_Z
        if Zr < 1e-6:
            pz[u] = -1.0
            pu[u] = 0.0
            pv[u] = v
            continue
        iz = 1.0 / Zr
        xd = Xr * iz
        yd = Yr * iz
        if distorted:
            x = xd
            y = yd
            r2 = x * x + y * y
            rad = 1.0 + cam[4] * r2 + cam[5] * r2 * r2
            xd = x * rad + 2.0 * cam[6] * x * y + cam[7] * (r2 + 2.0 * x * x)
            yd = y * rad + cam[6] * (r2 + 2.0 * y * y) + 2.0 * cam[7] * x * y
        pu[u] = cam[0] * xd + cam[2]
        y_px = cam[1] * yd + cam[3]
        pv[u] = y_px
        pz[u] = zz
        dev = abs(y_px - v)
        if dev > row_dev:
            row_dev = dev
    return row_dev


@numba.njit(cache=True, nogil=True, fastmath=FAST_MATH)
def _raster_row(scene, label, v, pu, pz, max_spread, zbuf, out_scene, out_label):
    """Rectified case (every pixel stays on its row): the segments of row ``v`` between
    horizontal neighbours on one smooth surface fill the destination pixels between their
    ends (``pu``, ``pz``: the row's projection)."""
    W = pu.shape[0]
    Wo = zbuf.shape[1]
    bgz = np.float32(_BACKGROUND_Z)
    for u in range(W - 1):
        za = pz[u]
        zb = pz[u + 1]
        if za < 0.0 or zb < 0.0:
            continue
        lab = label[v, u]
        if label[v, u + 1] != lab:
            continue
        bg = za == _BACKGROUND_Z
        if (zb == _BACKGROUND_Z) != bg:
            continue
        xa = pu[u]
        xb = pu[u + 1]
        step = xb - xa
        if abs(step - 1.0) > max_spread:
            continue
        x_lo = max(int(math.ceil(xa)), 0)
        x_hi = min(int(math.floor(xb)), Wo - 1)
        if x_lo > x_hi:
            continue
        # cubic (Catmull-Rom) resampling where the outer neighbours lie on the same
        # surface too (keeps the texture as sharp as a ray-cast view), else linear
        cubic = (u >= 1 and u + 2 < W and label[v, u - 1] == lab and label[v, u + 2] == lab
                 and pz[u - 1] >= 0.0 and pz[u + 2] >= 0.0
                 and (pz[u - 1] == _BACKGROUND_Z) == bg
                 and (pz[u + 2] == _BACKGROUND_Z) == bg
                 and abs(xa - pu[u - 1] - 1.0) <= max_spread
                 and abs(pu[u + 2] - xb - 1.0) <= max_spread)
        inv = 1.0 / step
        for px in range(x_lo, x_hi + 1):
            ss = min(max((px - xa) * inv, 0.0), 1.0)
            z = bgz if bg else np.float32(za + ss * (zb - za))
            if z >= zbuf[v, px]:
                continue
            zbuf[v, px] = z
            if cubic:
                s2 = ss * ss
                s3 = s2 * ss
                w0 = 0.5 * (-s3 + 2.0 * s2 - ss)
                w1 = 0.5 * (3.0 * s3 - 5.0 * s2 + 2.0)
                w2 = 0.5 * (-3.0 * s3 + 4.0 * s2 + ss)
                w3 = 0.5 * (s3 - s2)
                for c in range(3):
                    val = (w0 * scene[v, u - 1, c] + w1 * scene[v, u, c]
                           + w2 * scene[v, u + 1, c] + w3 * scene[v, u + 2, c])
                    out_scene[v, px, c] = val if val > 0.0 else 0.0
            else:
                for c in range(3):
                    out_scene[v, px, c] = scene[v, u, c] + ss * (scene[v, u + 1, c]
                                                                 - scene[v, u, c])
            out_label[v, px] = lab


@numba.njit(cache=True, nogil=True, fastmath=FAST_MATH)
def _raster_mesh(scene, label, pu, pv, pz, max_spread, zbuf, out_scene, out_label):
    """General case: every 2 x 2 pixel quad on one smooth surface is rasterised."""
    H = pu.shape[0]
    W = pu.shape[1]
    Ho = zbuf.shape[0]
    Wo = zbuf.shape[1]
    bgz = np.float32(_BACKGROUND_Z)
    for v in range(1, H):
        for u in range(W - 1):
            za = pz[v - 1, u]
            zb = pz[v - 1, u + 1]
            zc = pz[v, u]
            zd = pz[v, u + 1]
            if za < 0.0 or zb < 0.0 or zc < 0.0 or zd < 0.0:
                continue
            lab = label[v - 1, u]
            if label[v - 1, u + 1] != lab or label[v, u] != lab or label[v, u + 1] != lab:
                continue
            bg = za == _BACKGROUND_Z
            if ((zb == _BACKGROUND_Z) != bg or (zc == _BACKGROUND_Z) != bg
                    or (zd == _BACKGROUND_Z) != bg):
                continue
            xa = pu[v - 1, u]
            xb = pu[v - 1, u + 1]
            xc = pu[v, u]
            xd = pu[v, u + 1]
            ya = pv[v - 1, u]
            yb = pv[v - 1, u + 1]
            yc = pv[v, u]
            yd = pv[v, u + 1]
            # the image motion of the four corners must agree (one smooth surface)
            ma = xa - u
            mb = xb - u - 1
            mc = xc - u
            md = xd - u - 1
            if max(max(ma, mb), max(mc, md)) - min(min(ma, mb), min(mc, md)) > max_spread:
                continue
            na = ya - v + 1
            nb = yb - v + 1
            nc = yc - v
            nd = yd - v
            if max(max(na, nb), max(nc, nd)) - min(min(na, nb), min(nc, nd)) > max_spread:
                continue
            x_lo = max(int(math.ceil(min(min(xa, xb), min(xc, xd)))), 0)
            x_hi = min(int(math.floor(max(max(xa, xb), max(xc, xd)))), Wo - 1)
            y_lo = max(int(math.ceil(min(min(ya, yb), min(yc, yd)))), 0)
            y_hi = min(int(math.floor(max(max(ya, yb), max(yc, yd)))), Ho - 1)
            # quad coordinates (s, t) of a pixel centre from the parallelogram spanned at
            # corner a (exact for the affine part of the map; where the quad is not a
            # parallelogram, neighbouring quads overlap or leave slivers, which are holes and
            # are ray-cast)
            ex = xb - xa
            ey = yb - ya
            fx = xc - xa
            fy = yc - ya
            det = ex * fy - fx * ey
            if abs(det) < 1e-9:
                continue
            idet = 1.0 / det
            for py in range(y_lo, y_hi + 1):
                for px in range(x_lo, x_hi + 1):
                    qx = px - xa
                    qy = py - ya
                    ss = (qx * fy - qy * fx) * idet
                    tt = (ex * qy - ey * qx) * idet
                    if ss < -_EDGE_EPS or ss > 1.0 + _EDGE_EPS or tt < -_EDGE_EPS or tt > (
                            1.0 + _EDGE_EPS):
                        continue
                    ss = min(max(ss, 0.0), 1.0)
                    tt = min(max(tt, 0.0), 1.0)
                    wa = (1.0 - ss) * (1.0 - tt)
                    wb = ss * (1.0 - tt)
                    wc = (1.0 - ss) * tt
                    wd = ss * tt
                    if bg:
                        z = bgz
                    else:
                        z = np.float32(wa * za + wb * zb + wc * zc + wd * zd)
                    if z >= zbuf[py, px]:
                        continue
                    zbuf[py, px] = z
                    for c in range(3):
                        out_scene[py, px, c] = (
                            wa * scene[v - 1, u, c] + wb * scene[v - 1, u + 1, c]
                            + wc * scene[v, u, c] + wd * scene[v, u + 1, c]
                        )
                    out_label[py, px] = lab


@numba.njit(cache=True, nogil=True, fastmath=FAST_MATH)
def warp_view(scene, depth, label, rays, R, t, cam, max_spread, out_scene, out_depth, out_label,
              out_hole):
    """Re-project a view (``scene`` (H, W, 3) radiance, ``depth`` z-depth, inf for open water,
    ``label``, ``rays`` (H, W, 4) of its pixels) into a camera at (R, t) from it with
    intrinsics/distortion ``cam`` (fx, fy, cx, cy, k1, k2, p1, p2); see the module docstring.

    Where the projection keeps every pixel on its row (a rectified pair: same rotation and
    intrinsics, baseline along x, no distortion; to 1e-3 px) the rows are warped one by one
    (each right pixel's surface point lies on the same left row), otherwise the 2 x 2 quads.
    Fills ``out_scene``, ``out_depth``, ``out_label`` (Ho, Wo) where covered and sets
    ``out_hole`` to 1 where not (0 where covered); returns (number of holes, rectified).
    """
    H = depth.shape[0]
    W = depth.shape[1]
    Ho = out_depth.shape[0]
    Wo = out_depth.shape[1]
    zbuf = np.full((Ho, Wo), np.inf, np.float32)
    # rectified until a row of the projection leaves its row: warp row by row
    rectified = Ho == H
    if rectified:
        pu_r = np.empty(W)
        pv_r = np.empty(W)
        pz_r = np.empty(W)
        for v in range(H):
            if _project_row(depth, rays, R, t, cam, v, pu_r, pv_r, pz_r) >= _ROW_TOL_PX:
                rectified = False
                break
            _raster_row(scene, label, v, pu_r, pz_r, max_spread, zbuf, out_scene, out_label)
    if not rectified:
        zbuf[:] = np.inf
        pu = np.empty((H, W))
        pv = np.empty((H, W))
        pz = np.empty((H, W))
        for v in range(H):
            _project_row(depth, rays, R, t, cam, v, pu[v], pv[v], pz[v])
        _raster_mesh(scene, label, pu, pv, pz, max_spread, zbuf, out_scene, out_label)
    bgz = np.float32(_BACKGROUND_Z)
    holes = 0
    for v in range(Ho):
        for u in range(Wo):
            z = zbuf[v, u]
            if z == np.inf:
                out_hole[v, u] = 1
                holes += 1
            else:
                out_hole[v, u] = 0
                out_depth[v, u] = np.inf if z >= bgz else z
    return holes, rectified


@numba.njit(cache=True, nogil=True, fastmath=FAST_MATH)
def respond_frame(scene, depth, rays, lut_t, optics, snow, gain, noise, noise_off, sigma_lut,
                  gamma_lut, encode, out_rgb, out_img):
    """A camera's image from the surface radiance J (H, W, 3) of its pixels (``cast_frame``'s
    ``out_scene``) and their z-depth: the water path over the pixel's own range (attenuation,
    veiling light, lamp backscatter, eq. of ``cast_frame``), marine snow in front of ``depth``,
    exposure and vignetting into ``out_rgb``; with ``encode`` also gain, noise from
    ``noise_off``, gamma and quantisation into ``out_img`` (H, W, 1 or 3), pixel for pixel as
    ``cast_frame`` does it. ``lut_t`` and ``optics`` are the camera's tables and parameter
    vector of ``cast_frame``."""
    H = scene.shape[0]
    W = scene.shape[1]
    tile = tile_size(W)
    ntx = (W + tile - 1) // tile
    nty = (H + tile - 1) // tile
    snow_n, snow_items = bin_snow(snow, tile, ntx, nty)
    n_noise = noise.shape[0]
    nidx = noise_off % n_noise
    mono = out_img.shape[2] == 1
    n_t = lut_t.shape[0]
    lut_k = optics[30]
    lp = optics[16]
    lco = optics[17]
    lci = optics[18]
    expo = optics[26]
    lbs = optics[27]
    for v in range(H):
        for u in range(W):
            d = depth[v, u]
            rz = rays[v, u, 2]
            if d < np.inf:
                it = int(d / rz * lut_k + 0.5)
                if it > n_t - 1:
                    it = n_t - 1
                r_l = scene[v, u, 0] * lut_t[it, 0]
                g_l = scene[v, u, 1] * lut_t[it, 1]
                b_l = scene[v, u, 2] * lut_t[it, 2]
            else:
                it = n_t - 1
                r_l = 0.0
                g_l = 0.0
                b_l = 0.0
            r_l += lut_t[it, 3]
            g_l += lut_t[it, 4]
            b_l += lut_t[it, 5]
            if lp > 0.0 and lbs > 0.0:
                # the lamp points along the optical axis: cos(ray, axis) = r_z
                cone = _smooth(lco, lci, rz)
                if cone > 0.0:
                    k_ = lp * lbs * cone
                    r_l += k_ * lut_t[it, 6]
                    g_l += k_ * lut_t[it, 7]
                    b_l += k_ * lut_t[it, 8]
            k_tile = (v // tile) * ntx + (u // tile)
            if snow_n[k_tile] > 0:
                sr, sg, sb = snow_at(snow, snow_n, snow_items, k_tile, u, v, d)
                r_l += sr
                g_l += sg
                b_l += sb
            sc = expo * rays[v, u, 3]
            r_l *= sc
            g_l *= sc
            b_l *= sc
            out_rgb[v, u, 0] = r_l
            out_rgb[v, u, 1] = g_l
            out_rgb[v, u, 2] = b_l
            if encode:
                nidx = encode_pixel(out_img, v, u, r_l, g_l, b_l, gain, noise, nidx, sigma_lut,
                                    gamma_lut, mono)


def view_difference(
    rad_a: np.ndarray,
    rad_b: np.ndarray,
    depth_a: np.ndarray,
    depth_b: np.ndarray,
    focal_baseline_px_m: float,
) -> dict[str, float]:
    """Agreement of two renders of one view (e.g. warped vs ray-cast right image).

    Radiance: mean and 99th percentile of |a - b| over all pixels and channels, also relative to
    the mean radiance; disparity f b / z: mean and 99th percentile of its absolute difference
    (px) where both hit a surface, and the fraction of pixels where hit / open water disagree.
    """
    if rad_a.shape != rad_b.shape or depth_a.shape != depth_b.shape:
        raise ValueError(f"shapes differ: {rad_a.shape} / {rad_b.shape}, "
                         f"{depth_a.shape} / {depth_b.shape}")
    diff = np.abs(rad_a.astype(np.float64) - rad_b.astype(np.float64))
    scale = max(float(np.mean(rad_b)), 1e-12)
    hit_a = np.isfinite(depth_a)
    hit_b = np.isfinite(depth_b)
    both = hit_a & hit_b
    if np.any(both):
        dd = np.abs(focal_baseline_px_m / depth_a[both].astype(np.float64)
                    - focal_baseline_px_m / depth_b[both].astype(np.float64))
        d_mean, d_p99 = float(dd.mean()), float(np.percentile(dd, 99))
    else:
        d_mean = d_p99 = 0.0
    return {
        "radiance_mean_abs": float(diff.mean()),
        "radiance_p99_abs": float(np.percentile(diff, 99)),
        "radiance_mean_rel": float(diff.mean()) / scale,
        "disparity_mean_abs_px": d_mean,
        "disparity_p99_abs_px": d_p99,
        "hit_mismatch_fraction": float(np.mean(hit_a != hit_b)),
    }

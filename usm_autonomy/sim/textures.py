"""Procedural, seeded textures and the mip-mapped texture atlas the renderer samples.

Textures are uint8 RGB images. Tileable ones (seabed detail, surface grime and growth,
caustics) are periodic by construction: fBm is synthesised in the Fourier domain with a power-law
spectrum and Voronoi cells are computed on a wrapped point set. Each texture gets a mip pyramid
(2 x 2 box filter) packed into one flat array of RGBA words so a Numba kernel can sample any
of them.

Channel conventions (the renderer relies on them):

- seabed detail: R, G, B = luminance modulation of sand, gravel and rock (128 = 1.0);
- surface: R = growth-coverage field, G = growth detail, B = grime/paint wear (128 = 1.0);
- caustics: R = caustic brightness (tileable over 1 m);
- baked floor (pool): RGB albedo.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numba
import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "TextureAtlas",
    "fbm_tile",
    "voronoi_tile",
    "seabed_detail",
    "surface_texture",
    "caustic_texture",
    "pool_floor_texture",
    "aprilgrid_image",
    "TEX_SEABED",
    "TEX_SURFACE",
    "TEX_CAUSTIC",
    "TEX_FLOOR",
    "sample_texture",
    "sample_caustic",
    "mip_level",
]

TEX_SEABED = 0
TEX_SURFACE = 1
TEX_CAUSTIC = 2
TEX_FLOOR = 3


def fbm_tile(
    rng: np.random.Generator,
    shape: tuple[int, int],
    beta: float = 2.0,
    f_min: float = 1.0,
    f_max: float | None = None,
) -> np.ndarray:
    """Periodic fractional-Brownian noise (power spectrum ~ 1/f^beta), zero mean, unit std.

    ``f_min``/``f_max`` bound the spatial frequency in cycles per image.
    """
    h, w = shape
    fy = np.fft.fftfreq(h) * h
    fx = np.fft.rfftfreq(w) * w
    f = np.sqrt(fy[:, None] ** 2 + fx[None, :] ** 2)
    amp = np.zeros_like(f)
    ok = f >= f_min
    if f_max is not None:
        ok &= f <= f_max
    amp[ok] = f[ok] ** (-beta / 2.0)
    spec = amp * (rng.standard_normal(f.shape) + 1j * rng.standard_normal(f.shape))
    out = np.fft.irfft2(spec, s=shape)
    out -= out.mean()
    std = out.std()
    return out / std if std > 0 else out


def voronoi_tile(
    rng: np.random.Generator, size: int, n_cells: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Periodic Voronoi: distance to nearest (F1) and second nearest (F2) site, and cell ids."""
    pts = rng.random((n_cells, 2)) * size
    offs = np.array([(dx, dy) for dx in (-size, 0, size) for dy in (-size, 0, size)], float)
    allp = (pts[None, :, :] + offs[:, None, :]).reshape(-1, 2)
    ids = np.tile(np.arange(n_cells), len(offs))
    yy, xx = np.mgrid[0:size, 0:size]
    q = np.column_stack([xx.ravel() + 0.5, yy.ravel() + 0.5])
    d, i = cKDTree(allp).query(q, k=2)
    f1 = d[:, 0].reshape(size, size)
    f2 = d[:, 1].reshape(size, size)
    return f1, f2, ids[i[:, 0]].reshape(size, size)


def _to_u8(x: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(x * 128.0), 0, 255).astype(np.uint8)


@lru_cache(maxsize=4)
def seabed_detail(seed: int, size: int = 512) -> np.ndarray:
    """Sand, gravel and rock luminance detail in the R, G, B channels (tileable)."""
    rng = np.random.default_rng([seed, 11])
    grain = fbm_tile(rng, (size, size), beta=0.8, f_min=size / 16)
    blotch = fbm_tile(rng, (size, size), beta=2.2, f_min=2)
    sand = 1.0 + 0.12 * grain + 0.12 * blotch
    f1, f2, cid = voronoi_tile(rng, size, n_cells=size * size // 45)
    tone = rng.uniform(0.5, 1.5, cid.max() + 1)[cid]
    edge = np.clip((f2 - f1) / 1.5, 0.0, 1.0) ** 0.5
    dome = 1.0 - 0.6 * np.clip(f1 / 4.5, 0.0, 1.0) ** 2
    gravel = 0.3 + 0.9 * tone * edge * dome + 0.08 * grain
    ridge = 1.0 - np.abs(fbm_tile(rng, (size, size), beta=1.8, f_min=4))
    crack = np.clip(ridge * 3.0 - 2.0, 0.0, 1.0)
    rock = 1.0 + 0.3 * fbm_tile(rng, (size, size), beta=1.4, f_min=3) - 0.6 * crack + 0.1 * grain
    return _to_u8(np.stack([sand, gravel, rock], axis=-1))


@lru_cache(maxsize=4)
def surface_texture(seed: int, size: int = 512) -> np.ndarray:
    """Growth coverage, growth detail and grime for man-made surfaces (tileable)."""
    rng = np.random.default_rng([seed, 12])
    cover = 0.5 + 0.18 * fbm_tile(rng, (size, size), beta=2.4, f_min=1.5)
    f1, f2, cid = voronoi_tile(rng, size, n_cells=size * size // 300)
    tone = rng.uniform(0.6, 1.4, cid.max() + 1)[cid]
    growth = 0.4 + 0.9 * tone * np.clip((f2 - f1) / 4.0, 0.0, 1.0)
    growth += 0.15 * fbm_tile(rng, (size, size), beta=0.9, f_min=size / 12)
    grime = 1.0 + 0.16 * fbm_tile(rng, (size, size), beta=1.6, f_min=2)
    grime += 0.1 * fbm_tile(rng, (size, size), beta=0.7, f_min=size / 10)
    # coverage is stored on 0..255 (= 0..1), the other channels on 128 = 1.0
    return _to_u8(np.stack([np.clip(cover, 0.0, 1.0) * 1.99, growth, grime], axis=-1))


@lru_cache(maxsize=4)
def caustic_texture(seed: int, size: int = 256) -> np.ndarray:
    """Bright caustic network (tileable), mean about 1.0 in the R channel."""
    rng = np.random.default_rng([seed, 13])
    f1, f2, _ = voronoi_tile(rng, size, n_cells=40)
    lines = np.exp(-((f2 - f1) / 3.0) ** 2)
    c = 0.55 + 1.6 * lines
    c /= c.mean()
    out = np.stack([c, c, c], axis=-1)
    return _to_u8(out)


def aprilgrid_image(cols: int, rows: int, tag_px: int, spacing: float) -> np.ndarray:
    """A Kalibr-style AprilGrid (tag36h11 ids 0..n-1, black squares in the gaps), float 0..1."""
    import cv2

    gap = int(round(tag_px * spacing))
    h = rows * tag_px + (rows + 1) * gap
    w = cols * tag_px + (cols + 1) * gap
    img = np.ones((h, w), dtype=np.float64)
    dic = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    for r in range(rows):
        for c in range(cols):
            tid = r * cols + c
            tag = cv2.aruco.generateImageMarker(dic, tid, tag_px).astype(np.float64) / 255.0
            y0 = gap + r * (tag_px + gap)
            x0 = gap + c * (tag_px + gap)
            img[y0 : y0 + tag_px, x0 : x0 + tag_px] = tag
    for r in range(rows + 1):  # corner squares between the tags
        for c in range(cols + 1):
            y0 = r * (tag_px + gap)
            x0 = c * (tag_px + gap)
            img[y0 : y0 + gap, x0 : x0 + gap] = 0.0
    return img


@lru_cache(maxsize=2)
def pool_floor_texture(
    seed: int,
    size_m: tuple[float, float],
    texel_m: float,
    floor_rgb: tuple[float, float, float],
    tile_m: float,
    grout: float,
    stains: float,
    grid_origin_m: tuple[float, float],
    grid_tags: tuple[int, int],
    tag_m: float,
    spacing: float,
) -> np.ndarray:
    """Baked pool floor albedo (uint8 RGB, row = y, column = x): tiles, grout, dirt, AprilGrid.

    Cached (treat the result as read-only).
    """
    rng = np.random.default_rng([seed, 14])
    w = int(np.ceil(size_m[0] / texel_m))
    h = int(np.ceil(size_m[1] / texel_m))
    x = (np.arange(w) + 0.5) * texel_m
    y = (np.arange(h) + 0.5) * texel_m
    gx = np.abs(((x / tile_m) + 0.5) % 1.0 - 0.5) * tile_m
    gy = np.abs(((y / tile_m) + 0.5) % 1.0 - 0.5) * tile_m
    half = 0.003
    line = np.maximum(
        np.clip(1.0 - gx / half, 0.0, 1.0)[None, :], np.clip(1.0 - gy / half, 0.0, 1.0)[:, None]
    )
    n_tx = int(np.ceil(size_m[0] / tile_m)) + 1
    n_ty = int(np.ceil(size_m[1] / tile_m)) + 1
    tile_tone = rng.normal(1.0, 0.04, (n_ty, n_tx))
    tone = tile_tone[(y / tile_m).astype(int)][:, (x / tile_m).astype(int)]
    lum = tone * (1.0 - grout * line)
    big = fbm_tile(rng, (h, w), beta=2.6, f_min=2)
    lum *= 1.0 + 0.25 * stains * big
    fine = fbm_tile(rng, (h, w), beta=0.6, f_min=min(h, w) / 30)
    lum *= 1.0 + 0.22 * stains * fine
    # dark dirt specks: small blobs with a heavy tail
    n_specks = int(size_m[0] * size_m[1] * 900 * stains)
    sx = rng.integers(0, w, n_specks)
    sy = rng.integers(0, h, n_specks)
    depth = rng.uniform(0.25, 0.7, n_specks)
    rad = rng.integers(1, 4, n_specks)
    for dx in range(-3, 4):
        for dy in range(-3, 4):
            m = dx * dx + dy * dy <= rad * rad
            xi = np.clip(sx[m] + dx, 0, w - 1)
            yi = np.clip(sy[m] + dy, 0, h - 1)
            np.minimum.at(lum, (yi, xi), 1.0 - depth[m])
    rgb = lum[..., None] * np.asarray(floor_rgb, dtype=float)[None, None, :]
    cols, rows = grid_tags
    if cols > 0 and rows > 0:
        tag_px = max(int(round(tag_m / texel_m)), 10)
        grid = aprilgrid_image(cols, rows, tag_px, spacing)
        x0 = int(round(grid_origin_m[0] / texel_m))
        y0 = int(round(grid_origin_m[1] / texel_m))
        gh, gw = grid.shape
        gh = min(gh, h - y0)
        gw = min(gw, w - x0)
        if gh > 0 and gw > 0:
            sheet = 0.02 + 0.9 * grid[:gh, :gw]
            rgb[y0 : y0 + gh, x0 : x0 + gw, :] = sheet[..., None]
    return np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)


def _mips(img: np.ndarray, min_size: int = 4) -> list[np.ndarray]:
    levels = [img]
    cur = img.astype(np.float32)
    while min(cur.shape[:2]) >= 2 * min_size:
        h, w = (cur.shape[0] // 2) * 2, (cur.shape[1] // 2) * 2
        c = cur[:h, :w]
        cur = 0.25 * (c[0::2, 0::2] + c[1::2, 0::2] + c[0::2, 1::2] + c[1::2, 1::2])
        levels.append(np.clip(np.rint(cur), 0, 255).astype(np.uint8))
    return levels


@dataclass
class TextureAtlas:
    """All textures of a world with their mip pyramids in one flat uint32 (RGBA) array.

    ``levels[k] = (offset, width, height)`` of mip level k; ``info[t] = (first level, number of
    levels, wrap)`` of texture t; ``texel_m[t]`` is the level-0 texel size in metres.
    """

    images: list[np.ndarray] = field(default_factory=list)
    wraps: list[bool] = field(default_factory=list)
    texel_sizes: list[float] = field(default_factory=list)

    def add(self, image: np.ndarray, wrap: bool, texel_m: float) -> int:
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"texture must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
        self.images.append(image)
        self.wraps.append(wrap)
        self.texel_sizes.append(float(texel_m))
        return len(self.images) - 1

    def pack(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(data uint32 flat RGBA texels, levels int64 (L, 3), info int64 (T, 3), texel_m (T,)).

        Texels are packed R | G << 8 | B << 16 so a bilinear fetch reads four words.
        """
        chunks: list[np.ndarray] = []
        levels: list[tuple[int, int, int]] = []
        info: list[tuple[int, int, int]] = []
        off = 0
        for img, wrap in zip(self.images, self.wraps, strict=True):
            mips = _mips(img)
            info.append((len(levels), len(mips), int(wrap)))
            for m in mips:
                levels.append((off, m.shape[1], m.shape[0]))
                c = m.astype(np.uint32)
                chunks.append((c[..., 0] | (c[..., 1] << 8) | (c[..., 2] << 16)).ravel())
                off += m.shape[0] * m.shape[1]
        data = np.concatenate(chunks) if chunks else np.zeros(1, np.uint32)
        return (
            data,
            np.asarray(levels, dtype=np.int64).reshape(-1, 3),
            np.asarray(info, dtype=np.int64).reshape(-1, 3),
            np.asarray(self.texel_sizes, dtype=np.float64),
        )


# -- samplers used by the Numba ray caster ----------------------------------------------


@numba.njit(cache=True, nogil=True, inline="always")
def sample_texture(data, levels, info, tid, u, v, lod):
    """Bilinear sample (0..255 floats) of texture ``tid`` at level-0 texel coords (u, v).

    ``data`` is the atlas as packed RGBA uint32 texels (R in the low byte).
    """
    first = info[tid, 0]
    nlev = info[tid, 1]
    wrap = info[tid, 2]
    lv = int(lod)
    if lv < 0:
        lv = 0
    if lv > nlev - 1:
        lv = nlev - 1
    off = levels[first + lv, 0]
    w = levels[first + lv, 1]
    h = levels[first + lv, 2]
    sc = 1.0 / (1 << lv)
    x = u * sc - 0.5
    y = v * sc - 0.5
    x0f = math.floor(x)
    y0f = math.floor(y)
    fx = x - x0f
    fy = y - y0f
    x0 = int(x0f)
    y0 = int(y0f)
    if wrap == 1:  # wrapped textures are power-of-two sized
        x0 &= w - 1
        y0 &= h - 1
        x1 = (x0 + 1) & (w - 1)
        y1 = (y0 + 1) & (h - 1)
    else:
        x1 = x0 + 1
        y1 = y0 + 1
        x0 = min(max(x0, 0), w - 1)
        x1 = min(max(x1, 0), w - 1)
        y0 = min(max(y0, 0), h - 1)
        y1 = min(max(y1, 0), h - 1)
    p00 = data[off + y0 * w + x0]
    p01 = data[off + y0 * w + x1]
    p10 = data[off + y1 * w + x0]
    p11 = data[off + y1 * w + x1]
    w00 = (1.0 - fx) * (1.0 - fy)
    w01 = fx * (1.0 - fy)
    w10 = (1.0 - fx) * fy
    w11 = fx * fy
    r = (w00 * (p00 & 255) + w01 * (p01 & 255) + w10 * (p10 & 255) + w11 * (p11 & 255))
    g = (w00 * ((p00 >> 8) & 255) + w01 * ((p01 >> 8) & 255) + w10 * ((p10 >> 8) & 255)
         + w11 * ((p11 >> 8) & 255))
    b = (w00 * ((p00 >> 16) & 255) + w01 * ((p01 >> 16) & 255) + w10 * ((p10 >> 16) & 255)
         + w11 * ((p11 >> 16) & 255))
    return r, g, b


@numba.njit(cache=True, nogil=True, inline="always")
def sample_caustic(img, x, y):
    """Bilinear, wrapped sample of the per-frame caustic tile (power-of-two size per metre)."""
    n = img.shape[0]
    fx = x * n - 0.5
    fy = y * n - 0.5
    x0f = math.floor(fx)
    y0f = math.floor(fy)
    tx = fx - x0f
    ty = fy - y0f
    m = n - 1
    x0 = int(x0f) & m
    y0 = int(y0f) & m
    x1 = (x0 + 1) & m
    y1 = (y0 + 1) & m
    a = img[y0, x0] + tx * (img[y0, x1] - img[y0, x0])
    b = img[y1, x0] + tx * (img[y1, x1] - img[y1, x0])
    return a + ty * (b - a)


@numba.njit(cache=True, nogil=True, inline="always")
def mip_level(footprint):
    """Mip level of a pixel footprint given in level-0 texels."""
    if footprint < 2.0:
        return 0.0
    if footprint < 4.0:
        return 1.0
    if footprint < 8.0:
        return 2.0
    if footprint < 16.0:
        return 3.0
    if footprint < 32.0:
        return 4.0
    return 5.0

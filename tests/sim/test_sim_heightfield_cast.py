"""Height-field ray marching with the min-depth block skip: bounds and hits.

The skip (``slope_grid[..., 1]``, the shallowest node of each block) must never jump over
the surface: marching with it gives the same first hits as marching without it (an all
``-inf`` min-depth map disables every skip), and both agree with a dense reference search.
"""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.sim.heightfield_cast import hf_height, march
from usm_autonomy.sim.render import SLOPE_BLOCK, block_shallowest
from usm_autonomy.sim.terrain import HeightField


def _field(seed: int = 3) -> HeightField:
    """A rolling seabed around 10 m depth with 0.1 m cells and bumps of a few decimetres."""
    rng = np.random.default_rng(seed)
    ny, nx = 90, 130
    y, x = np.mgrid[0:ny, 0:nx] * 0.1
    d = np.full((ny, nx), 10.0)
    for _ in range(6):
        kx, ky = rng.uniform(-3.0, 3.0, 2)
        d += rng.uniform(0.05, 0.25) * np.sin(kx * x + ky * y + rng.uniform(0, 6.3))
    d += 0.02 * rng.standard_normal((ny, nx))
    hf = HeightField(d.astype(np.float32), -2.0, -1.0, 0.1, np.zeros((ny, nx, 4), np.float32))
    gx = np.abs(np.diff(d, axis=1)).max() / 0.1
    gy = np.abs(np.diff(d, axis=0)).max() / 0.1
    hf.max_slope = float(np.hypot(gx, gy))
    return hf


def _grids(hf: HeightField) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    slope = hf.block_slopes(SLOPE_BLOCK)
    shallow = block_shallowest(hf.depth, SLOPE_BLOCK, slope.shape)
    on = np.ascontiguousarray(np.stack([slope, shallow], axis=-1), np.float32)
    off = on.copy()
    off[..., 1] = -np.inf
    meta = np.array([hf.x0, hf.y0, hf.cell, float(hf.depth.min()), float(hf.depth.max()),
                     hf.max_slope * 1.05 + 1e-3, 1.0, float(SLOPE_BLOCK)])
    return on, off, meta


def test_block_shallowest_bounds_the_bilinear_surface() -> None:
    hf = _field()
    slope = hf.block_slopes(SLOPE_BLOCK)
    shallow = block_shallowest(hf.depth, SLOPE_BLOCK, slope.shape)
    assert shallow.shape == slope.shape and shallow.dtype == np.float32
    rng = np.random.default_rng(0)
    ny, nx = hf.depth.shape
    x = hf.x0 + rng.uniform(0, (nx - 1) * hf.cell, 20000)
    y = hf.y0 + rng.uniform(0, (ny - 1) * hf.cell, 20000)
    h = hf.depth_at(x, y)
    bx = ((x - hf.x0) / (hf.cell * SLOPE_BLOCK)).astype(int)
    by = ((y - hf.y0) / (hf.cell * SLOPE_BLOCK)).astype(int)
    assert np.all(h >= shallow[by, bx])
    # tight: the bound is a node of the block (block (1, 2): nodes 8..16 x 16..24)
    b = SLOPE_BLOCK
    assert shallow[1, 2] == hf.depth[b : 2 * b + 1, 2 * b : 3 * b + 1].min()


def _reference(hf: HeightField, o: np.ndarray, d: np.ndarray, t_end: float) -> float:
    """First crossing by dense sampling (1 mm) and bisection; inf if none."""
    inv = 1.0 / hf.cell
    ts = np.arange(0.0, t_end, 1e-3)
    p = o[None, :] + ts[:, None] * d[None, :]
    c = hf.depth_at(p[:, 0], p[:, 1]) - p[:, 2]
    below = np.nonzero(c <= 0.0)[0]
    if below.size == 0:
        return np.inf
    k = int(below[0])
    if k == 0:
        return 0.0
    lo, hi = ts[k - 1], ts[k]
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        q = o + mid * d
        if hf_height(hf.depth, hf.x0, hf.y0, inv, q[0], q[1]) - q[2] <= 0.0:
            hi = mid
        else:
            lo = mid
    return float(0.5 * (lo + hi))


@pytest.mark.parametrize("grazing", [False, True])
def test_march_with_skip_finds_the_same_first_hits(grazing: bool) -> None:
    hf = _field()
    on, off, meta = _grids(hf)
    rng = np.random.default_rng(7 if grazing else 8)
    n_same = n_ref = 0
    n = 300
    for _ in range(n):
        o = np.array([rng.uniform(0.5, 6.0), rng.uniform(0.5, 5.0), rng.uniform(8.0, 9.5)])
        az = rng.uniform(0, 2 * np.pi)
        el = rng.uniform(0.03, 0.25) if grazing else rng.uniform(0.25, 1.4)
        d = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        t_end = 12.0
        t_on = march(hf.depth, meta, on, *o, *d, 0.0, t_end)
        t_off = march(hf.depth, meta, off, *o, *d, 0.0, t_end)
        ref = _reference(hf, o, d, t_end)
        if (t_on == t_off == np.inf) or abs(t_on - t_off) <= 1e-3 + 2e-3 * min(t_on, t_off):
            n_same += 1
        if (t_on == ref == np.inf) or abs(t_on - ref) <= 1e-3 + 2e-3 * min(t_on, ref):
            n_ref += 1
    # the march's minimum step (1 cm + 0.6 % of range) may cross a thin crest either way
    assert n_same >= 0.98 * n
    assert n_ref >= 0.95 * n

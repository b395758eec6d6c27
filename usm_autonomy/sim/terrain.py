"""Seabed height field: seeded fBm relief, sand ripples, rock outcrops, boulders, materials.

The seabed is a regular grid of depths (NED z, positive down) at nodes
``x = x0 + ix * cell``, ``y = y0 + iy * cell`` (array index ``[iy, ix]``), interpolated
bilinearly. Each node also carries material weights (sand, gravel, rock) and a macro brightness,
which the renderer combines with tileable detail textures. The generator also sculpts the
seabed around pipelines (a settled corridor that sets the burial) and heaps sand over covered
pipe sections.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter

from usm_autonomy.sim.scenarios import SeabedSection
from usm_autonomy.sim.textures import fbm_tile

__all__ = ["HeightField", "generate_seabed", "flat_seabed", "polyline_distance", "smoothstep"]


def smoothstep(e0: float, e1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


@dataclass
class HeightField:
    """Seabed depth grid with material weights (see module docstring)."""

    depth: np.ndarray  # (ny, nx) float32, NED z of the seabed
    x0: float
    y0: float
    cell: float
    material: np.ndarray  # (ny, nx, 4) float32: w_sand, w_gravel, w_rock, brightness
    max_slope: float = 0.0

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth.shape  # type: ignore[return-value]

    @property
    def extent(self) -> tuple[float, float, float, float]:
        ny, nx = self.depth.shape
        return self.x0, self.x0 + (nx - 1) * self.cell, self.y0, self.y0 + (ny - 1) * self.cell

    def node_xy(self) -> tuple[np.ndarray, np.ndarray]:
        ny, nx = self.depth.shape
        return (
            self.x0 + np.arange(nx) * self.cell,
            self.y0 + np.arange(ny) * self.cell,
        )

    def depth_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bilinear seabed depth at (x, y); outside the grid the edge value continues."""
        ny, nx = self.depth.shape
        fx = np.clip((np.asarray(x, float) - self.x0) / self.cell, 0.0, nx - 1.000001)
        fy = np.clip((np.asarray(y, float) - self.y0) / self.cell, 0.0, ny - 1.000001)
        ix = np.floor(fx).astype(np.int64)
        iy = np.floor(fy).astype(np.int64)
        tx = fx - ix
        ty = fy - iy
        d = self.depth
        return (
            (1 - ty) * ((1 - tx) * d[iy, ix] + tx * d[iy, ix + 1])
            + ty * ((1 - tx) * d[iy + 1, ix] + tx * d[iy + 1, ix + 1])
        ).astype(float)

    def block_slopes(self, block: int) -> np.ndarray:
        """Largest gradient within each block of ``block`` x ``block`` cells and its 8
        neighbours (float32, shape (ceil(ny / block), ceil(nx / block)))."""
        d = self.depth.astype(np.float64)
        ny, nx = d.shape
        gx = np.abs(np.diff(d, axis=1)) / self.cell  # (ny, nx - 1)
        gy = np.abs(np.diff(d, axis=0)) / self.cell  # (ny - 1, nx)
        # per cell: |grad| of the bilinear patch <= sqrt(max gx^2 + max gy^2) over its edges
        gcx = np.maximum(gx[:-1, :], gx[1:, :])
        gcy = np.maximum(gy[:, :-1], gy[:, 1:])
        g = np.zeros((ny, nx))
        g[:-1, :-1] = np.sqrt(gcx**2 + gcy**2)
        nby = -(-ny // block)
        nbx = -(-nx // block)
        pad = np.zeros((nby * block, nbx * block))
        pad[:ny, :nx] = g
        blk = pad.reshape(nby, block, nbx, block).max(axis=(1, 3))
        out = blk.copy()
        for dyy in (-1, 0, 1):
            for dxx in (-1, 0, 1):
                out = np.maximum(out, np.roll(np.roll(blk, dyy, 0), dxx, 1))
        return (out * 1.02 + 1e-3).astype(np.float32)

    def update_slope(self) -> float:
        """Largest gradient magnitude of the bilinear surface (used as the marching bound)."""
        d = self.depth.astype(np.float64)
        gx = np.abs(np.diff(d, axis=1)) / self.cell
        gy = np.abs(np.diff(d, axis=0)) / self.cell
        gxc = np.maximum(gx[:-1, :], gx[1:, :])
        gyc = np.maximum(gy[:, :-1], gy[:, 1:])
        self.max_slope = float(np.sqrt(gxc**2 + gyc**2).max()) if gxc.size else 0.0
        return self.max_slope


def polyline_distance(
    px: np.ndarray, py: np.ndarray, poly: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal distance of points to a polyline (M, 2) and the arc length of the foot point."""
    px = np.asarray(px, float)
    py = np.asarray(py, float)
    best = np.full(px.shape, np.inf)
    s_best = np.zeros(px.shape)
    s0 = 0.0
    for a, b in zip(poly[:-1], poly[1:], strict=True):
        ab = b - a
        L2 = float(ab @ ab)
        t = np.clip(((px - a[0]) * ab[0] + (py - a[1]) * ab[1]) / L2, 0.0, 1.0)
        dx = px - (a[0] + t * ab[0])
        dy = py - (a[1] + t * ab[1])
        d = np.hypot(dx, dy)
        m = d < best
        best[m] = d[m]
        s_best[m] = s0 + t[m] * np.sqrt(L2)
        s0 += np.sqrt(L2)
    return best, s_best


def _grid(extent_x: list[float], extent_y: list[float], cell: float) -> tuple[int, int]:
    nx = int(np.ceil((extent_x[1] - extent_x[0]) / cell)) + 1
    ny = int(np.ceil((extent_y[1] - extent_y[0]) / cell)) + 1
    if nx * ny > 40_000_000:
        raise ValueError(
            f"seabed grid {nx} x {ny} too large; raise world.seabed.resolution_m or shrink "
            "world.extent_x_m / extent_y_m"
        )
    return nx, ny


def flat_seabed(
    extent_x: list[float], extent_y: list[float], depth_m: float, cell: float = 0.5
) -> HeightField:
    """A flat, sandy seabed."""
    nx, ny = _grid(extent_x, extent_y, cell)
    mat = np.zeros((ny, nx, 4), np.float32)
    mat[..., 0] = 1.0
    mat[..., 3] = 1.0
    return HeightField(
        np.full((ny, nx), depth_m, np.float32), extent_x[0], extent_y[0], cell, mat, 0.0
    )


def generate_seabed(
    sec: SeabedSection, extent_x: list[float], extent_y: list[float], rng: np.random.Generator
) -> HeightField:
    """Procedural seabed per the scenario's ``world.seabed`` section."""
    cell = sec.resolution_m
    nx, ny = _grid(extent_x, extent_y, cell)
    x = extent_x[0] + np.arange(nx) * cell
    y = extent_y[0] + np.arange(ny) * cell
    X, Y = np.meshgrid(x, y)
    span = max(x[-1] - x[0], y[-1] - y[0])
    # periodic synthesis on a padded grid, cropped: no visible wrap-around
    pad = (int(ny * 1.25) + 8, int(nx * 1.25) + 8)

    def field(beta: float, scale_m: float, fine_m: float | None = None) -> np.ndarray:
        f_min = max(span * 1.25 / scale_m, 1.0)
        f_max = None if fine_m is None else span * 1.25 / fine_m
        return fbm_tile(rng, pad, beta=beta, f_min=f_min, f_max=f_max)[:ny, :nx]

    z = np.full((ny, nx), sec.depth_m, np.float64)
    z += 0.5 * sec.relief_m * field(4.0, sec.relief_scale_m, 0.8)
    xc, yc = 0.5 * (x[0] + x[-1]), 0.5 * (y[0] + y[-1])
    z += sec.slope[0] * (X - xc) + sec.slope[1] * (Y - yc)
    # materials from two independent low-frequency fields
    m_g = field(2.5, 6.0)
    m_r = field(2.5, 10.0)
    w_rock = smoothstep(
        np.quantile(m_r, 1.0 - sec.rock_fraction) - 0.15,
        np.quantile(m_r, 1.0 - sec.rock_fraction) + 0.15,
        m_r,
    ) if sec.rock_fraction > 0 else np.zeros_like(z)
    w_grav = smoothstep(
        np.quantile(m_g, 1.0 - sec.gravel_fraction) - 0.2,
        np.quantile(m_g, 1.0 - sec.gravel_fraction) + 0.2,
        m_g,
    ) if sec.gravel_fraction > 0 else np.zeros_like(z)
    # rock patches stand slightly proud of the sediment
    z -= 0.08 * w_rock * (1.0 + 0.5 * field(2.5, 2.0, 0.5))
    # outcrops: noisy domes of rock
    for _ in range(sec.outcrops):
        cx = rng.uniform(x[0], x[-1])
        cy = rng.uniform(y[0], y[-1])
        R = rng.uniform(*sec.outcrop_radius_m)
        H = rng.uniform(*sec.outcrop_height_m)
        r = np.hypot(X - cx, Y - cy)
        near = r < 2.0 * R
        if not near.any():
            continue
        ang = np.arctan2(Y[near] - cy, X[near] - cx)
        k = rng.integers(3, 7)
        wob = 1.0 + 0.25 * np.sin(k * ang + rng.uniform(0, 6.3)) + 0.1 * np.sin(
            2 * k * ang + rng.uniform(0, 6.3)
        )
        u = r[near] / (R * wob)
        h = H * smoothstep(0.0, 1.0, 1.0 - u) ** 0.8
        z[near] -= h
        w_rock[near] = np.maximum(w_rock[near], smoothstep(0.95, 0.6, u))
    rough = field(2.0, 1.5, 0.4)
    z -= 0.05 * w_rock * rough
    # boulders: smooth bumps of rock
    if sec.boulders:
        bx = rng.uniform(x[0], x[-1], sec.boulders)
        by = rng.uniform(y[0], y[-1], sec.boulders)
        br = rng.uniform(*sec.boulder_radius_m, sec.boulders)
        for cx, cy, R in zip(bx, by, br, strict=True):
            j0 = max(int((cx - R - x[0]) / cell), 0)
            j1 = min(int((cx + R - x[0]) / cell) + 2, nx)
            i0 = max(int((cy - R - y[0]) / cell), 0)
            i1 = min(int((cy + R - y[0]) / cell) + 2, ny)
            if j0 >= j1 or i0 >= i1:
                continue
            sub = np.hypot(X[i0:i1, j0:j1] - cx, Y[i0:i1, j0:j1] - cy) / R
            bump = 0.75 * R * np.clip(1.0 - sub**2, 0.0, 1.0) ** 1.5
            z[i0:i1, j0:j1] -= bump
            w_rock[i0:i1, j0:j1] = np.maximum(w_rock[i0:i1, j0:j1], (sub < 0.85).astype(float))
    w_rock = np.clip(w_rock, 0.0, 1.0)
    w_grav = np.clip(w_grav, 0.0, 1.0) * (1.0 - w_rock)
    w_sand = np.clip(1.0 - w_rock - w_grav, 0.0, 1.0)
    if sec.ripple_amplitude_m > 0:
        phi = rng.uniform(0, np.pi)
        phase = 2.0 * field(3.0, 4.0, 1.0)
        rip = np.sin(2 * np.pi * (X * np.cos(phi) + Y * np.sin(phi)) / sec.ripple_wavelength_m
                     + phase)
        z += sec.ripple_amplitude_m * rip * w_sand
    bright = 1.0 + 0.12 * field(2.0, 5.0)
    mat = np.stack([w_sand, w_grav, w_rock, bright], axis=-1).astype(np.float32)
    hf = HeightField(z.astype(np.float32), float(x[0]), float(y[0]), cell, mat)
    limit_slope(hf, sec.max_slope)
    return hf


def limit_slope(hf: HeightField, max_slope: float, iterations: int = 8) -> float:
    """Smooth the steepest places until the gradient is at most ``max_slope``."""
    g = hf.update_slope()
    for _ in range(iterations):
        if g <= max_slope:
            break
        d = hf.depth.astype(np.float64)
        gx = np.zeros_like(d)
        gy = np.zeros_like(d)
        gx[:, :-1] = np.abs(np.diff(d, axis=1)) / hf.cell
        gy[:-1, :] = np.abs(np.diff(d, axis=0)) / hf.cell
        steep = np.hypot(gx, gy) > 0.9 * max_slope
        mask = gaussian_filter(steep.astype(float), 2.0) > 0.01
        blurred = gaussian_filter(d, 1.0)
        hf.depth = np.where(mask, blurred, d).astype(np.float32)
        g = hf.update_slope()
    return g

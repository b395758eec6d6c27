"""Synthetic worlds as surface point clouds, for tests, benchmarks and the planning CLI.

Small pure functions (no I/O, seeded RNGs): a wavy seabed, boxes, spheres and a "mountain"
(a Gaussian hill rising from the seabed), and three named worlds built from them. Frames are
NED: z grows with depth, so the seabed is at the largest z of a world and a mountain rises
towards smaller z. ``sensor_scan`` samples a perfect-perception scan around a sensor: the world
points within range, occlusion ignored (the simulator's clouds replace these once it exists).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = [
    "World",
    "seabed",
    "box_surface",
    "sphere_surface",
    "mountain",
    "exploration_field",
    "mountain_world",
    "box_world",
    "WORLDS",
    "make_world",
    "sensor_scan",
    "random_rays",
]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class World:
    """A named world: surface points (N, 3) in NED and the box [lo, hi] it lives in."""

    name: str
    points_m: FloatArray
    lo_m: FloatArray
    hi_m: FloatArray
    start_m: FloatArray
    goal_m: FloatArray


def seabed(
    lo_xy: tuple[float, float],
    hi_xy: tuple[float, float],
    depth_m: float,
    spacing_m: float = 0.25,
    amplitude_m: float = 0.5,
    wavelength_m: float = 20.0,
) -> FloatArray:
    """Points on a gently undulating seabed z = depth + a*sin(x/L)*cos(y/L)."""
    xs = np.arange(lo_xy[0], hi_xy[0] + 1e-9, spacing_m)
    ys = np.arange(lo_xy[1], hi_xy[1] + 1e-9, spacing_m)
    x, y = np.meshgrid(xs, ys, indexing="ij")
    k = 2.0 * math.pi / wavelength_m
    z = depth_m + amplitude_m * np.sin(k * x) * np.cos(k * y)
    return np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)


def box_surface(
    centre_m: npt.ArrayLike, size_m: npt.ArrayLike, spacing_m: float = 0.25
) -> FloatArray:
    """Points on the six faces of an axis-aligned box."""
    c = np.asarray(centre_m, dtype=np.float64)
    s = np.asarray(size_m, dtype=np.float64)
    lo = c - s / 2.0
    hi = c + s / 2.0
    axes = [
        np.linspace(lo[i], hi[i], max(2, int(math.ceil(s[i] / spacing_m)) + 1)) for i in range(3)
    ]
    out = []
    for a in range(3):
        b, d = [i for i in range(3) if i != a]
        u, v = np.meshgrid(axes[b], axes[d], indexing="ij")
        for val in (lo[a], hi[a]):
            f = np.empty((u.size, 3))
            f[:, a] = val
            f[:, b] = u.ravel()
            f[:, d] = v.ravel()
            out.append(f)
    return np.unique(np.concatenate(out), axis=0)


def sphere_surface(centre_m: npt.ArrayLike, radius_m: float, spacing_m: float = 0.25) -> FloatArray:
    """Roughly evenly spaced points on a sphere (Fibonacci lattice)."""
    c = np.asarray(centre_m, dtype=np.float64)
    n = max(8, int(4.0 * math.pi * radius_m * radius_m / (spacing_m * spacing_m)))
    i = np.arange(n) + 0.5
    phi = np.arccos(1.0 - 2.0 * i / n)
    theta = math.pi * (1.0 + math.sqrt(5.0)) * i
    d = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)
    return c + radius_m * d


def mountain(
    centre_xy: tuple[float, float],
    height_m: float,
    sigma_m: float,
    seabed_depth_m: float,
    spacing_m: float = 0.25,
) -> FloatArray:
    """Surface of a Gaussian hill of the given height rising (towards -z) from the seabed."""
    r = 3.0 * sigma_m
    xs = np.arange(centre_xy[0] - r, centre_xy[0] + r + 1e-9, spacing_m)
    ys = np.arange(centre_xy[1] - r, centre_xy[1] + r + 1e-9, spacing_m)
    x, y = np.meshgrid(xs, ys, indexing="ij")
    d2 = (x - centre_xy[0]) ** 2 + (y - centre_xy[1]) ** 2
    z = seabed_depth_m - height_m * np.exp(-d2 / (2.0 * sigma_m * sigma_m))
    pts = [np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)]
    # steep flanks get vertical fill so the surface has no holes at the grid resolution
    for axis in (0, 1):
        za = z[:-1, :] if axis == 0 else z[:, :-1]
        zb = z[1:, :] if axis == 0 else z[:, 1:]
        xa = x[:-1, :] if axis == 0 else x[:, :-1]
        ya = y[:-1, :] if axis == 0 else y[:, :-1]
        z0 = np.minimum(za, zb).ravel()
        dz = np.abs(za - zb).ravel()
        n = np.floor(dz / spacing_m).astype(np.int64)
        sel = n > 0
        if not np.any(sel):
            continue
        reps = n[sel]
        k = np.arange(reps.sum()) - np.repeat(np.cumsum(reps) - reps, reps)
        zf = np.repeat(z0[sel], reps) + (k + 0.5) * spacing_m
        pts.append(
            np.column_stack(
                [np.repeat(xa.ravel()[sel], reps), np.repeat(ya.ravel()[sel], reps), zf]
            )
        )
    return np.concatenate(pts)


def exploration_field(seed: int = 7, spacing_m: float = 0.35) -> World:
    """100 x 100 x 30 m: seabed at 30 m depth, 25 spheres (r 4-8 m) and 25 boxes (4-12 m).

    The straight line from start (5, 5, 15) to goal (95, 95, 15) is blocked by a sphere at the
    centre, like the test world of the planning-libraries reference.
    """
    rng = np.random.default_rng(seed)
    lo = np.array([0.0, 0.0, 0.0])
    hi = np.array([100.0, 100.0, 30.0])
    parts = [seabed((0.0, 0.0), (100.0, 100.0), 29.5, spacing_m * 2.0, 0.3, 25.0)]
    for k in range(25):
        c = rng.uniform([12.0, 12.0, 4.0], [88.0, 88.0, 26.0])
        if k == 0:
            c = np.array([50.0, 50.0, 15.0])
        parts.append(sphere_surface(c, float(rng.uniform(4.0, 8.0)), spacing_m))
    for _ in range(25):
        c = rng.uniform([12.0, 12.0, 4.0], [88.0, 88.0, 26.0])
        parts.append(box_surface(c, rng.uniform(4.0, 12.0, 3), spacing_m))
    pts = np.concatenate(parts)
    inside = np.all((pts >= lo) & (pts < hi), axis=1)
    return World(
        "exploration_field",
        pts[inside],
        lo,
        hi,
        np.array([5.0, 5.0, 15.0]),
        np.array([95.0, 95.0, 15.0]),
    )


def mountain_world(with_mountain: bool = True, spacing_m: float = 0.25) -> World:
    """Figure 14.17 set-up: a 60 x 30 x 20 m area with a flat seabed at 18 m depth and, if
    asked, a 14 m high mountain across the straight line from start (5, 15, 10) to goal
    (55, 15, 10)."""
    lo = np.array([0.0, 0.0, 0.0])
    hi = np.array([60.0, 30.0, 20.0])
    parts = [seabed((0.0, 0.0), (60.0, 30.0), 18.0, spacing_m, 0.2, 30.0)]
    if with_mountain:
        parts.append(mountain((30.0, 15.0), 14.0, 4.0, 18.0, spacing_m))
    pts = np.concatenate(parts)
    inside = np.all((pts >= lo) & (pts < hi), axis=1)
    return World(
        "mountain" if with_mountain else "flat",
        pts[inside],
        lo,
        hi,
        np.array([5.0, 15.0, 10.0]),
        np.array([55.0, 15.0, 10.0]),
    )


def box_world(spacing_m: float = 0.25) -> World:
    """A 40 x 20 x 12 m area with a seabed and a row of three boxes to weave through."""
    lo = np.array([0.0, 0.0, 0.0])
    hi = np.array([40.0, 20.0, 12.0])
    parts = [seabed((0.0, 0.0), (40.0, 20.0), 11.5, spacing_m, 0.1, 20.0)]
    for cx, cy in ((12.0, 7.0), (20.0, 13.0), (28.0, 7.0)):
        parts.append(box_surface((cx, cy, 6.0), (4.0, 6.0, 12.0), spacing_m))
    pts = np.concatenate(parts)
    inside = np.all((pts >= lo) & (pts < hi), axis=1)
    return World(
        "boxes", pts[inside], lo, hi, np.array([3.0, 10.0, 6.0]), np.array([37.0, 10.0, 6.0])
    )


WORLDS = {
    "exploration_field": exploration_field,
    "mountain": mountain_world,
    "boxes": box_world,
}


def make_world(name: str) -> World:
    """One of ``WORLDS`` by name."""
    try:
        return WORLDS[name]()
    except KeyError:
        raise ValueError(f"unknown world {name!r} (known: {', '.join(WORLDS)})") from None


def sensor_scan(
    world_points_m: npt.ArrayLike, sensor_m: npt.ArrayLike, max_range_m: float = 7.0
) -> FloatArray:
    """World points within ``max_range_m`` of the sensor (no occlusion)."""
    p = np.asarray(world_points_m, dtype=np.float64)
    s = np.asarray(sensor_m, dtype=np.float64)
    d2 = np.sum((p - s) ** 2, axis=1)
    return p[d2 <= max_range_m * max_range_m]


def random_rays(
    sensor_m: npt.ArrayLike,
    n: int,
    max_range_m: float = 7.0,
    min_range_m: float = 1.0,
    seed: int = 0,
) -> FloatArray:
    """End points of ``n`` rays in uniformly random directions, ranges in [min, max]."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = rng.uniform(min_range_m, max_range_m, size=(n, 1))
    return np.asarray(sensor_m, dtype=np.float64) + d * r

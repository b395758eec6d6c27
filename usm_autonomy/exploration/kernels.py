"""Numba kernels of frontier exploration (section 14.4): few on purpose, compile time counts.

- :func:`frontier_update` re-evaluates the frontier flag of the cells an occupancy update
  changed and of their face neighbours (the dirty region), inside a geofence box;
- :func:`label_clusters` groups frontier cells into Euclidean clusters: cells within
  ``radius`` cells of each other (Chebyshev cube) are connected, a cluster is a connected
  component (DBSCAN with ``min_pts = 1``; small clusters are dropped by the caller);
- :func:`geometric_medians` runs Weiszfeld's iteration (eq. 14.10) per cluster with the
  Vardi-Zhang modification when an iterate lands on a sample, which keeps it convergent;
- :func:`box_counts` counts unknown / free / occupied cells in a box around each candidate
  (information gain and obstacle proximity).

The map is read straight from the occupancy log-odds (NaN = unknown, ``>= thres`` occupied),
so no label grid has to be built per update.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

__all__ = ["frontier_update", "label_clusters", "geometric_medians", "box_counts"]


@numba.njit(cache=True, nogil=True, inline="always")
def _is_frontier(
    flat: npt.NDArray[np.float32],
    thres: float,
    i: int,
    j: int,
    k: int,
    ny: int,
    nz: int,
    lo: npt.NDArray[np.int64],
    hi: npt.NDArray[np.int64],
) -> bool:
    if i < lo[0] or i >= hi[0] or j < lo[1] or j >= hi[1] or k < lo[2] or k >= hi[2]:
        return False
    v = flat[(i * ny + j) * nz + k]
    if math.isnan(v) or v >= thres:
        return False
    for a in range(6):
        di = 0
        dj = 0
        dk = 0
        if a == 0:
            di = -1
        elif a == 1:
            di = 1
        elif a == 2:
            dj = -1
        elif a == 3:
            dj = 1
        elif a == 4:
            dk = -1
        else:
            dk = 1
        ii = i + di
        jj = j + dj
        kk = k + dk
        if ii < lo[0] or ii >= hi[0] or jj < lo[1] or jj >= hi[1] or kk < lo[2] or kk >= hi[2]:
            continue
        if math.isnan(flat[(ii * ny + jj) * nz + kk]):
            return True
    return False


@numba.njit(cache=True, nogil=True)
def frontier_update(
    logodds: npt.NDArray[np.float32],
    thres: float,
    frontier: npt.NDArray[np.uint8],
    lo: npt.NDArray[np.int64],
    hi: npt.NDArray[np.int64],
    cells: npt.NDArray[np.int64],
    with_neighbours: bool,
    out_on: npt.NDArray[np.int64],
    out_off: npt.NDArray[np.int64],
) -> tuple[int, int]:
    """Re-evaluate the frontier flag of ``cells`` (flat indices) and, with
    ``with_neighbours``, of their six face neighbours; returns (cells set, cells cleared),
    whose flat indices go to ``out_on`` / ``out_off`` (room for 7 per cell needed).

    A frontier cell is free, inside the geofence box ``[lo, hi)`` (cell indices) and has an
    unknown face neighbour inside the box (section 14.4).
    """
    nx, ny, nz = logodds.shape
    flat = logodds.ravel()
    fr = frontier.ravel()
    n_on = 0
    n_off = 0
    reach = 1 if with_neighbours else 0
    for c in cells:
        i0 = c // (ny * nz)
        j0 = (c // nz) % ny
        k0 = c % nz
        for a in range(7 if reach else 1):
            i = i0
            j = j0
            k = k0
            if a == 1:
                i -= 1
            elif a == 2:
                i += 1
            elif a == 3:
                j -= 1
            elif a == 4:
                j += 1
            elif a == 5:
                k -= 1
            elif a == 6:
                k += 1
            if i < 0 or i >= nx or j < 0 or j >= ny or k < 0 or k >= nz:
                continue
            f = (i * ny + j) * nz + k
            now = _is_frontier(flat, thres, i, j, k, ny, nz, lo, hi)
            if now and fr[f] == 0:
                fr[f] = 1
                out_on[n_on] = f
                n_on += 1
            elif not now and fr[f] != 0:
                fr[f] = 0
                out_off[n_off] = f
                n_off += 1
    return n_on, n_off


@numba.njit(cache=True, nogil=True)
def label_clusters(
    cells: npt.NDArray[np.int64],
    shape: npt.NDArray[np.int64],
    scratch: npt.NDArray[np.int32],
    radius: int,
    chunk: int,
    labels: npt.NDArray[np.int64],
) -> int:
    """Connected components of ``cells`` (flat indices) where cells within ``radius`` cells on
    every axis are neighbours; writes a cluster id per cell into ``labels``, returns the count.

    With ``chunk > 0`` only cells of the same ``chunk``-cell block are connected: the divisive
    step that cuts large frontier surfaces into sensor-sized clusters ([169]).

    ``scratch`` is a flat int32 grid of the map's size holding -1 everywhere; it is restored.
    """
    ny = shape[1]
    nz = shape[2]
    nx = shape[0]
    n = cells.shape[0]
    for m in range(n):
        scratch[cells[m]] = m
        labels[m] = -1
    stack = np.empty(n, np.int64)
    n_clusters = 0
    for seed in range(n):
        if labels[seed] >= 0:
            continue
        labels[seed] = n_clusters
        top = 0
        stack[top] = seed
        top += 1
        while top > 0:
            top -= 1
            m = stack[top]
            c = cells[m]
            i0 = c // (ny * nz)
            j0 = (c // nz) % ny
            k0 = c % nz
            ia, ib = max(i0 - radius, 0), min(i0 + radius + 1, nx)
            ja, jb = max(j0 - radius, 0), min(j0 + radius + 1, ny)
            ka, kb = max(k0 - radius, 0), min(k0 + radius + 1, nz)
            if chunk > 0:
                ia, ib = max(ia, (i0 // chunk) * chunk), min(ib, (i0 // chunk + 1) * chunk)
                ja, jb = max(ja, (j0 // chunk) * chunk), min(jb, (j0 // chunk + 1) * chunk)
                ka, kb = max(ka, (k0 // chunk) * chunk), min(kb, (k0 // chunk + 1) * chunk)
            for i in range(ia, ib):
                for j in range(ja, jb):
                    for k in range(ka, kb):
                        q = scratch[(i * ny + j) * nz + k]
                        if q >= 0 and labels[q] < 0:
                            labels[q] = n_clusters
                            stack[top] = q
                            top += 1
        n_clusters += 1
    for m in range(n):
        scratch[cells[m]] = -1
    return n_clusters


@numba.njit(cache=True, nogil=True)
def geometric_medians(
    points: npt.NDArray[np.float64],
    starts: npt.NDArray[np.int64],
    tol: float,
    max_iter: int,
    out: npt.NDArray[np.float64],
    iters: npt.NDArray[np.int64],
) -> None:
    """Geometric median of each segment ``points[starts[c]:starts[c+1]]`` (eq. 14.10).

    Weiszfeld's update ``y+ = sum(x_j / d_j) / sum(1 / d_j)`` from the centroid; when the
    iterate coincides with ``eta`` samples (d_j <= 1e-12) the Vardi-Zhang step
    ``y+ = (1 - eta / r) T(y) + min(1, eta / r) y`` with ``r = |sum (x_j - y) / d_j|`` is taken
    instead, and ``r <= eta`` proves ``y`` optimal. ``iters[c]`` is the iteration count,
    negative when ``max_iter`` was reached before the step fell below ``tol``.
    """
    n_c = starts.shape[0] - 1
    for c in range(n_c):
        a = starts[c]
        b = starts[c + 1]
        m = b - a
        y0 = 0.0
        y1 = 0.0
        y2 = 0.0
        for s in range(a, b):
            y0 += points[s, 0]
            y1 += points[s, 1]
            y2 += points[s, 2]
        y0 /= m
        y1 /= m
        y2 /= m
        it = 0
        done = m <= 2  # one or two points: the centroid is a median
        while not done and it < max_iter:
            it += 1
            w = 0.0
            t0 = 0.0
            t1 = 0.0
            t2 = 0.0
            r0 = 0.0
            r1 = 0.0
            r2 = 0.0
            eta = 0
            for s in range(a, b):
                d0 = points[s, 0] - y0
                d1 = points[s, 1] - y1
                d2 = points[s, 2] - y2
                d = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                if d <= 1e-12:
                    eta += 1
                    continue
                inv = 1.0 / d
                w += inv
                t0 += points[s, 0] * inv
                t1 += points[s, 1] * inv
                t2 += points[s, 2] * inv
                r0 += d0 * inv
                r1 += d1 * inv
                r2 += d2 * inv
            if w == 0.0:  # every sample at y
                break
            t0 /= w
            t1 /= w
            t2 /= w
            if eta == 0:
                n0, n1, n2 = t0, t1, t2
            else:
                r = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
                if r <= eta:  # y is the geometric median (Vardi-Zhang optimality)
                    break
                g = eta / r
                n0 = (1.0 - g) * t0 + g * y0
                n1 = (1.0 - g) * t1 + g * y1
                n2 = (1.0 - g) * t2 + g * y2
            step = math.sqrt((n0 - y0) ** 2 + (n1 - y1) ** 2 + (n2 - y2) ** 2)
            y0, y1, y2 = n0, n1, n2
            if step < tol:
                done = True
        out[c, 0] = y0
        out[c, 1] = y1
        out[c, 2] = y2
        iters[c] = it if (done or it < max_iter) else -it


@numba.njit(cache=True, nogil=True)
def box_counts(
    logodds: npt.NDArray[np.float32],
    thres: float,
    centres: npt.NDArray[np.int64],
    half: npt.NDArray[np.int64],
    lo: npt.NDArray[np.int64],
    hi: npt.NDArray[np.int64],
    out: npt.NDArray[np.int64],
) -> None:
    """Unknown, free and occupied cell counts (``out[m] = [u, f, o]``) in the box of
    ``+-half`` cells around each centre cell, clipped to ``[lo, hi)``."""
    nx, ny, nz = logodds.shape
    flat = logodds.ravel()
    for m in range(centres.shape[0]):
        u = 0
        f = 0
        o = 0
        i_a = max(centres[m, 0] - half[0], lo[0])
        i_b = min(centres[m, 0] + half[0] + 1, hi[0])
        j_a = max(centres[m, 1] - half[1], lo[1])
        j_b = min(centres[m, 1] + half[1] + 1, hi[1])
        k_a = max(centres[m, 2] - half[2], lo[2])
        k_b = min(centres[m, 2] + half[2] + 1, hi[2])
        for i in range(i_a, i_b):
            for j in range(j_a, j_b):
                base = (i * ny + j) * nz
                for k in range(k_a, k_b):
                    v = flat[base + k]
                    if math.isnan(v):
                        u += 1
                    elif v >= thres:
                        o += 1
                    else:
                        f += 1
        out[m, 0] = u
        out[m, 1] = f
        out[m, 2] = o

"""Mapping benchmark: ray-cast insertion of a 20,000-point cloud (7 m rays, 0.5 m voxels) against
pyoctomap on the same cloud in the same run, label agreement, distance-field updates.

Each cloud is inserted twice over: exact (every ray to its own end point, pyoctomap's default)
and discretized (end points moved to their cell centres, one ray per end cell: our
``discretize=True`` against pyoctomap's ``insertPointCloud(..., discretize=True)``).

Run: .venv/bin/python benchmarks/bench_mapping.py [--repeats N]
Targets (issue 6): insertion <= 20 ms and >= 20x faster than pyoctomap.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from usm_autonomy.mapping import synthetic
from usm_autonomy.mapping.distance_field import DistanceField
from usm_autonomy.mapping.occupancy import GridSpec, OccupancyMap


def clouds() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Two 20,000-point clouds: random 7 m rays, and a perfect-perception scan of the field."""
    sensor = np.array([50.2, 50.1, 22.3])
    out = {"random rays 1-7 m": (synthetic.random_rays(sensor, 20_000, 7.0, 1.0, seed=1), sensor)}
    # perfect perception near the seabed: a dense seabed patch, a sphere and a box in range
    s2 = np.array([20.0, 20.0, 26.0])
    world = np.concatenate([
        synthetic.seabed((10.0, 10.0), (30.0, 30.0), 29.5, 0.06, 0.3, 25.0),
        synthetic.sphere_surface([24.0, 21.0, 25.0], 2.5, 0.06),
        synthetic.box_surface([17.0, 16.0, 27.0], [3.0, 2.0, 5.0], 0.06),
    ])
    scan = synthetic.sensor_scan(world, s2, 7.0)
    rng = np.random.default_rng(0)
    scan = scan[rng.choice(scan.shape[0], min(20_000, scan.shape[0]), replace=False)]
    out[f"surface scan ({scan.shape[0]} pts)"] = (scan, s2)
    out["rays all at 7 m"] = (synthetic.random_rays(sensor, 20_000, 7.0, 6.99, seed=2), sensor)
    return out


def _time_ours(m: OccupancyMap, pts: np.ndarray, sensor: np.ndarray, disc: bool) -> float:
    m.clear()
    t0 = time.perf_counter()
    m.insert_cloud(pts, sensor, discretize=disc)
    return time.perf_counter() - t0


def _time_theirs(pyoctomap, pts: np.ndarray, sensor: np.ndarray, disc: bool):  # noqa: ANN001
    tree = pyoctomap.OcTree(0.5)
    t0 = time.perf_counter()
    tree.insertPointCloud(pts, sensor, max_range=7.0, discretize=disc)
    return time.perf_counter() - t0, tree


def bench_insertion(repeats: int) -> None:
    """Both sides timed interleaved in the same run; the minimum of ``repeats`` runs each (the
    machine is shared: the minimum is the least disturbed run of either)."""
    spec = GridSpec.from_bounds([0, 0, 0], [100, 100, 30], 0.5)
    warm = OccupancyMap(spec)
    warm.insert_cloud(np.array([[1.0, 1.0, 1.0]]), [2.0, 2.0, 2.0])
    try:
        import pyoctomap
    except ImportError:
        pyoctomap = None
        print("pyoctomap not installed: no comparison (pip install pyoctomap)")
    centres = spec.centre_of(np.argwhere(np.ones(spec.shape, bool)))
    if pyoctomap is not None:
        # what pyoctomap spends besides ray casting: 20,000 points in the sensor's own voxel
        # (rays of length ~0): building the C++ cloud row by row, its Python-level discretize
        s0 = np.array([50.2, 50.1, 22.3])
        blob = s0 + np.random.default_rng(0).uniform(-0.04, 0.04, (20_000, 3)) - spec.origin
        for disc in (False, True):
            t = min(_time_theirs(pyoctomap, blob, s0 - spec.origin, disc)[0] for _ in range(9))
            print(f"pyoctomap binding overhead, 20,000 points, {'discretized' if disc else 'exact'}"
                  f": {t * 1e3:.2f} ms (part of its figures below)")
    for name, (pts, sensor) in clouds().items():
        near = centres[np.linalg.norm(centres - sensor, axis=1) < 7.6]
        for disc in (False, True):
            mode = "discretized" if disc else "exact      "
            m = OccupancyMap(spec)
            ours: list[float] = []
            theirs: list[float] = []
            tree = None
            for _ in range(repeats):
                ours.append(_time_ours(m, pts, sensor, disc))
                if pyoctomap is not None:
                    o = spec.origin
                    dt, tree = _time_theirs(pyoctomap, pts - o, sensor - o, disc)
                    theirs.append(dt)
            res = m.insert_cloud(pts, sensor, discretize=disc)
            t_ours = min(ours)
            line = (
                f"insert {name:24s} {mode} ({res.n_rays_cast:5d} rays) ours "
                f"{t_ours * 1e3:6.2f} ms (<= 20 ms)"
            )
            if tree is not None:
                t_theirs = min(theirs)
                theirs_lab = np.asarray(tree.getLabels(near - spec.origin))
                agree = float(np.mean(m.labels(near) == theirs_lab))
                line += (
                    f" | pyoctomap {t_theirs * 1e3:6.2f} ms | speed-up {t_theirs / t_ours:5.1f}x "
                    f"(>= 20x) | labels agree {agree * 100:.2f} % of {near.shape[0]} cells"
                )
            print(line)


def bench_distance_field() -> None:
    w = synthetic.exploration_field()
    spec = GridSpec.from_bounds(w.lo_m, w.hi_m, 0.5)
    occ = OccupancyMap(spec)
    occ.set_occupied(w.points_m)
    t0 = time.perf_counter()
    field = DistanceField.from_map(occ, 5.0)
    t_full = time.perf_counter() - t0
    sensor = np.array([31.0, 40.0, 24.0])
    scan = synthetic.sensor_scan(synthetic.exploration_field(spacing_m=0.12).points_m, sensor, 7)
    res = occ.insert_cloud(scan[:20_000], sensor)
    t0 = time.perf_counter()
    field.update(occ, res.changed_flat)
    t_inc = time.perf_counter() - t0
    t0 = time.perf_counter()
    n_front = occ.frontier_cells().shape[0]
    t_front = time.perf_counter() - t0
    pts50 = w.points_m[np.random.default_rng(0).choice(w.points_m.shape[0], 50_000, False)]
    long_rays = OccupancyMap(spec, max_range_m=-1.0)
    centre = np.array([50.3, 50.2, 2.1])
    t0 = time.perf_counter()
    long_rays.insert_cloud(pts50, centre)
    t_long = time.perf_counter() - t0
    line = f"context: 50,000 surface points, unlimited range from {centre.tolist()}: ours "
    line += f"{t_long * 1e3:.1f} ms"
    try:
        import pyoctomap

        tree = pyoctomap.OcTree(0.5)
        t0 = time.perf_counter()
        tree.insertPointCloud(pts50 - spec.origin, centre - spec.origin, max_range=-1.0)
        t_po = time.perf_counter() - t0
        line += f", pyoctomap {t_po * 1e3:.1f} ms ({t_po / t_long:.1f}x)"
    except ImportError:
        pass
    print(line)
    print(
        f"distance field {spec.shape} ({spec.n_cells / 1e6:.1f} M cells): full EDT "
        f"{t_full:.2f} s, update after a scan ({res.changed_flat.size} changed cells) "
        f"{t_inc * 1e3:.1f} ms; frontier extraction {t_front * 1e3:.0f} ms ({n_front} cells)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args()
    bench_insertion(args.repeats)
    bench_distance_field()


if __name__ == "__main__":
    main()

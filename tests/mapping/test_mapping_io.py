"""Map files, OctoMap binary streams (read back by FCL and OctoMap), point-cloud files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from usm_autonomy.mapping.io import (
    load_map,
    load_point_cloud,
    octomap_binary_stream,
    save_map,
    save_point_cloud,
    write_bt,
)
from usm_autonomy.mapping.occupancy import GridSpec, MapError, OccupancyMap


def random_map(seed: int = 0) -> OccupancyMap:
    rng = np.random.default_rng(seed)
    m = OccupancyMap(GridSpec.from_bounds([-10, -8, -3], [10, 8, 5], 0.5))
    m.insert_cloud(rng.uniform([-9, -7, -2], [9, 7, 4], (400, 3)), [0.2, 0.1, 0.3])
    m.set_occupied(rng.uniform([-10, -8, -3], [10, 8, 5], (200, 3)))
    return m


def test_save_and_load_round_trip(tmp_path: Path) -> None:
    m = random_map()
    p = save_map(m, tmp_path / "map")
    back = load_map(p)
    assert back.spec == m.spec and back.params == m.params and back.version == m.version
    assert np.array_equal(np.isnan(back.logodds), np.isnan(m.logodds))
    assert np.allclose(np.nan_to_num(back.logodds), np.nan_to_num(m.logodds))
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(MapError, match="cannot read map"):
        load_map(tmp_path / "bad.npz")
    with pytest.raises(MapError, match="not found"):
        load_map(tmp_path / "missing.npz")


def test_octomap_stream_matches_boxes_in_fcl() -> None:
    fcl = pytest.importorskip("fcl")
    m = random_map(1)
    spec = m.spec
    idx = np.argwhere(m.occupied_mask())
    stream, _ = octomap_binary_stream(idx, spec.shape)
    tree = fcl.CollisionObject(
        fcl.OcTree(spec.resolution_m, np.frombuffer(stream, np.int8).tolist()),
        fcl.Transform(spec.origin),
    )
    boxes = [fcl.CollisionObject(fcl.Box(0.5, 0.5, 0.5), fcl.Transform(c))
             for c in spec.centre_of(idx)]
    mgr = fcl.DynamicAABBTreeCollisionManager()
    mgr.registerObjects(boxes)
    mgr.setup()
    rng = np.random.default_rng(2)
    hits = 0
    for c in rng.uniform(spec.lo_m, spec.hi_m, (400, 3)):
        o = fcl.CollisionObject(fcl.Sphere(0.4), fcl.Transform(c))
        a = fcl.collide(o, tree, fcl.CollisionRequest(), fcl.CollisionResult()) > 0
        cd = fcl.CollisionData(request=fcl.CollisionRequest())
        mgr.collide(o, cd, fcl.defaultCollisionCallback)
        assert a == cd.result.is_collision
        hits += a
    assert hits > 20


def test_bt_file_reads_back_in_octomap(tmp_path: Path) -> None:
    pyoctomap = pytest.importorskip("pyoctomap")
    m = random_map(3)
    p = write_bt(m, tmp_path / "map.bt")
    tree = pyoctomap.OcTree(str(p).encode())
    occ_c = m.occupied_centres() - m.spec.origin
    assert tree.getNumLeafNodes() == occ_c.shape[0]
    assert np.all(np.asarray(tree.getLabels(occ_c)) == 1)


def test_point_cloud_files(tmp_path: Path) -> None:
    pts = np.random.default_rng(0).normal(size=(50, 3))
    for name in ("c.npy", "c.ply"):
        back = load_point_cloud(save_point_cloud(pts, tmp_path / name))
        assert np.allclose(back, pts, atol=1e-5)
    np.savez(tmp_path / "c.npz", points=np.vstack([pts, [[np.nan, 0, 0]]]))
    assert load_point_cloud(tmp_path / "c.npz").shape == (50, 3)
    np.save(tmp_path / "flat.npy", np.zeros((5, 2)))
    with pytest.raises(MapError, match=r"shape \(N, 3\)"):
        load_point_cloud(tmp_path / "flat.npy")
    (tmp_path / "c.xyz").write_text("1 2 3\n")
    with pytest.raises(MapError, match="unsupported"):
        load_point_cloud(tmp_path / "c.xyz")
    with pytest.raises(MapError, match="not found"):
        load_point_cloud(tmp_path / "missing.ply")

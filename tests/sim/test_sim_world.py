"""Procedural worlds: determinism, ground-truth queries and the perfect-perception cloud."""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.sim.scenarios import ScenarioFile, load_scenario
from usm_autonomy.sim.terrain import polyline_distance
from usm_autonomy.sim.world import (
    CLASS_DOCK_ENTRANCE,
    CLASS_JUNCTION,
    CLASS_PIPE,
    CLASS_SEABED,
    CLASS_STRUCTURE,
    P_PORTAL,
    build_world,
)


@pytest.fixture(scope="module")
def field():
    scn, _ = load_scenario("pipe_field")
    return scn, build_world(scn)


def _small(seed: int = 3) -> ScenarioFile:
    return ScenarioFile.model_validate({
        "seed": seed,
        "world": {
            "kind": "seabed", "extent_x_m": [-6, 6], "extent_y_m": [-6, 6],
            "seabed": {"depth_m": 10.0, "outcrops": 1, "boulders": 5},
            "pipes": [{"waypoints_m": [[-5, 0], [0, 1], [5, 0]], "hidden_m": [[6.0, 8.0]]}],
        },
    })


def test_same_seed_same_world_other_seed_other_world() -> None:
    a, b, c = build_world(_small(3)), build_world(_small(3)), build_world(_small(4))
    assert np.array_equal(a.seabed.depth, b.seabed.depth)
    assert np.array_equal(a.prims, b.prims)
    assert not np.array_equal(a.seabed.depth, c.seabed.depth)


def test_pipe_field_has_dock_structures_pipe_and_labels(field) -> None:
    scn, w = field
    classes = [i.class_id for i in w.instances]
    assert classes.count(CLASS_STRUCTURE) == 2
    assert classes.count(CLASS_DOCK_ENTRANCE) == 1
    assert classes.count(CLASS_PIPE) == len(scn.world.pipes[0].waypoints_m) - 1
    assert classes.count(CLASS_JUNCTION) == len(scn.world.pipes[0].waypoints_m) - 2
    assert (w.prims[:, 0] == P_PORTAL).sum() == 1
    assert w.instance_class[0] == CLASS_SEABED


def test_pipe_rests_on_the_seabed_with_the_configured_burial(field) -> None:
    scn, w = field
    pipe = w.pipes[0]
    cfg = scn.world.pipes[0]
    ax = pipe.dense_ned
    bottom = ax[:, 2] + pipe.radius_m
    # the sculpted corridor: the seabed under the axis sits burial * D above the pipe bottom
    ground = w.seabed_depth(ax[:, 0], ax[:, 1])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ax[:, :2], axis=0), axis=1))])
    open_ = np.ones(len(s), bool)
    for s0, s1 in cfg.hidden_m:
        open_ &= (s < s0 - 1.0) | (s > s1 + 1.0)
    assert np.median((bottom - ground)[open_]) == pytest.approx(cfg.burial * cfg.diameter_m,
                                                                abs=0.03)
    # the covered section is under sand: the seabed is above the pipe top there
    hid = (s > cfg.hidden_m[0][0] + 0.3) & (s < cfg.hidden_m[0][1] - 0.3)
    assert np.all(ground[hid] < ax[hid, 2] - pipe.radius_m)


def test_perception_cloud_is_within_range_and_sees_the_pipe(field) -> None:
    _, w = field
    p = w.pipes[0].vertices_ned[1] + np.array([0.0, 0.0, -2.0])
    pts, cls = w.perception_cloud(p, 7.0)
    assert len(pts) > 1000
    assert np.linalg.norm(pts - p, axis=1).max() <= 7.0
    assert (cls == CLASS_PIPE).sum() > 50 and (cls == CLASS_SEABED).sum() > 500
    # nothing of the buried (hidden) pipe part is in the cloud
    hid = w.pipes[0].hidden_m[0]
    d, s = polyline_distance(pts[:, 0], pts[:, 1], w.pipes[0].vertices_ned[:, :2])
    pipe_pts = cls == CLASS_PIPE
    assert not np.any(pipe_pts & (s > hid[0] + 0.5) & (s < hid[1] - 0.5) & (d < 0.5))


def test_clearance_and_occupancy(field) -> None:
    _, w = field
    x, y = 20.0, -8.0
    z = float(w.seabed_depth(np.array([x]), np.array([y]))[0])
    c = w.clearance(np.array([[x, y, z - 2.0], [x, y, z + 0.5]]))
    assert c[0] == pytest.approx(2.0, abs=1e-6)
    assert c[1] < 0
    inside = np.array([[8.0, 3.0, z]])  # structure_a footprint
    inside[0, 2] = w.prims[w.prims[:, 19] == CLASS_STRUCTURE][0, 5]
    assert w.occupied(inside)[0]
    assert not w.occupied(np.array([[x, y, z - 2.0]]), margin_m=1.0)[0]


def test_pool_world_is_the_eelume_pool() -> None:
    scn, _ = load_scenario("pool_lin1")
    w = build_world(scn)
    assert w.room[:6].tolist() == [0.0, 6.0, 0.0, 3.5, 0.0, 1.0]
    assert float(w.seabed_depth(np.array([3.0]), np.array([1.0]))[0]) == 1.0
    floor = w.atlas.images[3].astype(float)
    blue = floor[..., 2].mean() > floor[..., 0].mean()  # light blue tiles
    assert blue and floor.min() < 30  # dark AprilGrid cells / objects
    assert sum(1 for i in w.instances if i.name.startswith("object")) == 60

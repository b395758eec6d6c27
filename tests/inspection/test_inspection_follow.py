from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from usm_autonomy.inspection.config import PipeFollowParams, follow_params_from_mission
from usm_autonomy.inspection.mission import cross_track_m
from usm_autonomy.inspection.pipe_follow import (
    Geofence,
    Phase,
    PipeFollower,
    search_pattern,
    voxel_keys,
)

Z_PIPE = 19.7


def pipe_cloud(vertices: list[tuple[float, float]], hidden: list[tuple[float, float]],
               rng: np.random.Generator, outliers: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """Points on a pipe polyline (0.1 m along, 0.1 m lateral noise) minus the hidden arc-length
    ranges, plus seabed outliers near the pipe; returns (points, polyline)."""
    v = np.asarray(vertices, float)
    seg = np.linalg.norm(np.diff(v, axis=0), axis=1)
    s_v = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.arange(0.0, s_v[-1], 0.1)
    keep = np.ones(len(s), bool)
    for a, b in hidden:
        keep &= ~((s >= a) & (s <= b))
    s = s[keep]
    xy = np.column_stack([np.interp(s, s_v, v[:, 0]), np.interp(s, s_v, v[:, 1])])
    xy += rng.normal(0.0, 0.1, xy.shape)
    pts = np.column_stack([xy, Z_PIPE + rng.normal(0, 0.05, len(xy))])
    o = rng.uniform([v[:, 0].min() - 5, v[:, 1].min() - 5], [v[:, 0].max() + 5,
                                                            v[:, 1].max() + 5], (outliers, 2))
    out = np.column_stack([o, np.full(outliers, 20.0)])
    return np.vstack([pts, out]), v


def fly(follower: PipeFollower, cloud: np.ndarray, start: np.ndarray, view_m: float = 7.0,
        max_goals: int = 200) -> tuple[list, np.ndarray]:
    """The vehicle reaches each goal; at every position it sees the points within ``view_m``
    horizontally that are ahead of it (the camera looks forward and down)."""
    p = start.astype(float)
    heading = np.array([1.0, 0.0])
    goals = []

    def look() -> None:
        r = cloud[:, :2] - p[:2]
        vis = (np.linalg.norm(r, axis=1) <= view_m) & (r @ heading >= 0.5)
        follower.add_points(cloud[vis])

    look()
    for _ in range(max_goals):
        g = follower.next_goal(p)
        if g is None:
            break
        goals.append(g)
        step = g.p_ned[:2] - p[:2]
        if np.linalg.norm(step) > 1e-6:
            heading = step / np.linalg.norm(step)
        # see along the way, not only at the goal
        for f in np.linspace(0.25, 1.0, 4):
            p = np.append(p[:2] + 0.25 * step, g.p_ned[2]) if f < 1 else g.p_ned.copy()
            look()
    return goals, p


def test_follows_a_bent_pipe_on_its_axis_without_oscillating() -> None:
    rng = np.random.default_rng(1)
    cloud, poly = pipe_cloud([(10, 3), (16, 4), (24, 1), (31, -3), (38, -4)], [], rng)
    f = PipeFollower(PipeFollowParams(), (8.0, 3.0), (40.0, -4.0), 16.0)
    goals, _ = fly(f, cloud, np.array([8.0, 3.0, 16.0]))
    assert f.phase == Phase.END
    follow = np.array([g.p_ned for g in goals if g.phase == Phase.FOLLOW])
    assert len(follow) >= 5
    xt = cross_track_m(follow[:, :2], poly)
    assert xt.mean() < 0.25 and xt.max() < 0.6
    # goals stay the stand-off above the pipe
    assert np.allclose(follow[:, 2], Z_PIPE - f.params.standoff_m, atol=0.2)
    # no side-to-side swing: signed lateral offsets do not alternate from goal to goal
    seg = np.diff(poly, axis=0)
    signed = []
    for g in follow:
        k = int(np.argmin([np.linalg.norm(g[:2] - (a + b) / 2) for a, b in
                           zip(poly[:-1], poly[1:], strict=True)]))
        d = seg[k] / np.linalg.norm(seg[k])
        r = g[:2] - poly[k]
        signed.append(float(d[0] * r[1] - d[1] * r[0]))
    flips = np.sum(np.diff(np.sign(signed)) != 0)
    assert flips <= len(signed) // 2
    assert np.all(np.abs(signed) < 0.6)


def test_a_hidden_section_longer_than_the_view_is_bridged_along_the_axis() -> None:
    rng = np.random.default_rng(2)
    cloud, poly = pipe_cloud([(10, 0), (45, 0)], [(8.0, 17.0)], rng)  # 9 m covered
    f = PipeFollower(PipeFollowParams(), (8.0, 0.0), (47.0, 0.0), 16.0)
    goals, _ = fly(f, cloud, np.array([8.0, 0.0, 16.0]))
    phases = [g.phase for g in goals]
    assert Phase.BRIDGE in phases
    assert f.phase == Phase.END and f.stats.heads[-1][0] > 40.0


def test_a_hidden_bend_is_found_again_by_an_expanding_search() -> None:
    rng = np.random.default_rng(3)
    # a 50 degree bend inside a 10 m covered section: extrapolating the axis misses it
    bend = (24.0, 0.0)
    far = (bend[0] + 16 * math.cos(math.radians(-50)), bend[1] + 16 * math.sin(math.radians(-50)))
    cloud, poly = pipe_cloud([(10, 0), bend, far], [(9.0, 20.0)], rng)
    f = PipeFollower(PipeFollowParams(), (8.0, 0.0), far, 16.0)
    goals, _ = fly(f, cloud, np.array([8.0, 0.0, 16.0]))
    assert Phase.SEARCH in [g.phase for g in goals]
    assert f.stats.searches >= 1 and f.stats.reacquired >= 1
    assert f.phase == Phase.END


def test_a_pipe_that_ends_raises_the_alert_after_the_configured_expansions() -> None:
    rng = np.random.default_rng(4)
    cloud, _ = pipe_cloud([(10, 0), (20, 0)], [], rng, outliers=50)
    prm = PipeFollowParams(search_expansions=2)
    f = PipeFollower(prm, (8.0, 0.0), (45.0, 0.0), 16.0)
    fences = []
    p = np.array([8.0, 0.0, 16.0])
    f.add_points(cloud[np.linalg.norm(cloud[:, :2] - p[:2], axis=1) < 15])
    for _ in range(200):
        g = f.next_goal(p)
        if f.fence is not None and (not fences or fences[-1] is not f.fence):
            fences.append(f.fence)
        if g is None:
            break
        p = g.p_ned
    assert f.phase == Phase.ALERT and f.next_goal(p) is None
    assert [fc.level for fc in fences] == [0, 1, 2]
    lengths = [fc.length_m for fc in fences]
    assert lengths == pytest.approx([8.0, 12.8, 20.48])
    # every fence starts at the last pipe seen and points along the pipe
    for fc in fences:
        assert fc.origin_xy[0] == pytest.approx(20.0, abs=1.0)
        assert fc.direction_xy @ np.array([1.0, 0.0]) > 0.99


def test_no_pipe_near_the_first_structure_searches_around_it_then_acquires() -> None:
    rng = np.random.default_rng(5)
    cloud, _ = pipe_cloud([(20, 0), (40, 0)], [], rng, outliers=0)
    f = PipeFollower(PipeFollowParams(), (8.0, 0.0), (42.0, 0.0), 16.0)
    g = f.next_goal(np.array([8.0, 0.0, 16.0]))
    assert g is not None and g.phase == Phase.ACQUIRE and "search geofence 1" in g.reason
    goals, _ = fly(f, cloud, g.p_ned)
    assert Phase.FOLLOW in [x.phase for x in goals] and f.phase == Phase.END


def test_search_pattern_sweeps_the_fence_in_lanes() -> None:
    fence = Geofence(np.array([0.0, 0.0]), np.array([0.0, 1.0]), 10.0, 7.0, 0)
    g = search_pattern(fence, 3.0, 17.0)
    assert len(g) == 6  # 3 lanes (odd, centre on the axis), two ends each
    assert np.all(fence.contains(g[:, :2]))
    assert np.allclose(g[:, 2], 17.0)
    loc = fence.local(g[:, :2])
    assert loc[0, 0] == pytest.approx(0) and loc[1, 0] == pytest.approx(10)  # forward
    assert loc[2, 0] == pytest.approx(10) and loc[3, 0] == pytest.approx(0)  # back
    assert sorted(set(np.round(loc[:, 1], 6))) == pytest.approx([-7 / 3, 0.0, 7 / 3])
    assert fence.corners().shape == (4, 2)


def test_bad_input_is_refused_with_a_reason() -> None:
    with pytest.raises(ValueError, match="positive size"):
        Geofence(np.zeros(2), np.array([1.0, 0.0]), 0.0, 3.0, 0)
    with pytest.raises(ValueError, match="lane_spacing_m"):
        search_pattern(Geofence(np.zeros(2), np.array([1.0, 0.0]), 2.0, 3.0, 0), 0.0, 1.0)
    with pytest.raises(ValueError, match="step_m"):
        PipeFollowParams(step_m=0.0)
    with pytest.raises(ValueError, match="observer_source"):
        PipeFollowParams(observer_source="sonar")
    with pytest.raises(ValueError, match="expansion_factor"):
        PipeFollowParams(expansion_factor=0.5)
    with pytest.raises(ValueError, match="same position"):
        PipeFollower(PipeFollowParams(), (1.0, 1.0), (1.0, 1.0), 16.0)
    with pytest.raises(ValueError, match="unknown pipe-following"):
        follow_params_from_mission(SimpleNamespace(), stepsize=3)
    with pytest.raises(ValueError, match="at least 2 vertices"):
        cross_track_m([[0.0, 0.0]], [[1.0, 1.0]])


def test_parameters_come_from_the_mission_section_with_defaults() -> None:
    m = SimpleNamespace(pipe_mode="follow", follow_step_m=3.0, search_expansions=5)
    p = follow_params_from_mission(m, observer_source="truth_frame")
    assert (p.step_m, p.search_expansions, p.observer_source) == (3.0, 5, "truth_frame")
    assert p.standoff_m == PipeFollowParams().standoff_m
    assert follow_params_from_mission(SimpleNamespace()).pipe_mode == "prior_map"


def test_points_are_merged_per_voxel_and_cross_track_is_horizontal() -> None:
    f = PipeFollower(PipeFollowParams(), (0.0, 0.0), (10.0, 0.0), 16.0)
    p = np.array([[1.0, 1.0, 19.0], [1.01, 1.02, 19.03], [5.0, 1.0, 19.0], [np.nan, 0, 0]])
    assert f.add_points(p) == 2 and f.add_points(p) == 0 and len(f.points) == 2
    assert len(set(voxel_keys(np.array([[-0.05, 0, 0], [0.05, 0, 0]])).tolist())) == 2
    d = cross_track_m([[5.0, 2.0], [-3.0, 4.0], [12.0, 0.0]], [[0.0, 0.0], [10.0, 0.0]])
    assert d == pytest.approx([2.0, 5.0, 2.0])


def test_pipe_seen_beyond_the_first_fence_is_found_by_the_expanded_one() -> None:
    rng = np.random.default_rng(6)
    near, _ = pipe_cloud([(10, 0), (20, 0)], [], rng, outliers=0)
    far, _ = pipe_cloud([(31, 0), (45, 0)], [], rng, outliers=0)
    f = PipeFollower(PipeFollowParams(), (8.0, 0.0), (60.0, 0.0), 16.0)
    f.add_points(near)
    p = np.array([8.0, 0.0, 16.0])
    while f.fence is None:  # follow to the end of the visible pipe, bridge, lose it
        g = f.next_goal(p)
        assert g is not None
        p = g.p_ned
    assert f.fence.level == 0 and f.fence.length_m == pytest.approx(8.0)
    f.add_points(far)  # seen from the first fence, but lying beyond it (x > 28)
    levels = []
    while f.phase == Phase.SEARCH:
        levels.append(f.fence.level)
        g = f.next_goal(p)
        assert g is not None
        p = g.p_ned
    # the first fence is swept without success; the expanded one (searches == 2) finds it
    assert set(levels) == {0} and f.stats.searches == 2
    assert f.phase in (Phase.FOLLOW, Phase.BRIDGE) and g.p_ned[0] > 31.0
    assert f.stats.reacquired == 1 and f.axis.head_xy[0] > 40.0

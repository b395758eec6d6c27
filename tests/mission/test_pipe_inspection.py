from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.mission.pipe_inspection import PriorMap, inspection_legs


def prior() -> PriorMap:
    return PriorMap(
        dock_xy=(0.0, 0.0),
        structures=[("a", (8.0, 3.0), 1.6), ("b", (40.0, -4.0), 1.6)],
        pipe_xy=np.array([[9.7, 3.0], [24.0, 1.0], [38.3, -4.0]]),
        seabed_depth_m=20.0,
    )


def test_legs_visit_structure_pipe_structure_dock_in_order() -> None:
    legs = inspection_legs(prior(), transit_altitude_m=4.0, pipe_altitude_m=2.0, pipe_spacing_m=8.0)
    names = [leg.name for leg in legs]
    assert names[0] == "to a" and names[-2] == "to b" and names[-1] == "return to dock"
    pipe = np.array([leg.goal_ned for leg in legs if leg.name.startswith("pipe")])
    assert np.allclose(pipe[0, :2], [9.7, 3.0]) and np.allclose(pipe[-1, :2], [38.3, -4.0])
    assert np.all(np.linalg.norm(np.diff(pipe[:, :2], axis=0), axis=1) <= 8.0 + 1e-9)
    assert np.allclose(pipe[:, 2], 18.0)  # 2 m above the 20 m seabed
    assert legs[-1].goal_ned[2] == pytest.approx(16.0)
    # structures are passed over with clearance above their top (20 - 1.6 = 18.4 m)
    assert legs[0].goal_ned[2] < 18.4


def test_mission_needs_two_structures_and_a_pipe() -> None:
    p = prior()
    with pytest.raises(ValueError, match="two structures"):
        inspection_legs(PriorMap(p.dock_xy, p.structures[:1], p.pipe_xy, 20.0))
    with pytest.raises(ValueError, match="pipe polyline"):
        inspection_legs(PriorMap(p.dock_xy, p.structures, p.pipe_xy[:1], 20.0))

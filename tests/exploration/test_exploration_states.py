"""The figure-14.10 state machine: requests, refusals with reasons, internal events."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from usm_autonomy.exploration.config import ExplorationSection
from usm_autonomy.exploration.selection import weights_for
from usm_autonomy.exploration.states import EXPLORATION_STATES, ExplorationStateMachine
from usm_autonomy.mapping.occupancy import GridSpec

SPEC = GridSpec.from_bounds([-10, -10, 0], [10, 10, 10], 0.5)
GF = ((-5.0, -5.0, 1.0), (5.0, 5.0, 6.0))


def test_explore_inspect_return_terminate() -> None:
    fsm = ExplorationStateMachine(SPEC, home_m=[0.0, 0.0, 1.0])
    assert fsm.state == "IDLE" and set(EXPLORATION_STATES) >= {fsm.state}
    r = fsm.request("EXPLORE", GF)
    assert r.accepted and fsm.state == "EXPLORING" and fsm.geofence is not None
    r = fsm.request("INSPECT", [[1.0, 1.0, 3.0], [2.0, 1.0, 3.0]])
    assert r.accepted and fsm.state == "INSPECTING" and fsm.targets_m.shape == (2, 3)
    assert fsm.inspection_done().accepted and fsm.state == "EXPLORING"  # geofence active
    assert fsm.request("RETURN_HOME").accepted and fsm.state == "RETURNING_HOME"
    assert fsm.home_reached().accepted and fsm.state == "IDLE"
    assert fsm.explore(GF).accepted
    assert fsm.exploration_complete().accepted and fsm.state == "IDLE"
    assert fsm.inspect([[0.0, 0.0, 2.0]]).accepted
    assert fsm.inspection_done().accepted and fsm.state == "IDLE"  # no geofence: IDLE
    for st_req in ("EXPLORE", "INSPECT", "RETURN_HOME"):
        fsm2 = ExplorationStateMachine(SPEC, home_m=[0.0, 0.0, 1.0])
        arg = GF if st_req == "EXPLORE" else ([[1.0, 1.0, 1.0]] if st_req == "INSPECT" else None)
        assert fsm2.request(st_req, arg).accepted
        assert fsm2.request("TERMINATE").accepted and fsm2.state == "IDLE"
        assert fsm2.geofence is None


def _refused(fsm: ExplorationStateMachine, name: str, arg: object, words: str) -> None:
    before = fsm.state
    gf_before = fsm.geofence
    r = fsm.request(name, arg)
    assert not r.accepted, r
    assert words in r.reason, r.reason
    assert fsm.state == before == r.state and fsm.geofence == gf_before


def test_refusals_leave_the_state_unchanged() -> None:
    fsm = ExplorationStateMachine(SPEC)
    _refused(fsm, "EXPLORE", ((0, 0, 1), (1, 1, 1)), "no volume")
    _refused(fsm, "EXPLORE", ((0, 2, 1), (1, 1, 2)), "inverted")
    _refused(fsm, "EXPLORE", ((0, 0, 1), (30, 1, 2)), "outside the map")
    _refused(fsm, "EXPLORE", ((0, 0), (1, 1)), "3-vectors")
    _refused(fsm, "TERMINATE", None, "not allowed in state IDLE")
    _refused(fsm, "INSPECT", np.zeros((0, 3)), "no pipe seen")
    _refused(fsm, "INSPECT", [[0.0, 0.0, 50.0]], "outside the map")
    _refused(fsm, "RETURN_HOME", None, "no home position")
    _refused(fsm, "DANCE", None, "unknown request")
    assert fsm.request("EXPLORE", GF).accepted
    _refused(fsm, "EXPLORE", GF, "not allowed in state EXPLORING")
    assert fsm.request("RETURN_HOME", [0.0, 0.0, 1.0]).accepted
    _refused(fsm, "RETURN_HOME", None, "not allowed in state RETURNING_HOME")
    _refused(fsm, "INSPECT", [[1.0, 1.0, 1.0]], "not allowed")
    assert not fsm.exploration_complete().accepted and fsm.state == "RETURNING_HOME"
    assert len([h for h in fsm.history if not h.accepted]) >= 12


def test_config_section_builds_the_core_objects() -> None:
    sec = ExplorationSection()
    assert sec.weights() == weights_for("combined")
    assert sec.frontier_params().min_cluster_cells == 6
    with pytest.raises(ValidationError):
        ExplorationSection(w_l=-1.0)
    with pytest.raises(ValidationError):
        ExplorationSection(bogus=1)  # type: ignore[call-arg]

from __future__ import annotations

from pathlib import Path

import pytest

from usm_autonomy.mission.hsm import (
    LEAF_STATES,
    MODULE_EVENTS,
    TRANSITIONS,
    MissionStateMachine,
    allowed_triggers,
    mermaid_diagram,
)

TRIGGERS = sorted({t for t, _, _ in TRANSITIONS})

# Path of triggers from the initial state to each leaf state.
ROUTE = {
    "BOOT_HARDWARE": [],
    "BOOT_SENSORS": ["hardware_ok"],
    "BOOT_SLAM": ["hardware_ok", "sensors_ok"],
    "BOOT_READY": ["hardware_ok", "sensors_ok", "slam_initialised"],
    "IDLE": ["hardware_ok", "sensors_ok", "slam_initialised", "boot_complete"],
    "DP": ["hardware_ok", "sensors_ok", "slam_initialised", "boot_complete", "start_mission"],
    "MOVE": [
        "hardware_ok",
        "sensors_ok",
        "slam_initialised",
        "boot_complete",
        "start_mission",
        "path_valid",
    ],
    "ABORT": ["abort"],
}

EXPECTED = {  # the figure-3.2 table written out by hand, independent of TRANSITIONS
    "BOOT_HARDWARE": {
        "hardware_ok": "BOOT_SENSORS",
        "boot_failed": "ABORT",
        "abort": "ABORT",
        "fault": "ABORT",
    },
    "BOOT_SENSORS": {
        "sensors_ok": "BOOT_SLAM",
        "boot_failed": "ABORT",
        "abort": "ABORT",
        "fault": "ABORT",
    },
    "BOOT_SLAM": {
        "slam_initialised": "BOOT_READY",
        "boot_failed": "ABORT",
        "abort": "ABORT",
        "fault": "ABORT",
    },
    "BOOT_READY": {
        "boot_complete": "IDLE",
        "boot_failed": "ABORT",
        "abort": "ABORT",
        "fault": "ABORT",
    },
    "IDLE": {"start_mission": "DP", "hold": "DP", "abort": "ABORT", "fault": "ABORT"},
    "DP": {
        "path_valid": "MOVE",
        "mission_complete": "IDLE",
        "terminate": "IDLE",
        "abort": "ABORT",
        "fault": "ABORT",
    },
    "MOVE": {
        "slam_lost": "DP",
        "collision_ahead": "DP",
        "objective_unattainable": "DP",
        "goal_reached": "DP",
        "sensor_lost": "DP",
        "hold": "DP",
        "terminate": "IDLE",
        "abort": "ABORT",
        "fault": "ABORT",
    },
    "ABORT": {"reset": "BOOT_HARDWARE"},
}


async def machine_in(state: str) -> MissionStateMachine:
    hsm = MissionStateMachine()
    for trig in ROUTE[state]:
        assert (await hsm.fire(trig)).accepted
    assert hsm.state == state
    return hsm


def test_route_covers_every_leaf_state() -> None:
    assert set(ROUTE) == set(LEAF_STATES) == set(EXPECTED)


@pytest.mark.parametrize("state", LEAF_STATES)
@pytest.mark.parametrize("trigger", TRIGGERS)
async def test_every_trigger_from_every_state(state: str, trigger: str) -> None:
    hsm = await machine_in(state)
    res = await hsm.fire(trigger, reason="test", source="pytest")
    dest = EXPECTED[state].get(trigger)
    if dest is None:
        assert not res.accepted
        assert hsm.state == state, "a refused trigger must leave the state unchanged"
        assert f"not allowed in state {state}" in res.reason
        for allowed in EXPECTED[state]:
            assert allowed in res.reason
    else:
        assert res.accepted, res.reason
        assert hsm.state == dest
        assert res.previous == state and res.state == dest


@pytest.mark.parametrize("state", LEAF_STATES)
def test_allowed_table_matches_the_machine(state: str) -> None:
    assert {
        k: v.replace("BOOT", "BOOT_HARDWARE") if v == "BOOT" else v
        for k, v in allowed_triggers(state).items()
    } == EXPECTED[state]
    hsm = MissionStateMachine()
    machine_triggers = set(hsm.machine.get_triggers(state))
    assert machine_triggers == set(EXPECTED[state])


async def test_unknown_trigger_is_refused_with_reason() -> None:
    hsm = MissionStateMachine()
    res = await hsm.fire("warp_speed")
    assert not res.accepted and "unknown trigger 'warp_speed'" in res.reason
    assert hsm.state == "BOOT_HARDWARE"


async def test_module_events_map_to_valid_triggers_and_notify_listeners() -> None:
    assert set(MODULE_EVENTS.values()) <= set(TRIGGERS)
    hsm = await machine_in("MOVE")
    changes: list[tuple[str, str, str]] = []
    hsm.add_listener(lambda p, s, t: changes.append((p, s, t)))
    res = await hsm.fire_event("slam", "lost", "tracking lost in a featureless area")
    assert res is not None and res.accepted and hsm.state == "DP"
    assert changes == [("MOVE", "DP", "slam_lost")]
    assert await hsm.fire_event("slam", "no-such-event") is None


async def test_module_machine_can_be_nested() -> None:
    hsm = await machine_in("IDLE")
    hsm.nest("EXPLORE", ["SEARCHING", "GOING"], initial="SEARCHING")
    hsm.machine.add_transition("explore", "IDLE", "EXPLORE")
    await hsm.model.trigger("explore")  # type: ignore[attr-defined]
    assert hsm.state == "EXPLORE_SEARCHING" and hsm.is_in("EXPLORE")


def test_mermaid_diagram_in_docs_is_current(repo: Path) -> None:
    doc = (repo / "docs" / "mission-states.md").read_text()
    assert mermaid_diagram().strip() in doc, (
        "docs/mission-states.md is stale: regenerate with "
        "`python -m usm_autonomy.mission.hsm > docs/mission-states.md`"
    )

"""The top-level hierarchical mission state machine (thesis figure 3.2) on ``transitions``.

States: ``BOOT`` (nested boot steps ``HARDWARE`` -> ``SENSORS`` -> ``SLAM`` (initialisation)
-> ``READY``), ``IDLE``, ``DP`` (dynamic positioning: hold pose), ``MOVE`` (follow a path),
``ABORT``.

Events are the state changes of the module machines (section 3.2): SLAM losing track, the
planner seeing a collision ahead or the controller finding the objective unattainable take MOVE
to DP; a valid path takes DP to MOVE. Module machines raise events through ``fire`` (directly or
as ``Event`` messages mapped by ``MODULE_EVENTS``), and a module with its own ``transitions``
states can be nested under a state with ``nest``.

``fire`` never raises for a refused trigger: it returns a ``TriggerResult`` with the reason.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from transitions.extensions import HierarchicalAsyncGraphMachine

__all__ = [
    "STATES",
    "TRANSITIONS",
    "MODULE_EVENTS",
    "TriggerResult",
    "MissionStateMachine",
    "allowed_triggers",
    "mermaid_diagram",
]

log = logging.getLogger("usm_autonomy.mission")

BOOT_STEPS = ["HARDWARE", "SENSORS", "SLAM", "READY"]  # no "_" inside: it nests

STATES: list[Any] = [
    {"name": "BOOT", "children": BOOT_STEPS, "initial": "HARDWARE"},
    "IDLE",
    "DP",
    "MOVE",
    "ABORT",
]

# (trigger, source, destination); a parent source applies to all its children.
TRANSITIONS: list[tuple[str, str, str]] = [
    ("hardware_ok", "BOOT_HARDWARE", "BOOT_SENSORS"),
    ("sensors_ok", "BOOT_SENSORS", "BOOT_SLAM"),
    ("slam_initialised", "BOOT_SLAM", "BOOT_READY"),
    ("boot_complete", "BOOT_READY", "IDLE"),
    ("boot_failed", "BOOT", "ABORT"),
    ("start_mission", "IDLE", "DP"),
    ("hold", "IDLE", "DP"),
    ("hold", "MOVE", "DP"),
    ("path_valid", "DP", "MOVE"),
    ("slam_lost", "MOVE", "DP"),
    ("collision_ahead", "MOVE", "DP"),
    ("objective_unattainable", "MOVE", "DP"),
    ("goal_reached", "MOVE", "DP"),
    ("sensor_lost", "MOVE", "DP"),
    ("mission_complete", "DP", "IDLE"),
    ("terminate", "DP", "IDLE"),
    ("terminate", "MOVE", "IDLE"),
    ("abort", "BOOT", "ABORT"),
    ("abort", "IDLE", "ABORT"),
    ("abort", "DP", "ABORT"),
    ("abort", "MOVE", "ABORT"),
    ("fault", "BOOT", "ABORT"),
    ("fault", "IDLE", "ABORT"),
    ("fault", "DP", "ABORT"),
    ("fault", "MOVE", "ABORT"),
    ("reset", "ABORT", "BOOT"),
]

# Module-machine state changes (source, event name) -> top-level trigger (figure 3.2 arrows).
MODULE_EVENTS: dict[tuple[str, str], str] = {
    ("slam", "lost"): "slam_lost",
    ("slam", "initialised"): "slam_initialised",
    ("planning", "path_valid"): "path_valid",
    ("planning", "collision_ahead"): "collision_ahead",
    ("control", "objective_unattainable"): "objective_unattainable",
    ("control", "goal_reached"): "goal_reached",
    ("mission", "start"): "start_mission",
    ("mission", "complete"): "mission_complete",
    ("drivers", "leak"): "abort",
    ("drivers", "imu_lost"): "sensor_lost",
    ("drivers", "camera_lost"): "sensor_lost",
    ("drivers", "syncboard_lost"): "sensor_lost",
    ("supervisor", "node_failed"): "fault",
}

LEAF_STATES = [f"BOOT_{s}" for s in BOOT_STEPS] + ["IDLE", "DP", "MOVE", "ABORT"]


def _ancestors(state: str) -> list[str]:
    parts = state.split("_", 1)
    return [state] if len(parts) == 1 or parts[0] != "BOOT" else [state, "BOOT"]


def allowed_triggers(state: str) -> dict[str, str]:
    """Trigger -> destination allowed from leaf ``state`` (parents' transitions included)."""
    srcs = _ancestors(state)
    out: dict[str, str] = {}
    for trig, src, dst in TRANSITIONS:
        if src in srcs:
            out[trig] = dst
    return out


@dataclass(frozen=True, slots=True)
class TriggerResult:
    accepted: bool
    trigger: str
    previous: str
    state: str
    reason: str = ""


class _Model:
    """The transitions model: a plain class (transitions adds ``state`` and triggers)."""

    state: str


StateListener = Callable[[str, str, str], None]  # (previous, new, trigger)


class MissionStateMachine:
    """Async wrapper that validates triggers, records reasons and notifies listeners."""

    def __init__(self) -> None:
        self.model = _Model()
        self.machine = HierarchicalAsyncGraphMachine(
            model=self.model,
            states=STATES,
            transitions=[list(t) for t in TRANSITIONS],
            initial="BOOT",
            auto_transitions=False,
            queued=True,
            send_event=True,
            graph_engine="mermaid",
            after_state_change=self._after_change,
        )
        self._listeners: list[StateListener] = []
        self._lock = asyncio.Lock()
        self._prev = self.model.state
        self.history: list[TriggerResult] = []

    @property
    def state(self) -> str:
        return self.model.state

    def is_in(self, state: str) -> bool:
        """True when the current state is ``state`` or one of its children."""
        return self.state == state or self.state.startswith(state + "_")

    def add_listener(self, fn: StateListener) -> None:
        self._listeners.append(fn)

    def _after_change(self, event: Any) -> None:
        prev, new = self._prev, self.model.state
        self._prev = new
        for fn in self._listeners:
            fn(prev, new, event.event.name)

    def nest(self, parent: str, machine_states: list[Any], initial: str) -> None:
        """Nest a module's own states under ``parent`` (e.g. control modes under MOVE)."""
        self.machine.add_states({"name": parent, "children": machine_states, "initial": initial})

    async def fire(self, trigger: str, reason: str = "", source: str = "") -> TriggerResult:
        """Try ``trigger``; returns whether it moved and, if not, why."""
        async with self._lock:
            prev = self.state
            allowed = allowed_triggers(prev)
            known = {t for t, _, _ in TRANSITIONS}
            if trigger not in known:
                res = TriggerResult(
                    False,
                    trigger,
                    prev,
                    prev,
                    f"unknown trigger {trigger!r}; known: " + ", ".join(sorted(known)),
                )
            elif trigger not in allowed:
                res = TriggerResult(
                    False,
                    trigger,
                    prev,
                    prev,
                    f"trigger {trigger!r} is not allowed in state {prev}; allowed: "
                    + (", ".join(sorted(allowed)) or "none"),
                )
            else:
                await self.model.trigger(trigger)  # type: ignore[attr-defined]
                res = TriggerResult(True, trigger, prev, self.state, reason)
            self.history.append(res)
        if res.accepted:
            log.info(
                "mission %s -> %s on %s%s%s",
                prev,
                res.state,
                trigger,
                f" from {source}" if source else "",
                f": {reason}" if reason else "",
                extra={"fields": {"previous": prev, "state": res.state, "trigger": trigger}},
            )
        elif trigger == "path_valid" and prev == "MOVE":
            # a replanned path while moving: the controller switches to it, no state change
            log.debug("mission stays in MOVE on a new path%s", f" from {source}" if source else "")
        else:
            log.info(
                "mission refused %s%s: %s", trigger, f" from {source}" if source else "", res.reason
            )
        return res

    async def fire_event(self, source: str, name: str, reason: str = "") -> TriggerResult | None:
        """Map a module event to its top-level trigger (None when the event has no arrow)."""
        trig = MODULE_EVENTS.get((source, name))
        if trig is None:
            return None
        return await self.fire(trig, reason=reason, source=source)


def mermaid_diagram() -> str:
    """Mermaid ``stateDiagram-v2`` of a fresh machine (for docs/mission-states.md)."""
    hsm = MissionStateMachine()
    text: str = hsm.machine.get_graph().draw(None)
    # transitions emits a bare title as front matter, which is not valid YAML: drop it
    if text.startswith("---"):
        text = text.split("---", 2)[2].lstrip("\n")
    return text


if __name__ == "__main__":  # regenerate docs/mission-states.md
    print("# Mission state machine (generated)\n")
    print("Regenerate with `python -m usm_autonomy.mission.hsm > docs/mission-states.md`;")
    print(
        "a test fails when this file is stale. Thesis figure 3.2, usm_autonomy/mission/hsm.py.\n"
    )
    print("```mermaid")
    print(mermaid_diagram().strip())
    print("```")

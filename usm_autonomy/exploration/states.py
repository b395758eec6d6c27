"""The exploration state machine of figure 14.10 on ``transitions``.

States ``IDLE``, ``EXPLORING``, ``INSPECTING`` and ``RETURNING_HOME``; requests ``EXPLORE``
(with a geofence), ``INSPECT`` (with inspection goals, e.g. points along a pipe found in the
semantic cloud), ``RETURN_HOME`` and ``TERMINATE``. TERMINATE returns to IDLE from any active
state, RETURN_HOME heads home from any state but RETURNING_HOME. Internal events close the
loops: ``exploration_complete`` (no frontier candidate left), ``inspection_done`` (back to
EXPLORING when a geofence is active, else IDLE) and ``home_reached``.

A request in the wrong state, an EXPLORE with a bad geofence (no volume, inverted bounds,
outside the map) or an INSPECT without targets is refused with a reason and the state is
unchanged. The machine is pure (no clock, no I/O); ``ExplorationNode`` is its shell. The state
names and transitions are exported so the mission machine can nest them
(``MissionStateMachine.nest(parent, EXPLORATION_STATES, "IDLE")``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from transitions import Machine

from usm_autonomy.exploration.geofence import Geofence, GeofenceError
from usm_autonomy.mapping.occupancy import GridSpec

__all__ = [
    "EXPLORATION_STATES",
    "EXPLORATION_TRANSITIONS",
    "REQUESTS",
    "RequestResult",
    "ExplorationStateMachine",
]

FloatArray = npt.NDArray[np.float64]

# no "_" would nest in a hierarchical machine; the mission machine nests with its own separator
EXPLORATION_STATES: list[str] = ["IDLE", "EXPLORING", "INSPECTING", "RETURNING_HOME"]

# (trigger, source, destination)
EXPLORATION_TRANSITIONS: list[tuple[str, str, str]] = [
    ("explore", "IDLE", "EXPLORING"),
    ("explore", "INSPECTING", "EXPLORING"),
    ("inspect", "IDLE", "INSPECTING"),
    ("inspect", "EXPLORING", "INSPECTING"),
    ("return_home", "IDLE", "RETURNING_HOME"),
    ("return_home", "EXPLORING", "RETURNING_HOME"),
    ("return_home", "INSPECTING", "RETURNING_HOME"),
    ("terminate", "EXPLORING", "IDLE"),
    ("terminate", "INSPECTING", "IDLE"),
    ("terminate", "RETURNING_HOME", "IDLE"),
    ("exploration_complete", "EXPLORING", "IDLE"),
    ("inspection_done", "INSPECTING", "EXPLORING"),  # only with an active geofence
    ("inspection_done", "INSPECTING", "IDLE"),
    ("home_reached", "RETURNING_HOME", "IDLE"),
]

#: the external requests of figure 14.10 -> trigger names
REQUESTS: dict[str, str] = {
    "EXPLORE": "explore",
    "INSPECT": "inspect",
    "RETURN_HOME": "return_home",
    "TERMINATE": "terminate",
}


@dataclass(frozen=True)
class RequestResult:
    """Outcome of a request: accepted or refused (with the reason), and the states."""

    accepted: bool
    request: str
    previous: str
    state: str
    reason: str = ""


class _Model:
    state: str


@dataclass
class _Context:
    geofence: Geofence | None = None
    targets_m: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    home_m: FloatArray | None = None


class ExplorationStateMachine:
    """Validates requests, keeps the geofence / inspection targets, and moves the states."""

    def __init__(self, spec: GridSpec, home_m: npt.ArrayLike | None = None) -> None:
        self.spec = spec
        self.ctx = _Context(home_m=None if home_m is None else self._point(home_m, "home"))
        self.model = _Model()
        self.machine = Machine(
            model=self.model,
            states=EXPLORATION_STATES,
            initial="IDLE",
            auto_transitions=False,
            ignore_invalid_triggers=False,
        )
        for trig, src, dst in EXPLORATION_TRANSITIONS:
            cond = []
            if (trig, src, dst) == ("inspection_done", "INSPECTING", "EXPLORING"):
                cond = [self._has_geofence]
            self.machine.add_transition(trig, src, dst, conditions=cond)
        self.history: list[RequestResult] = []

    # -- queries ---------------------------------------------------------------------------
    @property
    def state(self) -> str:
        return self.model.state

    @property
    def geofence(self) -> Geofence | None:
        return self.ctx.geofence

    @property
    def targets_m(self) -> FloatArray:
        return self.ctx.targets_m

    @property
    def home_m(self) -> FloatArray | None:
        return self.ctx.home_m

    def _has_geofence(self) -> bool:
        return self.ctx.geofence is not None

    def allowed(self) -> list[str]:
        """Triggers allowed in the current state."""
        return sorted({t for t, s, _ in EXPLORATION_TRANSITIONS if s == self.state})

    def _point(self, p: npt.ArrayLike, name: str) -> FloatArray:
        a = np.asarray(p, dtype=np.float64).reshape(-1)
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise ValueError(f"{name} must be a finite 3-vector, got {np.shape(p)}")
        if not self.spec.contains(a)[0]:
            raise ValueError(f"{name} {a.tolist()} is outside the map")
        return a

    # -- requests --------------------------------------------------------------------------
    def _refuse(self, request: str, reason: str) -> RequestResult:
        res = RequestResult(False, request, self.state, self.state, reason)
        self.history.append(res)
        return res

    def _fire(self, request: str, trigger: str, reason: str = "") -> RequestResult:
        prev = self.state
        if trigger not in self.allowed():
            return self._refuse(
                request,
                f"{request} is not allowed in state {prev}; allowed: "
                + (", ".join(self.allowed()) or "none"),
            )
        ok = bool(self.model.trigger(trigger))  # type: ignore[attr-defined]
        if not ok:
            return self._refuse(request, f"{request}: transition condition not met in {prev}")
        res = RequestResult(True, request, prev, self.state, reason)
        self.history.append(res)
        return res

    def explore(self, geofence: Geofence | tuple[npt.ArrayLike, npt.ArrayLike]) -> RequestResult:
        """EXPLORE(geofence): start (or resume) frontier exploration inside the box."""
        if "explore" not in self.allowed():
            return self._fire("EXPLORE", "explore")
        try:
            gf = geofence if isinstance(geofence, Geofence) else Geofence.of(*geofence)
            gf.check_in_map(self.spec)
        except (GeofenceError, TypeError, ValueError) as exc:
            return self._refuse("EXPLORE", f"bad geofence: {exc}")
        prev = self.ctx.geofence
        self.ctx.geofence = gf
        res = self._fire("EXPLORE", "explore", f"geofence {list(gf.lo_m)}..{list(gf.hi_m)}")
        if not res.accepted:
            self.ctx.geofence = prev
        return res

    def inspect(self, targets_m: npt.ArrayLike) -> RequestResult:
        """INSPECT(targets): visit inspection goals (refused without any target)."""
        if "inspect" not in self.allowed():
            return self._fire("INSPECT", "inspect")
        t = np.asarray(targets_m, dtype=np.float64)
        if t.size == 0:
            return self._refuse("INSPECT", "no inspection target (no pipe seen)")
        t = t.reshape(-1, 3) if t.size % 3 == 0 else t
        if t.ndim != 2 or t.shape[1] != 3 or not np.all(np.isfinite(t)):
            return self._refuse(
                "INSPECT", f"inspection targets must be finite (N, 3), got {t.shape}"
            )
        if not np.all(self.spec.contains(t)):
            return self._refuse("INSPECT", "an inspection target is outside the map")
        self.ctx.targets_m = t.copy()
        return self._fire("INSPECT", "inspect", f"{t.shape[0]} inspection target(s)")

    def return_home(self, home_m: npt.ArrayLike | None = None) -> RequestResult:
        """RETURN_HOME: go to the given or stored home position."""
        if "return_home" not in self.allowed():
            return self._fire("RETURN_HOME", "return_home")
        if home_m is not None:
            try:
                self.ctx.home_m = self._point(home_m, "home")
            except ValueError as exc:
                return self._refuse("RETURN_HOME", str(exc))
        if self.ctx.home_m is None:
            return self._refuse("RETURN_HOME", "no home position known")
        return self._fire("RETURN_HOME", "return_home")

    def terminate(self) -> RequestResult:
        """TERMINATE: back to IDLE from any active state."""
        res = self._fire("TERMINATE", "terminate")
        if res.accepted:
            self.ctx.geofence = None
            self.ctx.targets_m = np.zeros((0, 3))
        return res

    def request(self, name: str, arg: object = None) -> RequestResult:
        """Dispatch a request by its figure-14.10 name (EXPLORE, INSPECT, ...)."""
        key = name.upper()
        if key == "EXPLORE":
            return self.explore(arg)  # type: ignore[arg-type]
        if key == "INSPECT":
            return self.inspect(arg if arg is not None else np.zeros((0, 3)))  # type: ignore[arg-type]
        if key == "RETURN_HOME":
            return self.return_home(arg)  # type: ignore[arg-type]
        if key == "TERMINATE":
            return self.terminate()
        return self._refuse(name, f"unknown request {name!r}; known: {', '.join(REQUESTS)}")

    # -- internal events -------------------------------------------------------------------
    def exploration_complete(self) -> RequestResult:
        res = self._fire("exploration_complete", "exploration_complete")
        if res.accepted:
            self.ctx.geofence = None
        return res

    def inspection_done(self) -> RequestResult:
        res = self._fire("inspection_done", "inspection_done")
        if res.accepted:
            self.ctx.targets_m = np.zeros((0, 3))
        return res

    def home_reached(self) -> RequestResult:
        res = self._fire("home_reached", "home_reached")
        if res.accepted:
            self.ctx.geofence = None
        return res

"""The section 16.1.1 mission with prior map knowledge (figure 16.6, "with prior knowledge").

Deploy from the dock, go to the first subsea structure, follow the pipe vertex by vertex past
its hidden section to the second structure, and return to the dock. The route comes from a
prior map (the scenario's dock, structures and pipe polylines: what an operator knows before
the dive), not from perception; following the pipe from detections and searching for a lost
pipe without a prior map is the exploration issue's work and is not done here.

Pure core: ``PriorMap`` and ``inspection_legs`` (goals in NED). Shell: ``MissionRunner``, a node
that, once the daemon is IDLE and ``mission.autostart`` is set, starts the mission and hands one
goal at a time to the planner (``planning/goal``); the planner's ``path_valid`` takes the
mission to MOVE, the controller's ``goal_reached`` back to DP, and the runner sends the next
goal. A leg that fails (no plan after retries, objective unattainable, timeout) is skipped with
a logged reason. At the end the runner raises ``mission/complete`` (DP -> IDLE) and logs the
mission summary.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from usm_autonomy.config.loader import Config
from usm_autonomy.core.clock import NS_PER_S
from usm_autonomy.core.messages import Event, Goal, MissionState
from usm_autonomy.core.node import Node, NodeContext
from usm_autonomy.core.topics import EVENTS, GOAL, MISSION_STATE, ODOMETRY

__all__ = ["PriorMap", "Leg", "inspection_legs", "MissionRunner", "LegResult", "mission_nodes",
           "follow_mission_nodes", "prior_from_scenario"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class PriorMap:
    """What is known before the dive: positions [x, y] in NED, seabed depth [m]."""

    dock_xy: tuple[float, float]
    structures: list[tuple[str, tuple[float, float], float]]  # name, centre, height [m]
    pipe_xy: FloatArray  # (M, 2) pipe polyline from the first to the second structure
    seabed_depth_m: float


@dataclass(frozen=True)
class Leg:
    name: str
    goal_ned: FloatArray  # (3,)
    yaw_rad: float = math.nan  # heading wanted at the goal; nan = free (the planner's choice)


def inspection_legs(
    prior: PriorMap, transit_altitude_m: float = 4.0, pipe_altitude_m: float = 2.0,
    pipe_spacing_m: float = 8.0,
) -> list[Leg]:
    """Goals of the mission: structure A, the pipe (vertices, densified to at most
    ``pipe_spacing_m`` apart), structure B, the dock. Depths are altitudes above the prior
    seabed depth; structures are passed over at transit altitude above their top."""
    if len(prior.structures) < 2:
        raise ValueError("the pipe-inspection mission needs two structures in the prior map")
    if len(prior.pipe_xy) < 2:
        raise ValueError("the pipe-inspection mission needs a pipe polyline of >= 2 vertices")
    z_transit = prior.seabed_depth_m - transit_altitude_m
    z_pipe = prior.seabed_depth_m - pipe_altitude_m
    legs: list[Leg] = []
    (name_a, (xa, ya), ha), (name_b, (xb, yb), hb) = prior.structures[:2]
    legs.append(Leg(f"to {name_a}", np.array([xa, ya, min(z_transit, prior.seabed_depth_m - ha
                                                           - transit_altitude_m / 2)])))
    pts = [prior.pipe_xy[0]]
    for p, q in zip(prior.pipe_xy[:-1], prior.pipe_xy[1:], strict=True):
        n = max(1, math.ceil(float(np.linalg.norm(q - p)) / pipe_spacing_m))
        pts.extend(p + (q - p) * (k / n) for k in range(1, n + 1))
    for i, xy in enumerate(pts):
        legs.append(Leg(f"pipe {i + 1}/{len(pts)}", np.array([xy[0], xy[1], z_pipe])))
    legs.append(Leg(f"to {name_b}", np.array([xb, yb, min(z_transit, prior.seabed_depth_m - hb
                                                           - transit_altitude_m / 2)])))
    dx, dy = prior.dock_xy
    legs.append(Leg("return to dock", np.array([dx, dy, z_transit])))
    return legs


@dataclass
class LegResult:
    leg: Leg
    ok: bool
    reason: str
    duration_s: float


@dataclass
class _Progress:
    results: list[LegResult] = field(default_factory=list)
    distance_m: float = 0.0


class MissionRunner(Node):
    """Feeds the legs to the planner and follows the mission state (module docstring)."""

    name = "mission_runner"
    boot_step = "ready"

    def __init__(self, ctx: NodeContext, legs: list[Leg], speed_m_s: float, autostart: bool,
                 plan_retries: int = 2, localisation: str = "oracle") -> None:
        super().__init__(ctx)
        self.legs = legs
        self.speed_m_s = speed_m_s
        self.autostart = autostart
        self.plan_retries = plan_retries
        self.localisation = localisation
        self.progress = _Progress()
        self.done = asyncio.Event()
        self._states = ctx.bus.subscribe(MISSION_STATE)
        self._events = ctx.bus.subscribe(EVENTS)
        self._odo = ctx.bus.subscribe(ODOMETRY)
        self.state = "BOOT"
        self._last_p: FloatArray | None = None

    def _event(self, name: str, reason: str = "") -> None:
        self.ctx.bus.publish(EVENTS, Event(self.ctx.clock.now_ns(), "mission", name, reason))

    async def _next_state(self) -> MissionState:
        st = await self._states.get()
        self.state = st.state
        return st

    async def _wait_for(self, state: str) -> None:
        while self.state != state:
            await self._next_state()

    def _track_distance(self) -> FloatArray | None:
        for o in self._odo.drain():
            if self._last_p is not None:
                self.progress.distance_m += float(np.linalg.norm(o.p_m - self._last_p))
            self._last_p = o.p_m
        return self._last_p

    async def _leg(self, leg: Leg) -> LegResult:
        clock = self.ctx.clock
        t0 = clock.now_ns()
        p = self._track_distance()
        dist = float(np.linalg.norm(leg.goal_ned - p)) if p is not None else 20.0
        timeout_s = 60.0 + 4.0 * dist / self.speed_m_s
        attempts = 0
        self._events.drain()
        self.ctx.bus.publish(GOAL, Goal(t0, leg.goal_ned, leg.yaw_rad, kind="inspect"))
        while True:
            waited = (clock.now_ns() - t0) / NS_PER_S
            if waited > timeout_s:
                return LegResult(leg, False, f"timed out after {waited:.0f} s", waited)
            try:
                st = await asyncio.wait_for(self._next_state(), 0.5)
            except TimeoutError:
                st = None
            self._track_distance()
            for ev in self._events.drain():
                if ev.source == "planning" and ev.name == "plan_failed":
                    attempts += 1
                    if attempts > self.plan_retries:
                        return LegResult(leg, False, f"no plan: {ev.reason}",
                                         (clock.now_ns() - t0) / NS_PER_S)
                    self.log.warning("leg %s: plan failed (%s); retry %d/%d", leg.name,
                                     ev.reason, attempts, self.plan_retries)
                    await clock.sleep(NS_PER_S)
                    self.ctx.bus.publish(GOAL, Goal(clock.now_ns(), leg.goal_ned, leg.yaw_rad,
                                                     kind="inspect"))
            if st is None:
                continue
            if st.state == "DP" and st.trigger == "goal_reached":
                return LegResult(leg, True, "reached", (clock.now_ns() - t0) / NS_PER_S)
            if st.state == "DP" and st.trigger == "objective_unattainable":
                attempts += 1
                if attempts > self.plan_retries:
                    return LegResult(leg, False, "objective unattainable",
                                     (clock.now_ns() - t0) / NS_PER_S)
                self.ctx.bus.publish(GOAL, Goal(clock.now_ns(), leg.goal_ned, leg.yaw_rad,
                                                     kind="inspect"))
            if st.state in ("ABORT", "IDLE"):
                return LegResult(leg, False, f"mission left DP/MOVE ({st.state})",
                                 (clock.now_ns() - t0) / NS_PER_S)

    async def run(self) -> None:
        await self._wait_for("IDLE")
        if not self.autostart:
            self.log.info("mission loaded (%d legs); waiting for an operator start",
                          len(self.legs))
            return
        self.log.info("pipe inspection with prior map, localisation %s: %d legs",
                      self.localisation, len(self.legs))
        self._event("start", "autostart")
        await self._wait_for("DP")
        for i, leg in enumerate(self.legs):
            g = leg.goal_ned
            self.log.info("leg %d/%d: %s -> goal (%.1f, %.1f, %.1f)", i + 1, len(self.legs),
                          leg.name, g[0], g[1], g[2])
            res = await self._leg(leg)
            self.progress.results.append(res)
            self.log.info("leg %d/%d %s: %s in %.1f s (%.1f m travelled so far)", i + 1,
                          len(self.legs), "done" if res.ok else "FAILED", res.reason,
                          res.duration_s, self.progress.distance_m)
            if self.state == "ABORT":
                break
        ok = sum(r.ok for r in self.progress.results)
        self.log.info("mission finished: %d/%d legs reached, %.1f m travelled", ok,
                      len(self.legs), self.progress.distance_m)
        if self.state == "DP":
            self._event("complete", f"{ok}/{len(self.legs)} legs reached")
        self.done.set()


def prior_from_scenario(scn: object) -> PriorMap:
    """The prior map of a simulator scenario (``usm_autonomy.sim.scenarios.ScenarioFile``)."""
    w = scn.world  # type: ignore[attr-defined]
    if not w.docks or len(w.structures) < 2 or not w.pipes:
        raise ValueError(f"scenario {scn.name!r} has no dock, two structures and a pipe")  # type: ignore[attr-defined]
    return PriorMap(
        dock_xy=tuple(w.docks[0].position_m),
        structures=[(s.name, tuple(s.position_m), float(s.size_m[2])) for s in w.structures],
        pipe_xy=np.asarray(w.pipes[0].waypoints_m, dtype=float),
        seabed_depth_m=float(w.seabed.depth_m),
    )


def mission_nodes(cfg: Config, ctx: NodeContext) -> list[Node]:
    """Daemon factory: the pipe-inspection runner (simulated prior map) and, in the named
    perfect-perception mode, the ground-truth map input. With the mission key ``pipe_mode =
    "follow"`` (read with its default ``"prior_map"`` until the schema has it) the pipe is
    followed from perception instead (:func:`follow_mission_nodes`)."""
    m = cfg.mission
    if m.kind != "pipe_inspection" or cfg.daemon.daemon.source != "sim":
        return []
    from usm_autonomy.inspection.config import follow_params_from_mission
    from usm_autonomy.mapping.perfect_perception import PerfectPerceptionNode
    from usm_autonomy.sim.scenarios import load_scenario

    scn, _ = load_scenario(m.scenario)
    params = follow_params_from_mission(m)
    if params.pipe_mode == "follow":
        return follow_mission_nodes(cfg, ctx, params, prior_from_scenario(scn))
    legs = inspection_legs(prior_from_scenario(scn), m.transit_altitude_m, m.pipe_altitude_m)
    nodes: list[Node] = [MissionRunner(ctx, legs, m.speed_m_s, m.autostart,
                                       localisation=m.localisation)]
    if m.perception == "perfect":
        nodes.append(PerfectPerceptionNode(ctx))
    return nodes


def follow_mission_nodes(cfg: Config, ctx: NodeContext, params: object,
                         prior: PriorMap) -> list[Node]:
    """The mission without prior pipe knowledge: the pipe-following runner (it uses only the
    dock, structures and seabed depth of ``prior``), the pipe observer (source
    ``params.observer_source``; with ``"detector"`` also an HSV perception node) and, with
    ``mission.perception = "perfect"``, the ground-truth map input of the planner."""
    from usm_autonomy.inspection.config import PipeFollowParams
    from usm_autonomy.inspection.mission import PipeFollowMission
    from usm_autonomy.inspection.pipe_observer import PipeObserverNode
    from usm_autonomy.mapping.perfect_perception import PerfectPerceptionNode

    if not isinstance(params, PipeFollowParams):
        raise TypeError("params must be a PipeFollowParams")
    m = cfg.mission
    nodes: list[Node] = [
        PipeFollowMission(ctx, prior, params, m.speed_m_s, m.autostart, m.transit_altitude_m,
                          localisation=m.localisation),
        PipeObserverNode(ctx, params.observer_source, cfg.sensors.camera,
                         range_m=params.observer_range_m),
    ]
    if params.observer_source == "detector":  # the HSV baseline until a factory provides one
        from usm_autonomy.perception.hsv import HsvDetector
        from usm_autonomy.perception.node import PerceptionNode

        nodes.append(PerceptionNode(ctx, HsvDetector(), every_n=3, rgb_input=True))
    if m.perception == "perfect":
        nodes.append(PerfectPerceptionNode(ctx))
    return nodes

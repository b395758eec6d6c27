"""The autonomous-exploration mission of section 14.5.3: explore a geofence, then return home.

Shell only; the work is done by :class:`usm_autonomy.exploration.node.ExplorationNode` (frontier
core, eq. (14.11) goal selection, the figure-14.10 state machine). The exploration machine is
*composed* with the mission state machine rather than nested in it: the motion states DP and
MOVE alternate inside every exploration state (each frontier goal is one DP -> MOVE -> DP
cycle), so the mission machine keeps the motion and this runner keeps the task:

    mission IDLE --start--> DP  : EXPLORE(geofence)    exploration IDLE -> EXPLORING
    exploration_complete        : RETURN_HOME          EXPLORING -> RETURNING_HOME
    home_reached                : mission complete     RETURNING_HOME -> IDLE, mission DP -> IDLE

The geofence is the scenario's field (``exploration.compare.field_from_scenario``), home is the
start position. Map input is the named perfect-perception mode in simulation.
"""

from __future__ import annotations

import asyncio

import numpy as np
import numpy.typing as npt

from usm_autonomy.config.loader import Config
from usm_autonomy.core.clock import NS_PER_S
from usm_autonomy.core.messages import Event
from usm_autonomy.core.node import Node, NodeContext
from usm_autonomy.core.topics import EVENTS, MISSION_STATE, ODOMETRY
from usm_autonomy.exploration.geofence import Geofence
from usm_autonomy.exploration.node import ExplorationNode

__all__ = ["ExplorationMission", "exploration_nodes"]


class ExplorationMission(Node):
    """Starts the exploration when the daemon is IDLE and ends the mission once home."""

    name = "exploration_mission"
    boot_step = "ready"

    def __init__(self, ctx: NodeContext, explorer: ExplorationNode, geofence: Geofence,
                 home_ned: npt.ArrayLike, autostart: bool, time_limit_s: float,
                 explorable: npt.NDArray[np.bool_] | None = None) -> None:
        super().__init__(ctx)
        self.explorer = explorer
        self.geofence = geofence
        self.home_ned = np.asarray(home_ned, dtype=np.float64).reshape(3)
        self.autostart = autostart
        self.time_limit_s = time_limit_s
        self.explorable = explorable
        self.done = asyncio.Event()
        self.distance_m = 0.0
        self.goals = 0
        self._states = ctx.bus.subscribe(MISSION_STATE)
        self._events = ctx.bus.subscribe(EVENTS)
        self._odo = ctx.bus.subscribe(ODOMETRY)
        self._last_p: npt.NDArray[np.float64] | None = None
        self.state = "BOOT"

    def _event(self, name: str, reason: str = "") -> None:
        self.ctx.bus.publish(EVENTS, Event(self.ctx.clock.now_ns(), "mission", name, reason))

    async def _wait_state(self, state: str) -> None:
        while self.state != state:
            self.state = (await self._states.get()).state

    async def _wait_event(self, names: set[str], deadline_ns: int) -> str | None:
        """The next exploration event in ``names``, or None when the time limit passed."""
        while True:
            for o in self._odo.drain():
                if self._last_p is not None:
                    self.distance_m += float(np.linalg.norm(o.p_m - self._last_p))
                self._last_p = o.p_m
            left_s = (deadline_ns - self.ctx.clock.now_ns()) / NS_PER_S
            if left_s <= 0:
                return None
            try:
                ev = await asyncio.wait_for(self._events.get(), min(left_s, 1.0))
            except TimeoutError:
                continue
            if ev.source == "exploration" and ev.name == "goal":
                self.goals += 1
                self.log.info("exploration goal %d: %s; coverage %.1f %%", self.goals,
                              ev.reason, 100.0 * self.coverage())
            if ev.source == "exploration" and ev.name in names:
                return ev.name

    def coverage(self) -> float:
        """Known share of the explorable cells of the geofence (evaluation against the
        simulator's true surface; NaN without it)."""
        if self.explorable is None:
            return float("nan")
        known = ~np.isnan(self.explorer.map.logodds)
        n = max(int(np.count_nonzero(self.explorable)), 1)
        return float(np.count_nonzero(known & self.explorable)) / n

    async def run(self) -> None:
        await self._wait_state("IDLE")
        if not self.autostart:
            self.log.info("exploration mission loaded; waiting for an operator start")
            return
        self._event("start", "autostart")
        await self._wait_state("DP")
        while self.explorer.map.version == 0 or self.explorer.position is None:
            await asyncio.sleep(0.1)  # frontiers need a first scan and a pose
        t0 = self.ctx.clock.now_ns()
        deadline = t0 + int(self.time_limit_s * NS_PER_S)
        res = self.explorer.explore(self.geofence)
        if not res.accepted:
            self.log.error("EXPLORE refused: %s", res.reason)
            self._event("complete", f"explore refused: {res.reason}")
            self.done.set()
            return
        self.log.info("exploring geofence %s .. %s", self.geofence.lo.tolist(),
                      self.geofence.hi.tolist())
        outcome = await self._wait_event({"exploration_complete"}, deadline)
        if outcome is None:
            self.log.warning("exploration time limit %.0f s reached", self.time_limit_s)
        t_explored = (self.ctx.clock.now_ns() - t0) / NS_PER_S
        res = self.explorer.return_home(self.home_ned)
        home = None
        if res.accepted:
            home = await self._wait_event({"home_reached"}, self.ctx.clock.now_ns()
                                          + int(self.time_limit_s * NS_PER_S))
        else:
            self.log.error("RETURN_HOME refused: %s", res.reason)
        self.log.info("exploration finished: %s after %.0f s, %d goals, %.1f m travelled, "
                      "coverage %.1f %% (against the simulator's true surface), %s",
                      "complete" if outcome else "time limit", t_explored, self.goals,
                      self.distance_m, 100.0 * self.coverage(),
                      "home reached" if home else "home NOT reached")
        self._event("complete", "explored" if outcome else "time limit")
        self.done.set()


def exploration_nodes(cfg: Config, ctx: NodeContext) -> list[Node]:
    """Daemon factory for ``mission.kind = "exploration"`` in simulation."""
    m = cfg.mission
    if m.kind != "exploration" or cfg.daemon.daemon.source != "sim":
        return []
    from usm_autonomy.exploration.compare import field_from_scenario
    from usm_autonomy.exploration.sim import TruthSensor
    from usm_autonomy.mapping.perfect_perception import PerfectPerceptionNode
    from usm_autonomy.sim.scenarios import load_scenario

    scn, _ = load_scenario(m.scenario)
    d = cfg.daemon
    field = field_from_scenario(scn, 0, d.mapping.resolution_m, d.mapping.max_range_m)
    field.geofence.check_in_map(d.mapping.grid())  # a geofence outside the map stops start-up
    home = np.asarray(scn.usm.start_m, dtype=np.float64)
    explorer = ExplorationNode.from_config(ctx, d.mapping, d.exploration, home)
    truth = TruthSensor(field.world, d.mapping.grid(), d.mapping.max_range_m, 1)
    nodes: list[Node] = [
        explorer,
        ExplorationMission(ctx, explorer, field.geofence, home, m.autostart,
                           m.exploration_time_limit_s, truth.explorable(field.geofence)),
    ]
    if m.perception == "perfect":
        nodes.append(PerfectPerceptionNode(ctx))
    return nodes

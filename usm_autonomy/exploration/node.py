"""ExplorationNode: the async shell around the exploration state machine and frontier core.

In: ``mapping/occupancy`` (mirrored into a local occupancy map; the changed cells are the dirty
region of the frontier update), ``slam/odometry`` (robot position and heading for eq. 14.11)
and ``mission/events`` (the controller's ``goal_reached`` / ``objective_unattainable`` and the
planner's ``plan_failed``). Out: goals on ``planning/goal`` (kind ``frontier``, ``inspect`` or
``home``) and events of source ``exploration`` (``goal``, ``refused``,
``exploration_complete``, ``inspection_done``, ``home_reached``).

Requests (figure 14.10) are plain methods returning a ``RequestResult``; the mission layer
calls them. While EXPLORING, every map update re-checks the current goal (repetitive
re-checking): once its cell is no longer a frontier a new goal is selected and published.
"""

from __future__ import annotations

import asyncio
import time

import numpy as np
import numpy.typing as npt

from usm_autonomy.core.messages import Event, Goal, OccupancyUpdate, Odometry
from usm_autonomy.core.node import Node, NodeContext
from usm_autonomy.core.topics import EVENTS, GOAL, OCCUPANCY, ODOMETRY
from usm_autonomy.exploration.config import ExplorationSection
from usm_autonomy.exploration.frontiers import FrontierParams, FrontierTracker
from usm_autonomy.exploration.geofence import Geofence
from usm_autonomy.exploration.selection import CostWeights, Selection, select_goal, weights_for
from usm_autonomy.exploration.states import ExplorationStateMachine, RequestResult
from usm_autonomy.mapping.config import MappingSection
from usm_autonomy.mapping.occupancy import GridSpec, OccupancyMap
from usm_autonomy.planning.node import yaw_of

__all__ = ["ExplorationNode"]

FloatArray = npt.NDArray[np.float64]


class ExplorationNode(Node):
    """See the module docstring."""

    name = "exploration"
    boot_step = "ready"

    def __init__(
        self,
        ctx: NodeContext,
        spec: GridSpec,
        strategy: str = "combined",
        weights: CostWeights | None = None,
        frontier: FrontierParams | None = None,
        home_m: npt.ArrayLike | None = None,
        goal_tolerance_m: float = 0.75,
    ) -> None:
        super().__init__(ctx)
        self.weights = weights_for(strategy, weights)
        self.strategy = strategy
        self.map = OccupancyMap(spec)
        self.fsm = ExplorationStateMachine(spec, home_m)
        self.frontier_params = frontier if frontier is not None else FrontierParams()
        self.tracker: FrontierTracker | None = None
        self.goal: Goal | None = None
        self.position: FloatArray | None = None
        self.yaw_rad = float("nan")
        self.goal_tolerance_m = float(goal_tolerance_m)
        self._target_i = 0
        self.update_ms: list[float] = []
        self._occ = ctx.bus.subscribe(OCCUPANCY)
        self._odom = ctx.bus.subscribe(ODOMETRY)
        self._events = ctx.bus.subscribe(EVENTS)

    @classmethod
    def from_config(
        cls,
        ctx: NodeContext,
        mapping: MappingSection,
        section: ExplorationSection | None = None,
        home_m: npt.ArrayLike | None = None,
    ) -> ExplorationNode:
        """The node on the mapping section's grid with the exploration section's settings."""
        sec = section if section is not None else ExplorationSection()
        return cls(
            ctx,
            mapping.grid(),
            sec.strategy,
            sec.weights() if sec.strategy == "combined" else None,
            sec.frontier_params(),
            home_m,
            sec.goal_tolerance_m,
        )

    @property
    def state(self) -> str:
        return self.fsm.state

    # -- outputs ---------------------------------------------------------------------------
    def _event(self, name: str, reason: str = "") -> None:
        self.ctx.bus.publish(EVENTS, Event(self.ctx.clock.now_ns(), "exploration", name, reason))

    def _publish_goal(self, p_m: FloatArray, kind: str) -> Goal:
        g = Goal(self.ctx.clock.now_ns(), np.asarray(p_m, dtype=np.float64).copy(), kind=kind)
        self.goal = g
        self.ctx.bus.publish(GOAL, g)
        self._event("goal", f"{kind} goal {np.round(g.p_ned, 2).tolist()}")
        return g

    def _result(self, res: RequestResult) -> RequestResult:
        if not res.accepted:
            self.log.info("refused %s: %s", res.request, res.reason)
            self._event("refused", f"{res.request}: {res.reason}")
        return res

    # -- requests (figure 14.10) -----------------------------------------------------------
    def explore(self, geofence: Geofence | tuple[npt.ArrayLike, npt.ArrayLike]) -> RequestResult:
        res = self._result(self.fsm.explore(geofence))
        if res.accepted:
            gf = self.fsm.geofence
            assert gf is not None
            if self.tracker is None:
                self.tracker = FrontierTracker(self.map, gf, self.frontier_params)
            else:
                self.tracker.reset(gf)
            if self.fsm.home_m is None and self.position is not None:
                self.fsm.ctx.home_m = self.position.copy()
            self.next_frontier_goal()
        return res

    def inspect(self, targets_m: npt.ArrayLike) -> RequestResult:
        res = self._result(self.fsm.inspect(targets_m))
        if res.accepted:
            self._target_i = 0
            self._publish_goal(self.fsm.targets_m[0], "inspect")
        return res

    def return_home(self, home_m: npt.ArrayLike | None = None) -> RequestResult:
        res = self._result(self.fsm.return_home(home_m))
        if res.accepted:
            assert self.fsm.home_m is not None
            self._publish_goal(self.fsm.home_m, "home")
        return res

    def terminate(self) -> RequestResult:
        res = self._result(self.fsm.terminate())
        if res.accepted:
            self.goal = None
        return res

    # -- core calls ------------------------------------------------------------------------
    def next_frontier_goal(self) -> Selection | None:
        """Select by eq. (14.11) and publish; completes the exploration when none is left."""
        if self.state != "EXPLORING" or self.tracker is None:
            return None
        if self.position is None:
            self.log.info("no odometry yet: the first frontier goal waits for a pose")
            return None
        sel = select_goal(self.tracker.candidates(), self.position, self.yaw_rad, self.weights)
        if sel is None:
            self.goal = None
            self.fsm.exploration_complete()
            self._event("exploration_complete", "no frontier candidate left in the geofence")
            return None
        self._publish_goal(sel.p_m, "frontier")
        return sel

    def apply_update(self, upd: OccupancyUpdate) -> int:
        """Mirror an occupancy update; returns the number of cells applied."""
        c = np.asarray(upd.centres_ned, dtype=np.float64).reshape(-1, 3)
        if c.shape[0] == 0:
            return 0
        spec = self.map.spec
        idx = spec.index_of(c)
        ok = spec.inside(idx)
        flat = np.ravel_multi_index(idx[ok].T, spec.shape).astype(np.int64)
        occ = np.asarray(upd.occupied, dtype=bool).reshape(-1)[ok]
        p = self.map.params
        self.map.logodds.reshape(-1)[flat] = np.where(occ, p.l_max, p.l_min).astype(np.float32)
        self.map.version += 1
        if self.tracker is not None:
            self.tracker.update(flat)
        return int(flat.size)

    def on_occupancy(self, upd: OccupancyUpdate) -> None:
        t0 = time.perf_counter()
        self.apply_update(upd)
        if self.state == "EXPLORING" and self.tracker is not None:
            if self.goal is None or not self.tracker.is_frontier(self.goal.p_ned):
                self.next_frontier_goal()
        self.update_ms.append((time.perf_counter() - t0) * 1e3)

    def on_odometry(self, odom: Odometry) -> None:
        self.position = np.asarray(odom.p_m, dtype=np.float64).reshape(3).copy()
        self.yaw_rad = yaw_of(np.asarray(odom.q_wb))

    @property
    def waiting_for_goal(self) -> bool:
        """EXPLORING without a goal (e.g. the request came before the first pose)."""
        return self.state == "EXPLORING" and self.goal is None and self.tracker is not None

    def on_event(self, ev: Event) -> None:
        if ev.source not in ("control", "planning"):
            return
        reached = ev.source == "control" and ev.name == "goal_reached"
        failed = (ev.source == "planning" and ev.name == "plan_failed") or (
            ev.source == "control" and ev.name == "objective_unattainable"
        )
        if not (reached or failed) or self.goal is None:
            return
        st = self.state
        if st == "EXPLORING" and self.tracker is not None:
            if failed or self.tracker.is_frontier(self.goal.p_ned):
                self.tracker.block(self.goal.p_ned)  # unreachable or cleared nothing
            self.next_frontier_goal()
        elif st == "INSPECTING":
            self._target_i += 1
            if reached and self._target_i < self.fsm.targets_m.shape[0]:
                self._publish_goal(self.fsm.targets_m[self._target_i], "inspect")
            else:
                self.goal = None
                self.fsm.inspection_done()
                self._event("inspection_done", "failed" if failed else "all targets visited")
                self.next_frontier_goal()
        elif st == "RETURNING_HOME" and reached:
            self.goal = None
            self.fsm.home_reached()
            self._event("home_reached", "")

    # -- lifecycle -------------------------------------------------------------------------
    async def run(self) -> None:
        lock = asyncio.Lock()  # the core is not re-entrant: one call at a time, off the loop

        async def occupancy() -> None:
            async for upd in self._occ:
                async with lock:
                    await self.ctx.workers.run(self.on_occupancy, upd)

        async def odometry() -> None:
            async for odom in self._odom:
                self.on_odometry(odom)
                if self.waiting_for_goal:
                    async with lock:
                        await self.ctx.workers.run(self.next_frontier_goal)

        async def events() -> None:
            async for ev in self._events:
                async with lock:
                    await self.ctx.workers.run(self.on_event, ev)

        await asyncio.gather(occupancy(), odometry(), events())

"""PlanningNode: goals, odometry and occupancy updates in; paths and planning events out.

The node mirrors the occupancy labels it receives on ``mapping/occupancy`` into an obstacle grid
and keeps the distance field up to date where it changed (in a worker thread). A goal is
planned from the latest odometry pose; the result (the C2 spline's knots, which rebuild the same
natural spline in the path follower) goes out on ``planning/path`` with a ``path_valid`` event.
After every map update the remaining path is re-checked; a confirmed collision ahead raises
``collision_ahead`` (the mission goes to DP, section 3.2) and a replan from the vehicle's pose with
the clearance objective of eq. (14.6); its path is published with a new ``path_id`` and another
``path_valid``. Requests that fail publish ``plan_failed`` with the reason.

``planning_nodes(cfg, ctx)`` is the factory for ``mission.daemon.NODE_FACTORIES``.
"""

from __future__ import annotations

import asyncio
import math
from typing import Any

import numpy as np

from usm_autonomy.config.schema import VehicleFile
from usm_autonomy.core.messages import Event, Goal, HealthLevel, OccupancyUpdate, Odometry, Path
from usm_autonomy.core.node import Node, NodeContext
from usm_autonomy.core.topics import EVENTS, GOAL, OCCUPANCY, ODOMETRY, PATH
from usm_autonomy.mapping.config import MappingSection
from usm_autonomy.mapping.distance_field import DistanceField
from usm_autonomy.mapping.node import MappingNode
from usm_autonomy.planning.config import PlanningSection
from usm_autonomy.planning.monitor import MonitorReport, PathMonitor
from usm_autonomy.planning.ompl_planner import PlanningError, PlanningWorld, PlanResult
from usm_autonomy.planning.smoothing import usm_curvature_limits
from usm_autonomy.planning.validity import BodyModel
from usm_autonomy.planning.worker import PlanJob, PlannerProcess, PlannerThread

__all__ = ["PlanningNode", "planning_nodes", "yaw_of"]


def yaw_of(q_wb: np.ndarray) -> float:
    """Heading of a (w, x, y, z) quaternion."""
    w, x, y, z = (float(v) for v in q_wb)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class PlanningNode(Node):
    """See the module docstring."""

    name = "planning"
    boot_step = "ready"

    def __init__(
        self,
        ctx: NodeContext,
        vehicle: VehicleFile,
        params: PlanningSection | None = None,
        mapping: MappingSection | None = None,
        executor: Any | None = None,
    ) -> None:
        super().__init__(ctx)
        self.params = params if params is not None else PlanningSection()
        self.mapping = mapping if mapping is not None else MappingSection()
        spec = self.mapping.grid()
        self.spec = spec
        self.occupied = np.zeros(spec.shape, dtype=bool)
        self.observed = np.zeros(spec.shape, dtype=bool)
        self.field = DistanceField(
            spec, self.mapping.distance_cap_m, self.mapping.unknown_is_occupied
        )
        if self.mapping.unknown_is_occupied:
            self.field.dist_m[...] = 0.0
        self.body = BodyModel.usm(vehicle, self.params.body)
        self.limits = usm_curvature_limits(vehicle)
        if executor is None:
            executor = (
                PlannerProcess()
                if self.params.executor == "process"
                else PlannerThread(ctx.workers)
            )
        self.executor = executor
        self._goals = ctx.bus.subscribe(GOAL)
        self._odom = ctx.bus.subscribe(ODOMETRY)
        self._occ = ctx.bus.subscribe(OCCUPANCY)
        self._lock = asyncio.Lock()
        self.position: np.ndarray | None = None
        self.yaw_rad = math.nan
        self.goal: Goal | None = None
        self.monitor: PathMonitor | None = None
        self.path_id = 0
        self.last_result: PlanResult | None = None
        self.last_report: MonitorReport | None = None
        self.events: list[Event] = []
        self._pending = False

    # -- map mirror ------------------------------------------------------------------------
    def _apply(self, upd: OccupancyUpdate) -> int:
        c = np.asarray(upd.centres_ned, dtype=np.float64).reshape(-1, 3)
        if c.shape[0] == 0:
            return 0
        idx = self.spec.index_of(c)
        ok = self.spec.inside(idx)
        idx = idx[ok]
        occ = np.asarray(upd.occupied, dtype=bool)[ok]
        flat = np.ravel_multi_index(idx.T, self.spec.shape)
        self.occupied.reshape(-1)[flat] = occ
        self.observed.reshape(-1)[flat] = True
        obstacle = (
            self.occupied | ~self.observed if self.mapping.unknown_is_occupied else self.occupied
        )
        self.field.update_from_mask(obstacle, flat)
        return int(flat.size)

    def snapshot(self) -> DistanceField:
        f = DistanceField(self.spec, self.field.d_max_m, self.field.unknown_is_occupied)
        f.dist_m = self.field.dist_m.copy()
        f.version = self.field.version
        return f

    @property
    def n_observed(self) -> int:
        return int(np.count_nonzero(self.observed))

    # -- events ----------------------------------------------------------------------------
    def _event(self, name: str, reason: str) -> None:
        ev = Event(self.ctx.clock.now_ns(), "planning", name, reason)
        self.events.append(ev)
        self.ctx.bus.publish(EVENTS, ev)

    # -- planning --------------------------------------------------------------------------
    async def request(self, objective: str = "length", replan: bool = False) -> PlanResult | None:
        """Plan from the current pose to the current goal and publish the result."""
        if self.goal is None:
            return None
        if self.position is None:
            self._pending = True
            self._event("plan_failed", "no odometry yet: the request waits for the first pose")
            return None
        self._pending = False
        goal = self.goal
        settings = self.params.settings(objective, replan)
        job = PlanJob(
            tuple(float(v) for v in self.position),  # type: ignore[arg-type]
            tuple(float(v) for v in goal.p_ned),  # type: ignore[arg-type]
            settings,
            self.limits,
            self.body,
            self.n_observed,
            self.yaw_rad,
            float(goal.yaw_rad),
        )
        async with self._lock:
            field = self.snapshot()
        try:
            res = await self._plan_adjusted(field, job)
        except PlanningError as exc:
            self.monitor = None
            alt = (
                ""
                if exc.alternative_m is None
                else f" (alternative {np.round(exc.alternative_m, 2).tolist()})"
            )
            self._event("plan_failed", f"{exc.code}: {exc}{alt}")
            self.report(HealthLevel.OK, f"planning failed: {exc.code}")
            return None
        self.last_result = res
        if not res.ok:
            self.monitor = None
            self._event("plan_failed", f"no feasible path: {res.reason}")
            return res
        self.path_id += 1
        knots = res.knots_m.copy()
        self.ctx.bus.publish(
            PATH,
            Path(
                self.ctx.clock.now_ns(),
                self.path_id,
                knots,
                self.params.waypoint_speed_m_s,
            ),
        )
        self.monitor = PathMonitor(res.smooth_m, self.path_id)
        self._event(
            "path_valid",
            f"path {self.path_id}: {res.length_m:.1f} m, min clearance {res.min_clearance_m:.2f} m,"
            f" {res.space}/{res.planner}/{res.objective} in {res.planning_time_s:.2f} s",
        )
        return res

    async def _plan_adjusted(self, field: DistanceField, job: PlanJob) -> PlanResult:
        """Plan; a start or goal inside the safety margin is moved to the nearest valid
        position by the planner itself (at most ``planning.adjust_max_m`` away; the move is
        logged from the result's attempts).

        A start inside the margin is a vehicle that just left the dock or was pushed close to
        an obstacle: the controller's approach brings it onto the path start (a prepended
        corner would break C2). A goal inside it (an inspection point near a structure) is
        approached as closely as the margin allows.
        """
        res = await self.executor.plan(field, job)
        for note in res.attempts:
            if " moved " in note:
                self.log.info("%s", note)
        return res

    async def on_goal(self, goal: Goal) -> PlanResult | None:
        self.goal = goal
        return await self.request("length")

    def on_odometry(self, odom: Odometry) -> None:
        self.position = np.asarray(odom.p_m, dtype=np.float64).reshape(3).copy()
        self.yaw_rad = yaw_of(np.asarray(odom.q_wb))
        if self.monitor is not None:
            self.monitor.update_progress(self.position)

    async def on_occupancy(self, upd: OccupancyUpdate) -> MonitorReport | None:
        async with self._lock:
            await self.ctx.workers.run(self._apply, upd)
        if self.monitor is None:
            return None
        async with self._lock:
            field = self.snapshot()
        world = PlanningWorld(field, self.body, self.n_observed)
        monitor = self.monitor

        def check() -> MonitorReport:
            # the exact checker (an FCL OcTree of the map) is built here, off the event loop
            return monitor.check(world.checker, world.exact, self.params.lookahead_m)

        rep = await self.ctx.workers.run(check)
        self.last_report = rep
        if rep.collision_ahead:
            self.monitor = None
            self._event("collision_ahead", rep.describe())
            await self.request("clearance", replan=True)
        return rep

    async def run(self) -> None:
        async def goals() -> None:
            async for g in self._goals:
                await self.on_goal(g)

        async def odom() -> None:
            async for o in self._odom:
                self.on_odometry(o)
                if self._pending:
                    await self.request("length")

        async def occupancy() -> None:
            async for u in self._occ:
                await self.on_occupancy(u)

        async with asyncio.TaskGroup() as tg:
            tg.create_task(goals())
            tg.create_task(odom())
            tg.create_task(occupancy())

    async def stop(self) -> None:
        self.executor.close()


def planning_nodes(cfg: Any, ctx: NodeContext) -> list[Node]:
    """Mapping and planning nodes from a daemon ``Config`` (defaults for absent sections)."""
    mapping = cfg.daemon.mapping
    planning = cfg.daemon.planning
    return [
        MappingNode(ctx, mapping),
        PlanningNode(ctx, cfg.vehicle, planning, mapping),
    ]

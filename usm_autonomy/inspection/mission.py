"""The section 16.1.1 mission without prior pipe knowledge: find the pipe, follow it, search
when it is lost, return to the dock (figures 16.2-16.4).

Known before the dive (section 16.1): the dock, the two structures and the seabed depth; not
the pipe. :class:`PipeFollowMission` flies to the first structure, then asks a
:class:`~usm_autonomy.inspection.pipe_follow.PipeFollower` for one goal at a time (fed by
``inspection/pipe_points``), each flown as a leg through the planner exactly as the prior-map
runner does. When following ends at the second structure it passes over it and returns to the
dock; when the search is exhausted it raises the event ``inspection/alert`` ("manual inspection
needed") and returns to the dock.

Evaluation (simulation only, reads ``sim/truth/pipes``): the horizontal cross-track distance of
the vehicle to the true pipe axis, sampled every ``sample_s`` while inspecting (from the first
FOLLOW goal to the end of following), in :attr:`PipeFollowMission.summary`.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from usm_autonomy.core.clock import NS_PER_S
from usm_autonomy.core.messages import Event
from usm_autonomy.core.node import NodeContext
from usm_autonomy.core.topics import EVENTS, ODOMETRY
from usm_autonomy.inspection.config import PipeFollowParams
from usm_autonomy.inspection.pipe_follow import Phase, PipeFollower
from usm_autonomy.inspection.topics import PIPE_POINTS
from usm_autonomy.mission.pipe_inspection import Leg, MissionRunner, PriorMap

__all__ = ["cross_track_m", "MissionSummary", "PipeFollowMission"]

FloatArray = npt.NDArray[np.float64]


def cross_track_m(xy: npt.ArrayLike, polyline_xy: npt.ArrayLike) -> FloatArray:
    """Horizontal distance (N,) of points to a polyline (M, 2)."""
    p = np.asarray(xy, np.float64).reshape(-1, 2)
    q = np.asarray(polyline_xy, np.float64).reshape(-1, 2)
    if len(q) < 2:
        raise ValueError("the polyline needs at least 2 vertices")
    a, b = q[:-1], q[1:]
    ab = b - a
    L2 = np.maximum((ab**2).sum(axis=1), 1e-12)
    t = np.clip(((p[:, None, :] - a[None]) * ab[None]).sum(axis=2) / L2, 0.0, 1.0)
    foot = a[None] + t[..., None] * ab[None]
    d: FloatArray = np.min(np.linalg.norm(p[:, None, :] - foot, axis=2), axis=1)
    return d


@dataclass
class MissionSummary:
    success: bool = False
    end_phase: str = ""
    alert: bool = False
    legs: int = 0
    legs_ok: int = 0
    searches: int = 0
    reacquired: int = 0
    pipe_points: int = 0
    distance_m: float = 0.0
    dock_error_m: float = math.nan
    inspect_time_s: float = 0.0
    cross_track_m: list[float] = field(default_factory=list)
    goal_cross_track_m: list[float] = field(default_factory=list)  # FOLLOW/BRIDGE goals

    @property
    def cross_track_mean_m(self) -> float:
        return float(np.mean(self.cross_track_m)) if self.cross_track_m else math.nan

    @property
    def cross_track_median_m(self) -> float:
        return float(np.median(self.cross_track_m)) if self.cross_track_m else math.nan

    @property
    def goal_cross_track_mean_m(self) -> float:
        return float(np.mean(self.goal_cross_track_m)) if self.goal_cross_track_m else math.nan

    @property
    def cross_track_max_m(self) -> float:
        return float(np.max(self.cross_track_m)) if self.cross_track_m else math.nan


class PipeFollowMission(MissionRunner):
    """See the module docstring."""

    name = "pipe_follow_mission"

    def __init__(self, ctx: NodeContext, prior: PriorMap, params: PipeFollowParams,
                 speed_m_s: float, autostart: bool, transit_altitude_m: float = 4.0,
                 localisation: str = "oracle", max_goals: int = 80, sample_s: float = 1.0,
                 dock_tolerance_m: float = 3.0) -> None:
        if len(prior.structures) < 2:
            raise ValueError("pipe following needs the positions of two structures")
        z_t = prior.seabed_depth_m - transit_altitude_m
        (na, xya, ha), (nb, xyb, hb) = prior.structures[:2]
        # arrive at the first structure heading for the second: the pipe runs between them,
        # so the turn onto it is small
        yaw_ab = math.atan2(xyb[1] - xya[1], xyb[0] - xya[0])
        self.leg_a = Leg(f"to {na}", np.array([*xya, min(z_t, prior.seabed_depth_m - ha
                                                          - transit_altitude_m / 2)]), yaw_ab)
        self.leg_b = Leg(f"over {nb}", np.array([*xyb, min(z_t, prior.seabed_depth_m - hb
                                                            - transit_altitude_m / 2)]))
        self.leg_dock = Leg("return to dock", np.array([*prior.dock_xy, z_t]))
        super().__init__(ctx, [self.leg_a], speed_m_s, autostart, localisation=localisation)
        self.prior = prior
        self.params = params
        self.follower = PipeFollower(params, xya, xyb, z_t)
        self.max_goals = max_goals
        self.sample_ns = int(sample_s * NS_PER_S)
        self.dock_tolerance_m = dock_tolerance_m
        self.summary = MissionSummary()
        self._inspecting = False
        self._pipe_sub = ctx.bus.subscribe(PIPE_POINTS)
        self._odo_eval = ctx.bus.subscribe(ODOMETRY)

    async def _feed(self) -> None:
        async for msg in self._pipe_sub:
            self.follower.add_points(msg.p_ned)

    async def _evaluate(self) -> None:
        """Cross-track distance to the true axis (simulation truth, evaluation only)."""
        from usm_autonomy.sim.topics import TRUTH_PIPES

        while True:
            await self.ctx.clock.sleep(self.sample_ns)
            truth = self.ctx.bus.latest(TRUTH_PIPES)
            odo = self._odo_eval.poll()
            if odo is None:
                odo = self.ctx.bus.latest(ODOMETRY)
            if not self._inspecting or truth is None or odo is None or not truth.axes_ned:
                continue
            d = min(float(cross_track_m(odo.p_m[:2], ax[:, :2])[0]) for ax in truth.axes_ned)
            self.summary.cross_track_m.append(d)

    async def _fly(self, leg: Leg) -> bool:
        i = self.summary.legs + 1
        g = leg.goal_ned
        self.log.info("leg %d: %s -> goal (%.1f, %.1f, %.1f)", i, leg.name, g[0], g[1], g[2])
        res = await self._leg(leg)
        self.progress.results.append(res)
        self.summary.legs += 1
        self.summary.legs_ok += int(res.ok)
        self.log.info("leg %d %s: %s in %.1f s (%.1f m travelled so far)", i,
                      "done" if res.ok else "FAILED", res.reason, res.duration_s,
                      self.progress.distance_m)
        return res.ok

    def _goal_errors(self, goals_xy: list[FloatArray]) -> None:
        """Cross-track distance of the following goals to the true axis (evaluation)."""
        from usm_autonomy.sim.topics import TRUTH_PIPES

        truth = self.ctx.bus.latest(TRUTH_PIPES)
        if truth is None or not truth.axes_ned or not goals_xy:
            return
        g = np.stack(goals_xy)
        d = np.min(np.stack([cross_track_m(g, ax[:, :2]) for ax in truth.axes_ned]), axis=0)
        self.summary.goal_cross_track_m = d.tolist()

    def _alert(self, reason: str) -> None:
        self.summary.alert = True
        self.log.error("ALERT: %s: manual inspection needed", reason)
        self.ctx.bus.publish(EVENTS, Event(self.ctx.clock.now_ns(), "inspection", "alert",
                                           f"{reason}: manual inspection needed"))

    async def run(self) -> None:
        await self._wait_for("IDLE")
        if not self.autostart:
            self.log.info("pipe-following mission loaded; waiting for an operator start")
            return
        self.log.info("pipe inspection WITHOUT prior pipe knowledge (following from %s), "
                      "localisation %s", self.params.observer_source, self.localisation)
        async with asyncio.TaskGroup() as tg:
            feed = tg.create_task(self._feed())
            ev = tg.create_task(self._evaluate())
            try:
                await self._mission()
            finally:
                feed.cancel()
                ev.cancel()

    async def _mission(self) -> None:
        clock = self.ctx.clock
        self._event("start", "autostart")
        await self._wait_for("DP")
        await self._fly(self.leg_a)
        t_inspect = None
        fol = self.follower
        goals_xy: list[FloatArray] = []
        while self.state != "ABORT" and self.summary.legs < self.max_goals:
            p = self._track_distance()
            if p is None:
                await clock.sleep(NS_PER_S // 2)
                continue
            goal = fol.next_goal(p)
            if goal is None:
                break
            if goal.phase != Phase.ACQUIRE and not self._inspecting:
                self._inspecting = True
                t_inspect = clock.now_ns()
                self.log.info("pipe found: %d pipe points, following", len(fol.points))
            ax = fol.axis
            head = "" if ax is None else (f", head ({ax.head_xy[0]:.1f}, {ax.head_xy[1]:.1f})")
            self.log.info("%s: %s (%d pipe points%s)", goal.phase.value, goal.reason,
                          len(fol.points), head)
            if goal.phase in (Phase.FOLLOW, Phase.BRIDGE):
                goals_xy.append(goal.p_ned[:2].copy())
            await self._fly(Leg(f"{goal.phase.value.lower()} {fol.stats.goals}", goal.p_ned,
                                goal.yaw_rad))
        self._inspecting = False
        if t_inspect is not None:
            self.summary.inspect_time_s = (clock.now_ns() - t_inspect) / NS_PER_S
        s = self.summary
        s.end_phase = fol.phase.value
        s.searches, s.reacquired = fol.stats.searches, fol.stats.reacquired
        s.pipe_points = len(fol.points)
        self._goal_errors(goals_xy)
        if fol.phase == Phase.END:
            self.log.info("pipe followed to the second structure (%d searches, %d re-acquired)",
                          s.searches, s.reacquired)
            await self._fly(self.leg_b)
        elif fol.phase == Phase.ALERT:
            self._alert(f"pipe lost after {s.searches} search geofences")
        else:
            self._alert(f"following stopped in {fol.phase.value} after {s.legs} legs")
        dock_ok = await self._fly(self.leg_dock)
        p = self._track_distance()
        if p is not None:
            s.dock_error_m = float(np.linalg.norm(p[:2] - self.leg_dock.goal_ned[:2]))
        s.distance_m = self.progress.distance_m
        s.success = (fol.phase == Phase.END and (dock_ok or s.dock_error_m
                                                 <= self.dock_tolerance_m))
        self.log.info("mission finished: %s; following ended %s, %d legs (%d reached), "
                      "%.1f m travelled, cross-track mean %.2f m (median %.2f, max %.2f m) over "
                      "%d samples, goals %.2f m off the axis, dock error %.1f m",
                      "SUCCESS" if s.success else "FAILED", s.end_phase, s.legs, s.legs_ok,
                      s.distance_m, s.cross_track_mean_m, s.cross_track_median_m,
                      s.cross_track_max_m, len(s.cross_track_m), s.goal_cross_track_mean_m,
                      s.dock_error_m)
        if self.state == "DP":
            self._event("complete", f"pipe following {s.end_phase}, "
                        f"{'success' if s.success else 'failed'}")
        self.done.set()

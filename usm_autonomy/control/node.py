"""Control node: the async shell around ``ControlLaw`` (thesis chapter 15, figure 15.2).

Runs at ``control.rate_hz`` on the vehicle clock. Mission state selects the control mode:
MOVE follows the latest planned path (move full body), DP/IDLE/BOOT hold the pose reached
(DP full body), ABORT stops. Each tick takes the latest odometry (base-link pose) and joint
angles, steps the law and publishes a ``VelocityCommand``. A path the USM cannot follow, or a
deviation beyond ``control.max_deviation_m``, raises ``objective_unattainable``; the end of the
path raises ``goal_reached`` (both as events for the mission state machine). A tick that ends
after the next tick's deadline counts as a missed deadline.
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np

from usm_autonomy.config.loader import Config
from usm_autonomy.config.schema import ControlSection, VehicleFile
from usm_autonomy.control.guidance import GuidanceParams
from usm_autonomy.control.kinematics import UsmGeometry
from usm_autonomy.control.law import ControlLaw, ControlParams
from usm_autonomy.control.modes import ControlMode, Outcome
from usm_autonomy.control.path import PathError
from usm_autonomy.core.clock import NS_PER_S
from usm_autonomy.core.geometry import quat_to_rot
from usm_autonomy.core.messages import Event, HealthLevel, VelocityCommand
from usm_autonomy.core.node import Node, NodeContext
from usm_autonomy.core.topics import CMD_VELOCITY, EVENTS, JOINTS, MISSION_STATE, ODOMETRY, PATH

__all__ = ["ControlNode", "geometry_from_vehicle", "params_from_config", "control_nodes"]


def geometry_from_vehicle(vehicle: VehicleFile) -> UsmGeometry:
    """The kinematic chain of a vehicle file (lists ordered head first there)."""
    return UsmGeometry.from_head_first(
        vehicle.link_lengths_m,
        vehicle.joint_axes,
        vehicle.joint_limit_rad,
        vehicle.joint_rate_limit_rad_s,
        vehicle.base_link,
    )


def params_from_config(section: ControlSection, speed_m_s: float) -> ControlParams:
    return ControlParams(
        guidance=GuidanceParams(
            speed_m_s=speed_m_s, lookahead_m=section.lookahead_m, law=section.law
        ),
        max_deviation_m=section.max_deviation_m,
        max_odometry_age_s=section.max_odometry_age_s,
        nominal_dt_s=1.0 / section.rate_hz,
    )


class ControlNode(Node):
    name = "control"
    boot_step = "ready"

    def __init__(
        self, ctx: NodeContext, geometry: UsmGeometry, params: ControlParams, rate_hz: float
    ) -> None:
        super().__init__(ctx)
        self.law = ControlLaw(geometry, params)
        self.period_ns = int(round(NS_PER_S / rate_hz))
        self.max_age_ns = int(params.max_odometry_age_s * NS_PER_S)
        self.steps = 0
        self.missed_deadlines = 0
        self.step_wall_s: deque[float] = deque(maxlen=60_000)  # last 10 min at 100 Hz
        self._mission_state = "BOOT"
        self._path_id: int | None = None
        self._reported: Outcome = Outcome.NONE

    def _event(self, name: str, reason: str) -> None:
        self.ctx.bus.publish(EVENTS, Event(self.ctx.clock.now_ns(), "control", name, reason))

    def _follow(self, waypoints: np.ndarray, path_id: int) -> None:
        self._path_id = path_id
        try:
            self.law.set_path(waypoints)
            self._reported = Outcome.NONE
            self.log.info("following path %d (%d waypoints)", path_id, len(waypoints))
        except (PathError, ValueError) as exc:
            self.log.warning("path %d refused: %s", path_id, exc)
            self._event("objective_unattainable", f"path {path_id} refused: {exc}")
            self.law.hold()

    async def run(self) -> None:
        bus, clock = self.ctx.bus, self.ctx.clock
        odo_sub = bus.subscribe(ODOMETRY)
        joint_sub = bus.subscribe(JOINTS)
        path_sub = bus.subscribe(PATH)
        state_sub = bus.subscribe(MISSION_STATE)
        odo = joints = None
        path = bus.latest(PATH)
        self.law.hold()
        next_ns = clock.now_ns()
        while True:
            for st in state_sub.drain():
                prev, self._mission_state = self._mission_state, st.state
                if st.state == "MOVE" and prev != "MOVE" and path is not None:
                    self._follow(path.waypoints_ned, path.path_id)
                elif st.state == "ABORT":
                    self.law.stop("mission ABORT")
                elif st.state != "MOVE" and prev == "MOVE":
                    self.law.hold()
            new_path = path_sub.poll()
            if new_path is not None:
                path = new_path
                if self._mission_state == "MOVE" and new_path.path_id != self._path_id:
                    self._follow(new_path.waypoints_ned, new_path.path_id)
            odo = odo_sub.poll() or odo
            joints = joint_sub.poll() or joints
            now = clock.now_ns()
            if (
                odo is not None
                and self.law.mode is ControlMode.STOPPING
                and self.law.outcome is Outcome.STALE_ODOMETRY
                and now - odo.t_ns <= self.max_age_ns
            ):
                # fresh odometry again: hold where we are (DP), or resume the path in MOVE
                self.log.info("odometry fresh again: leaving STOPPING")
                if self._mission_state == "MOVE" and path is not None:
                    self._follow(path.waypoints_ned, path.path_id)
                else:
                    self.law.hold()
            if odo is not None and joints is not None:
                w0 = time.perf_counter()
                out = self.law.step(
                    now / NS_PER_S,
                    quat_to_rot(odo.q_wb),
                    odo.p_m,
                    joints.q_rad,
                    pose_t_s=min(odo.t_ns, joints.t_ns) / NS_PER_S,
                )
                self.step_wall_s.append(time.perf_counter() - w0)
                self.steps += 1
                bus.publish(
                    CMD_VELOCITY,
                    VelocityCommand(now, out.twist_b, out.qdot, out.mode.value),
                )
                self._check_outcome(out.mode)
            next_ns += self.period_ns
            if clock.now_ns() > next_ns:
                self.missed_deadlines += 1
                next_ns = clock.now_ns() + self.period_ns
            await clock.sleep_until(next_ns)

    async def stop(self) -> None:
        if self.step_wall_s:
            w = np.asarray(self.step_wall_s) * 1e3
            self.log.info(
                "control: %d steps at %.0f Hz, %d missed deadlines, step time mean %.3f ms, "
                "p99 %.3f ms",
                self.steps,
                NS_PER_S / self.period_ns,
                self.missed_deadlines,
                float(w.mean()),
                float(np.percentile(w, 99)),
            )

    def _check_outcome(self, mode: ControlMode) -> None:
        outcome = self.law.outcome
        if outcome is self._reported:
            return
        self._reported = outcome
        if outcome is Outcome.PATH_COMPLETE:
            self._event("goal_reached", "end of path reached")
        elif outcome is Outcome.OBJECTIVE_UNATTAINABLE:
            self._event("objective_unattainable", self.law.reason)
        elif mode is ControlMode.STOPPING and outcome is not Outcome.STOP_REQUESTED:
            self.report(HealthLevel.DEGRADED, f"controller stopping: {self.law.reason}")


def control_nodes(cfg: Config, ctx: NodeContext) -> list[Node]:
    geometry = geometry_from_vehicle(cfg.vehicle)
    params = params_from_config(cfg.daemon.control, cfg.mission.speed_m_s)
    return [ControlNode(ctx, geometry, params, cfg.daemon.control.rate_hz)]

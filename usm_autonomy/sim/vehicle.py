"""Kinematic USM for the simulator: the control module's link chain driven by commands.

The vehicle integrates the commanded base twist and joint rates with the kernel of
``usm_autonomy.control.kinematics.integrate_kinematics`` (eq. (15.28): Euler step, joint rates
saturated at the joint-rate limit, joint limits enforced, roll held at zero, assumption 15.2.2),
so the simulator and the controller share one forward-kinematics model (D-H, eq. (2.5)). Two
additions make the motion physical enough for inertial sensing: an optional first-order lag
from commanded to actual twist (the thesis assumes perfect tracking; ``usm.response_s = 0``
restores it) and an ocean current acting on the base, a constant plus a first-order
Gauss-Markov part (the UUV Simulator's current model). A command older than
``usm.command_timeout_s`` is treated as zero.
"""

from __future__ import annotations

import math

import numpy as np

from usm_autonomy.config.schema import VehicleFile
from usm_autonomy.control.kinematics import (
    UsmState,
    euler_step,
    link_frames,
    rotation_zyx,
)
from usm_autonomy.control.node import geometry_from_vehicle
from usm_autonomy.sim.scenarios import CurrentSection, UsmSection

__all__ = ["OceanCurrent", "KinematicUsm", "geometry_from_vehicle"]


class OceanCurrent:
    """v_c(t) = v_const + b(t), b a first-order Gauss-Markov process per axis (NED)."""

    def __init__(self, sec: CurrentSection, rng: np.random.Generator) -> None:
        self.sec = sec
        self.rng = rng
        self.b = np.zeros(3)
        if sec.random_walk_m_s > 0:
            self.b = rng.normal(0.0, sec.random_walk_m_s, 3)
            if not sec.vertical:
                self.b[2] = 0.0
        self.const = np.asarray(sec.constant_m_s, float)
        self._noise = np.zeros((0, 3))
        self._k = 0

    def step(self, dt_s: float) -> np.ndarray:
        """Advance by ``dt_s`` and return the current velocity (3,)."""
        s = self.sec
        if s.random_walk_m_s > 0:
            if self._k >= self._noise.shape[0]:  # draw the driving noise in blocks
                self._noise = self.rng.standard_normal((4096, 3))
                self._k = 0
            n = self._noise[self._k]
            self._k += 1
            a = math.exp(-dt_s / s.time_constant_s)
            k = s.random_walk_m_s * math.sqrt(1.0 - a * a)
            b = self.b
            b[0] = a * b[0] + k * n[0]
            b[1] = a * b[1] + k * n[1]
            b[2] = a * b[2] + k * n[2] if s.vertical else 0.0
        return self.const + self.b

    @property
    def velocity(self) -> np.ndarray:
        return self.const + self.b


class KinematicUsm:
    """The simulated vehicle: state, commands, current and the sensor-carrying link."""

    def __init__(
        self, vf: VehicleFile, sec: UsmSection, rng: np.random.Generator, t0_s: float = 0.0
    ) -> None:
        self.vf = vf
        self.sec = sec
        self.geometry = geometry_from_vehicle(vf)
        g = self.geometry
        R0 = rotation_zyx(0.0, 0.0, math.radians(sec.start_yaw_deg))
        self.state = UsmState(R0, np.asarray(sec.start_m, float), np.zeros(g.n_joints))
        self.current = OceanCurrent(sec.current, rng)
        self.t_s = t0_s
        self.twist_cmd = np.zeros(6)
        self.qdot_cmd = np.zeros(g.n_joints)
        self.cmd_t_s = -np.inf
        self.twist = np.zeros(6)
        self.qdot = np.zeros(g.n_joints)
        self.sensor_index = g.n_links - 1 if sec.sensor_link == "head" else g.base_index
        self._rate = float(g.joint_rate_limit_rad_s)
        self._zero_twist = np.zeros(6)
        self._zero_qdot = np.zeros(g.n_joints)

    def command(self, twist_b: np.ndarray, qdot: np.ndarray, t_s: float) -> None:
        """Set the commanded base twist [u, v, w, p, q, r] (FRD) and joint rates."""
        tw = np.asarray(twist_b, float).reshape(-1)
        qd = np.asarray(qdot, float).reshape(-1)
        if tw.shape != (6,):
            raise ValueError(f"twist_b must have 6 entries, got {tw.shape}")
        if qd.shape != (self.geometry.n_joints,):
            raise ValueError(
                f"joint rates must have {self.geometry.n_joints} entries, got {qd.shape}"
            )
        if not (np.all(np.isfinite(tw)) and np.all(np.isfinite(qd))):
            raise ValueError("command contains non-finite values")
        speed = float(np.linalg.norm(tw[:3]))
        if speed > self.vf.max_speed_m_s:
            tw = tw.copy()
            tw[:3] *= self.vf.max_speed_m_s / speed
        self.twist_cmd = tw
        self.qdot_cmd = qd
        self.cmd_t_s = t_s

    def _step(self, h: float) -> None:
        """One fixed step: command lag, current, then eq. (15.28) (``integrate_kinematics``'s
        kernel, called directly: the commands were validated by :meth:`command`)."""
        if self.t_s - self.cmd_t_s > self.sec.command_timeout_s:
            tw_c = self._zero_twist
            qd_c = self._zero_qdot
        else:
            tw_c, qd_c = self.twist_cmd, self.qdot_cmd
        if self.sec.response_s > 0:
            k = 1.0 - math.exp(-h / self.sec.response_s)
            self.twist = self.twist + k * (tw_c - self.twist)
            self.qdot = self.qdot + k * (qd_c - self.qdot)
        else:
            self.twist = tw_c.copy()
            self.qdot = qd_c.copy()
        vc = self.current.step(h)
        s = self.state
        g = self.geometry
        R, p, q = euler_step(
            s.R_wb, s.p_w, s.q, self.twist, self.qdot, h, vc, self._rate, g.q_min, g.q_max
        )
        self.state = UsmState(R, p, q)
        self.t_s += h

    def advance_to(self, t_s: float) -> None:
        """Integrate with the fixed step until ``t_s`` (the last step is shortened)."""
        h = self.sec.step_s
        while self.t_s < t_s - 1e-12:
            self._step(min(h, t_s - self.t_s))

    def link_frames(self) -> np.ndarray:
        """World pose (N+1, 4, 4) of every link (tail first), FRD at the link centres."""
        s = self.state
        return link_frames(self.geometry, s.R_wb, s.p_w, s.q)

    def sensor_pose(self, frames: np.ndarray | None = None) -> np.ndarray:
        """T_w_s (4, 4) of the link that carries the IMU and cameras."""
        f = self.link_frames() if frames is None else frames
        return f[self.sensor_index]

    def base_pose(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.state.R_wb
        T[:3, 3] = self.state.p_w
        return T

    @property
    def base_velocity_w(self) -> np.ndarray:
        """Base velocity in NED including the current."""
        return self.state.R_wb @ self.twist[:3] + self.current.velocity

"""Sensor carriers: the scripted hand-held rig and the commanded kinematic USM.

Both give the true motion of the IMU/body frame at IMU sample times (``MotionSamples``) and the
world poses of every link. The rig is analytic (any time, any order). The USM is integrated
forward in time: asking for sample k integrates the vehicle to sample k + 1, so rates and
accelerations of the sensor link are central differences over one sample period,
omega_k = log(R_{k-1}^T R_{k+1}) / (2 dt) and a_k = (p_{k+1} - 2 p_k + p_{k-1}) / dt^2.
"""

from __future__ import annotations

from collections import deque
from typing import Protocol

import numpy as np

from usm_autonomy.config.schema import VehicleFile
from usm_autonomy.sim.scenarios import ScenarioFile
from usm_autonomy.sim.trajectory import MotionSamples, RigTrajectory, rig_trajectory, so3_log
from usm_autonomy.sim.vehicle import KinematicUsm

__all__ = ["Platform", "RigPlatform", "UsmPlatform", "make_platform"]


class Platform(Protocol):
    """What the simulator engine needs from a sensor carrier."""

    kind: str

    def motion(self, t_s: np.ndarray) -> MotionSamples: ...

    def link_frames(self, t_s: float) -> np.ndarray: ...

    def base_pose(self, t_s: float) -> np.ndarray: ...

    def joint_angles(self, t_s: float) -> np.ndarray: ...

    def base_velocity(self, t_s: float) -> np.ndarray: ...

    def command(self, twist_b: np.ndarray, qdot: np.ndarray, t_s: float) -> None: ...


class RigPlatform:
    """The hand-held rig: one rigid body on a scripted trajectory (commands are ignored)."""

    kind = "rig"

    def __init__(self, traj: RigTrajectory) -> None:
        self.traj = traj

    def motion(self, t_s: np.ndarray) -> MotionSamples:
        return self.traj.motion(np.asarray(t_s, float))

    def base_pose(self, t_s: float) -> np.ndarray:
        t = np.array([t_s])
        T = np.eye(4)
        T[:3, :3] = self.traj.attitude(t)[0]
        T[:3, 3] = self.traj.position(t)[0]
        return T

    def link_frames(self, t_s: float) -> np.ndarray:
        return self.base_pose(t_s)[None]

    def joint_angles(self, t_s: float) -> np.ndarray:
        return np.zeros(0)

    def base_velocity(self, t_s: float) -> np.ndarray:
        return self.traj.motion(np.array([t_s])).v_w[0]

    def command(self, twist_b: np.ndarray, qdot: np.ndarray, t_s: float) -> None:
        """The rig is carried by hand: control commands have no effect."""


class UsmPlatform:
    """The kinematic USM, integrated forward; the sensor link carries the IMU."""

    kind = "usm"

    def __init__(self, usm: KinematicUsm, rate_hz: float) -> None:
        self.usm = usm
        self.dt = 1.0 / rate_hz
        self._t: deque[float] = deque(maxlen=512)
        self._T: deque[np.ndarray] = deque(maxlen=512)
        self._frames: deque[np.ndarray] = deque(maxlen=512)
        self._base: deque[np.ndarray] = deque(maxlen=512)
        self._q: deque[np.ndarray] = deque(maxlen=512)
        frames = usm.link_frames()
        for t in (usm.t_s - self.dt, usm.t_s):  # at rest before the start
            self._record(t, frames)

    def _record(self, t: float, frames: np.ndarray) -> None:
        self._t.append(t)
        self._frames.append(frames)
        self._T.append(frames[self.usm.sensor_index])
        self._base.append(self.usm.base_pose())
        self._q.append(self.usm.state.q.copy())

    def _ensure(self, t_s: float) -> None:
        while self._t[-1] < t_s - 1e-9:
            t_next = self._t[-1] + self.dt
            self.usm.advance_to(t_next)
            self._record(t_next, self.usm.link_frames())

    def _index(self, t_s: float) -> int:
        """Index of the recorded sample at ``t_s`` (samples are uniform in time)."""
        n = len(self._t)
        k = n - 1 - int(round((self._t[-1] - t_s) / self.dt))
        if not 0 < k < n or abs(self._t[k] - t_s) > 0.25 * self.dt:
            raise ValueError(
                f"no USM sample at t = {t_s:.4f} s (history {self._t[0]:.3f}..{self._t[-1]:.3f})"
            )
        return k

    def motion(self, t_s: np.ndarray) -> MotionSamples:
        ts = np.asarray(t_s, float)
        if ts.size == 0:
            z = np.zeros((0, 3))
            return MotionSamples(ts, z, np.zeros((0, 3, 3)), z, z, z)
        self._ensure(float(ts[-1]) + self.dt)
        idx = [self._index(float(t)) for t in ts]
        T = np.stack([self._T[k] for k in idx])
        Tm = np.stack([self._T[k - 1] for k in idx])
        Tp = np.stack([self._T[k + 1] for k in idx])
        dt = self.dt
        p, pm, pp = T[:, :3, 3], Tm[:, :3, 3], Tp[:, :3, 3]
        v = (pp - pm) / (2 * dt)
        a = (pp - 2 * p + pm) / (dt * dt)
        omega = so3_log(np.einsum("nji,njk->nik", Tm[:, :3, :3], Tp[:, :3, :3])) / (2 * dt)
        return MotionSamples(ts, p.copy(), T[:, :3, :3].copy(), v, a, omega)

    def link_frames(self, t_s: float) -> np.ndarray:
        self._ensure(t_s)
        return self._frames[self._index(t_s)]

    def base_pose(self, t_s: float) -> np.ndarray:
        self._ensure(t_s)
        return self._base[self._index(t_s)]

    def joint_angles(self, t_s: float) -> np.ndarray:
        self._ensure(t_s)
        return self._q[self._index(t_s)]

    def base_velocity(self, t_s: float) -> np.ndarray:
        """Base velocity (NED) over the sample period ending at ``t_s``."""
        self._ensure(t_s)
        k = self._index(t_s)
        return (self._base[k][:3, 3] - self._base[k - 1][:3, 3]) / self.dt

    def command(self, twist_b: np.ndarray, qdot: np.ndarray, t_s: float) -> None:
        self.usm.command(twist_b, qdot, t_s)


def make_platform(
    scn: ScenarioFile, vehicle: VehicleFile | None, rate_hz: float
) -> RigPlatform | UsmPlatform:
    """The scenario's sensor carrier."""
    if scn.platform == "rig":
        return RigPlatform(rig_trajectory(scn))
    if vehicle is None:
        raise ValueError("a 'usm' scenario needs a vehicle file (usm.vehicle_file)")
    rng = np.random.default_rng([scn.seed, 4])
    return UsmPlatform(KinematicUsm(vehicle, scn.usm, rng), rate_hz)

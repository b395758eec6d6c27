"""The simulator's pure core: one scenario's world, sensor carrier and sensor models.

``SimEngine.step(n)`` produces the next ``n`` IMU samples (eqs. (4.1)-(4.3)) with the pressure
output (eq. (4.5)) and the camera triggers that fall among them; ``render_stereo`` renders one
triggered stereo pair with its ground truth and is thread-safe (the node runs it on the worker
pool). No clock and no I/O here: the node and the exporter are the shells.

Timing: the IMU samples at ``sensors.imu.rate_hz`` (125 Hz); the cameras are triggered on every
``syncboard.trigger_ratio``-th sample (every 6th: 20.83 Hz). The sync board fires the trigger
half a shutter time early so that mid-exposure, and the image time stamp, coincide with that
IMU sample; motion blur integrates the motion over the shutter (5 ms) around it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from usm_autonomy.config.loader import load_file
from usm_autonomy.config.schema import SensorsFile, VehicleFile
from usm_autonomy.sim.camera_model import PRESET_SCALE, StereoRig
from usm_autonomy.sim.imu_model import ImuBatch, ImuNoise, ImuSimulator, specific_force
from usm_autonomy.sim.optics import water_optics
from usm_autonomy.sim.platform import RigPlatform, UsmPlatform, make_platform
from usm_autonomy.sim.pressure_model import PressureModel
from usm_autonomy.sim.render import FrameOutput, Renderer
from usm_autonomy.sim.scenarios import ScenarioFile, load_scenario
from usm_autonomy.sim.trajectory import MotionSamples
from usm_autonomy.sim.truth import frame_boxes
from usm_autonomy.sim.world import World, build_world

__all__ = ["SensorStep", "StereoResult", "SimEngine", "quat_wxyz"]


def quat_wxyz(R: np.ndarray) -> np.ndarray:
    """Hamilton quaternions (w, x, y, z) of rotation matrices (..., 3, 3)."""
    q = Rotation.from_matrix(R).as_quat()  # x, y, z, w
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


@dataclass(frozen=True)
class SensorStep:
    """A block of consecutive IMU samples with everything measured at them."""

    k0: int  # index of the first sample
    imu: ImuBatch
    motion: MotionSamples  # true motion of the IMU frame
    depth_true_m: np.ndarray  # (N,)
    voltage_v: np.ndarray  # (N,) pressure-sensor output
    depth_m: np.ndarray  # (N,) the calibration applied to the voltage
    triggers: list[tuple[int, int]]  # (camera sequence number, index into this block)

    @property
    def counters(self) -> np.ndarray:
        return self.k0 + np.arange(self.imu.t_s.shape[0])


@dataclass(frozen=True)
class StereoResult:
    """One rendered stereo pair and the left image's ground truth."""

    seq: int
    t_s: float
    left: FrameOutput
    right: FrameOutput
    boxes_px: np.ndarray
    class_ids: np.ndarray
    instance_ids: np.ndarray
    T_w_c0: np.ndarray
    T_w_c1: np.ndarray


class SimEngine:
    """World, platform and sensor models of one scenario (see the module docstring)."""

    def __init__(
        self,
        scn: ScenarioFile,
        path: Path | None = None,
        sensors: SensorsFile | None = None,
        vehicle: VehicleFile | None = None,
        render: bool = True,
        world: World | None = None,
    ) -> None:
        self.scn = scn
        self.path = path
        base = path.parent if path is not None else None
        if sensors is None:
            sensors = (
                load_file(base / scn.camera.sensors_file, SensorsFile) if base else SensorsFile()
            )
        if vehicle is None and scn.platform == "usm":
            vehicle = load_file(base / scn.usm.vehicle_file, VehicleFile) if base else VehicleFile()
        self.sensors = sensors
        self.vehicle = vehicle
        self.rate_hz = sensors.imu.rate_hz
        self.dt = 1.0 / self.rate_hz
        self.trigger_ratio = sensors.syncboard.trigger_ratio
        self.world = world if world is not None else build_world(scn)
        self.platform: RigPlatform | UsmPlatform = make_platform(scn, vehicle, self.rate_hz)
        self.rig = StereoRig.build(
            sensors.camera,
            PRESET_SCALE[scn.camera.preset],
            scn.camera.mount_position_m,
            scn.camera.mount_pitch_deg,
        )
        rng = np.random.default_rng([scn.seed, 5])
        self.imu = ImuSimulator(
            ImuNoise.from_section(scn.imu, self.rate_hz), rng, scn.imu.lowpass_hz,
            scn.imu.gravity_m_s2,
        )
        self.pressure = PressureModel(
            scn.pressure, sensors.depth, scn.water.density_kg_m3,
            np.random.default_rng([scn.seed, 6]),
        )
        self.optics = water_optics(scn.water, scn.lights)
        self.renderers: tuple[Renderer, Renderer] | None = None
        if render:
            # the lamp is mounted at lights.offset_m in the left camera's frame: both cameras
            # see the scene lit by that one lamp
            T_c1_c0 = np.linalg.inv(self.rig.T_b_c1) @ self.rig.T_b_c0
            lamp_c1 = T_c1_c0[:3, :3] @ self.optics.light_offset_c + T_c1_c0[:3, 3]
            self.renderers = (
                Renderer(self.world, self.rig.left, self.optics, scn.camera, seed=scn.seed),
                Renderer(self.world, self.rig.right, self.optics, scn.camera, seed=scn.seed + 1,
                         lamp_offset_c=lamp_c1),
            )
        self.k = 0  # next IMU sample index
        self.shutter_s = sensors.camera.shutter_s

    @classmethod
    def from_name(cls, name: str | Path, render: bool = True) -> SimEngine:
        scn, path = load_scenario(name)
        return cls(scn, path, render=render)

    # -- time ------------------------------------------------------------------------------
    def sample_time(self, k: int) -> float:
        return k * self.dt

    @property
    def t_s(self) -> float:
        """Time of the next sample."""
        return self.sample_time(self.k)

    # -- sensors ---------------------------------------------------------------------------
    def step(self, n: int) -> SensorStep:
        """The next ``n`` IMU/pressure samples and the camera triggers among them."""
        if n < 0:
            raise ValueError(f"n must be >= 0, got {n}")
        ks = self.k + np.arange(n)
        t = ks * self.dt
        mo = self.platform.motion(t)
        f_b = specific_force(mo.R_wb, mo.a_w, self.scn.imu.gravity_m_s2)
        batch = self.imu.measure(t, mo.omega_b, f_b)
        depth = mo.p_w[:, 2]
        volt = self.pressure.voltage(depth)
        trig = [(int(k // self.trigger_ratio), i) for i, k in enumerate(ks)
                if k % self.trigger_ratio == 0]
        self.k += n
        return SensorStep(
            k0=int(ks[0]) if n else self.k,
            imu=batch,
            motion=mo,
            depth_true_m=depth,
            voltage_v=volt,
            depth_m=self.pressure.depth_from_voltage(volt),
            triggers=trig,
        )

    def command(self, twist_b: np.ndarray, qdot: np.ndarray, t_s: float) -> None:
        """Forward a control command to the platform (ignored by the hand-held rig)."""
        self.platform.command(twist_b, qdot, t_s)

    # -- cameras ---------------------------------------------------------------------------
    def camera_poses(self, T_w_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return T_w_b @ self.rig.T_b_c0, T_w_b @ self.rig.T_b_c1

    @staticmethod
    def body_pose(motion: MotionSamples, i: int, dt_s: float = 0.0) -> np.ndarray:
        """Body pose of sample ``i``, extrapolated by ``dt_s`` with its velocity and rate."""
        T = np.eye(4)
        R = motion.R_wb[i]
        T[:3, :3] = R @ Rotation.from_rotvec(motion.omega_b[i] * dt_s).as_matrix()
        T[:3, 3] = motion.p_w[i] + motion.v_w[i] * dt_s
        return T

    def render_stereo(
        self, seq: int, t_s: float, motion: MotionSamples, i: int, boxes: bool = True
    ) -> StereoResult:
        """Render the pair triggered at sample ``i`` of ``motion`` (thread-safe).

        ``boxes=False`` skips the ground-truth boxes (sensor output only).
        """
        if self.renderers is None:
            raise RuntimeError("this engine was built with render=False")
        T_w_b = self.body_pose(motion, i)
        T0, T1 = self.camera_poses(T_w_b)
        s0 = s1 = None
        if self.scn.camera.motion_blur:
            half = 0.5 * self.shutter_s
            Ta, Tb = self.body_pose(motion, i, -half), self.body_pose(motion, i, half)
            s0 = (Ta @ self.rig.T_b_c0, Tb @ self.rig.T_b_c0)
            s1 = (Ta @ self.rig.T_b_c1, Tb @ self.rig.T_b_c1)
        if self.scn.camera.right_view == "warp":
            # the right view re-projects the left one; only its holes are ray-cast
            left, scene = self.renderers[0].render_source(T0, t_s, seed=2 * seq, shutter=s0)
            right, _ = self.renderers[1].render_warped(
                T1, t_s, left, scene, self.renderers[0].rays, T0, seed=2 * seq + 1, shutter=s1
            )
        else:
            left = self.renderers[0].render(T0, t_s, seed=2 * seq, shutter=s0)
            right = self.renderers[1].render(T1, t_s, seed=2 * seq + 1, shutter=s1)
        if boxes:
            b, cls, inst = frame_boxes(
                self.world, self.rig.left, T0, left.depth_m, left.label,
                self.scn.truth.min_box_px,
            )
        else:
            b, cls, inst = np.zeros((0, 4)), np.zeros(0, np.int64), np.zeros(0, np.int64)
        return StereoResult(seq, t_s, left, right, b, cls, inst, T0, T1)

    def warm_up(self) -> None:
        """Load the rendering kernels (compiling them on a cold cache) and the truth index."""
        self.world.perception_cloud(np.zeros(3), 0.1)
        if self.renderers is not None:
            self.renderers[0].warm_up(warp=self.scn.camera.right_view == "warp")

    # -- truth -----------------------------------------------------------------------------
    def perfect_cloud(self, p_ned: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World surface samples within ``truth.perception_range_m`` of ``p_ned``."""
        return self.world.perception_cloud(p_ned, self.scn.truth.perception_range_m)

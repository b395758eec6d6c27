"""SimulatorNode: in ``usm-autonomy run`` the simulator is the vehicle.

The node owns a ``SimEngine`` (the pure core). On the vehicle clock (a ``SimClock`` when the
daemon runs simulated) it applies the latest ``control/command`` to the kinematic USM, produces
the IMU and pressure samples one camera period at a time, and publishes each sample when it
falls due (``clock.sleep_until``): ``sensors/imu``, ``sensors/depth``, ``vehicle/joints``, the
ground truth on ``sim/truth/...`` and, in the named oracle-localisation mode, odometry of the
base link with ``source = "oracle"``. Every 6th sample triggers the stereo pair, rendered on the
worker pool (Numba, nogil) so the event loop never blocks; ``node.lockstep`` decides whether a
slow frame delays the next trigger (no frame lost) or is dropped. Optionally the samples are
also written as STIM300 datagrams to a pty (``VirtualStim300``) for the serial driver.
"""

from __future__ import annotations

import asyncio
import contextlib
from pathlib import Path

import numpy as np

from usm_autonomy.config.loader import Config, ConfigError, load_file
from usm_autonomy.config.schema import SensorsFile, VehicleFile
from usm_autonomy.core.clock import NS_PER_S
from usm_autonomy.core.messages import (
    DepthSample,
    HealthLevel,
    ImuSample,
    JointState,
    Odometry,
    StereoFrame,
)
from usm_autonomy.core.node import Node, NodeContext
from usm_autonomy.core.topics import CMD_VELOCITY, DEPTH, IMU, JOINTS, ODOMETRY, STEREO
from usm_autonomy.sim.engine import SensorStep, SimEngine, StereoResult, quat_wxyz
from usm_autonomy.sim.scenarios import ScenarioFile, scenario_path
from usm_autonomy.sim.topics import (
    TRUTH_CLOUD,
    TRUTH_FRAME,
    TRUTH_LINKS,
    TRUTH_PIPES,
    TRUTH_STATE,
    FrameTruth,
    LinkPoses,
    PerfectCloud,
    PipeTruth,
    TruthState,
)
from usm_autonomy.sim.virtual_stim300 import VirtualStim300

__all__ = ["SimulatorNode", "sim_nodes"]


class SimulatorNode(Node):
    """See the module docstring."""

    name = "sim"
    boot_step = "hardware"

    def __init__(
        self,
        ctx: NodeContext,
        scn: ScenarioFile,
        path: Path | None = None,
        sensors: SensorsFile | None = None,
        vehicle: VehicleFile | None = None,
        oracle: bool = False,
    ) -> None:
        super().__init__(ctx)
        self.scn = scn
        self.path = path
        self._sensors = sensors
        self._vehicle = vehicle
        self.oracle = oracle
        self.engine: SimEngine | None = None
        self.pty: VirtualStim300 | None = None
        self._inflight: asyncio.Task[None] | None = None
        self._warm: asyncio.Future[None] | None = None
        self.frames_skipped_warmup = 0
        self.frames_published = 0
        self.frames_dropped = 0
        self.samples_published = 0
        self._t0_ns = 0

    def _build(self) -> SimEngine:
        eng = SimEngine(
            self.scn, self.path, sensors=self._sensors, vehicle=self._vehicle,
            render=self.scn.node.render,
        )
        eng.world.perception_cloud(np.zeros(3), 0.1)  # builds the KD-tree off the loop
        return eng

    async def configure(self) -> None:
        self.engine = await self.ctx.workers.run(self._build)
        # kernels load (or, on a cold cache, compile) in the background: frames start after
        self._warm = asyncio.ensure_future(self.ctx.workers.run(self.engine.warm_up))
        link = self.scn.node.stim300_link
        if link:
            self.pty = VirtualStim300(Path(link))
            self.pty.open()
            self.log.info("virtual STIM300 on %s (link %s)", self.pty.path, link)

    def _ns(self, t_s: float) -> int:
        return self._t0_ns + int(round(t_s * NS_PER_S))

    async def run(self) -> None:
        eng = self.engine
        if eng is None:
            raise RuntimeError("SimulatorNode.run before configure")
        bus, clock = self.ctx.bus, self.ctx.clock
        self._t0_ns = clock.now_ns() - int(round(eng.t_s * NS_PER_S))
        pipes = eng.world.pipes
        bus.publish(
            TRUTH_PIPES,
            PipeTruth(
                clock.now_ns(),
                tuple(p.name for p in pipes),
                tuple(p.dense_ned for p in pipes),
                np.array([p.radius_m for p in pipes]),
                tuple(tuple(p.hidden_m) for p in pipes),
            ),
        )
        cmd_sub = bus.subscribe(CMD_VELOCITY)
        cloud_period = 1.0 / self.scn.truth.cloud_rate_hz
        next_cloud = eng.t_s
        try:
            while True:
                cmd = cmd_sub.poll()
                if cmd is not None:
                    eng.command(cmd.twist_b, cmd.joint_rates_rad_s, (cmd.t_ns - self._t0_ns) / 1e9)
                step = eng.step(eng.trigger_ratio)
                triggers = dict((i, seq) for seq, i in step.triggers)
                for i in range(step.imu.t_s.shape[0]):
                    t_s = float(step.imu.t_s[i])
                    await clock.sleep_until(self._ns(t_s))
                    self._publish_sample(step, i)
                    if i in triggers:
                        await self._trigger(step, i, triggers[i])
                    if t_s >= next_cloud:
                        next_cloud += cloud_period
                        self._publish_cloud(step, i)
        finally:
            if self._inflight is not None and not self._inflight.done():
                self._inflight.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await self._inflight

    def _publish_sample(self, step: SensorStep, i: int) -> None:
        eng = self.engine
        assert eng is not None
        bus = self.ctx.bus
        t_s = float(step.imu.t_s[i])
        t_ns = self._ns(t_s)
        k = int(step.counters[i])
        if self.scn.node.publish_imu:
            bus.publish(
                IMU,
                ImuSample(t_ns, step.imu.omega_rad_s[i].copy(), step.imu.accel_m_s2[i].copy(),
                          counter=k % 256, temperature_c=25.0, status=0),
            )
            bus.publish(DEPTH, DepthSample(t_ns, float(step.depth_m[i]), float(step.voltage_v[i])))
        if self.pty is not None:
            self.pty.write(step, i, i + 1)
        mo = step.motion
        bus.publish(
            TRUTH_STATE,
            TruthState(t_ns, mo.p_w[i].copy(), quat_wxyz(mo.R_wb[i]), mo.v_w[i].copy(),
                       mo.omega_b[i].copy(), step.imu.gyro_bias[i].copy(),
                       step.imu.accel_bias[i].copy(), float(step.depth_true_m[i])),
        )
        plat = eng.platform
        if plat.kind == "usm":
            bus.publish(JOINTS, JointState(t_ns, plat.joint_angles(t_s).copy()))
        if self.oracle:
            T = plat.base_pose(t_s)
            bus.publish(
                ODOMETRY,
                Odometry(t_ns, "ned", T[:3, 3].copy(), quat_wxyz(T[:3, :3]),
                         plat.base_velocity(t_s).copy(),
                         gyro_bias_rad_s=step.imu.gyro_bias[i].copy(),
                         accel_bias_m_s2=step.imu.accel_bias[i].copy(), source="oracle"),
            )
        self.samples_published += 1

    def _publish_cloud(self, step: SensorStep, i: int) -> None:
        eng = self.engine
        assert eng is not None
        p = step.motion.p_w[i]
        pts, cls = eng.perfect_cloud(p)
        self.ctx.bus.publish(
            TRUTH_CLOUD,
            PerfectCloud(self._ns(float(step.imu.t_s[i])), p.copy(),
                         self.scn.truth.perception_range_m, pts, cls),
        )

    async def _trigger(self, step: SensorStep, i: int, seq: int) -> None:
        eng = self.engine
        assert eng is not None
        t_s = float(step.imu.t_s[i])
        t_ns = self._ns(t_s)
        plat = eng.platform
        T_w_b = eng.body_pose(step.motion, i)
        T0, T1 = eng.camera_poses(T_w_b)
        self.ctx.bus.publish(
            TRUTH_LINKS,
            LinkPoses(t_ns, plat.link_frames(t_s).copy(), plat.base_pose(t_s).copy(), T0, T1,
                      plat.joint_angles(t_s).copy()),
        )
        if eng.renderers is None:
            return
        if self._warm is not None and not self._warm.done():
            self.frames_skipped_warmup += 1
            return
        if self._inflight is not None and not self._inflight.done():
            if self.scn.node.lockstep:
                await self._inflight
            else:
                self.frames_dropped += 1
                return
        self._inflight = asyncio.get_running_loop().create_task(
            self._render(seq, t_ns, step, i), name=f"sim-render-{seq}"
        )

    async def _render(self, seq: int, t_ns: int, step: SensorStep, i: int) -> None:
        eng = self.engine
        assert eng is not None
        try:
            res: StereoResult = await self.ctx.workers.run(
                eng.render_stereo, seq, float(step.imu.t_s[i]), step.motion, i
            )
        except Exception as exc:  # a failed frame is reported, the vehicle keeps running
            self.frames_dropped += 1
            self.report(HealthLevel.DEGRADED, f"frame {seq} failed: {exc}")
            return
        bus = self.ctx.bus
        bus.publish(STEREO, StereoFrame(t_ns, seq, res.left.image, res.right.image))
        bus.publish(
            TRUTH_FRAME,
            FrameTruth(t_ns, seq, res.left.depth_m, res.left.label, res.boxes_px, res.class_ids,
                       res.instance_ids, res.T_w_c0),
        )
        self.frames_published += 1

    async def wait_ready(self) -> None:
        """Ready once the engine is built (configure); frames follow the kernel warm-up."""

    async def frames_ready(self) -> None:
        """Return once the rendering kernels are loaded (triggers before that are skipped)."""
        if self._warm is not None:
            await self._warm

    async def stop(self) -> None:
        if self._warm is not None and not self._warm.done():
            with contextlib.suppress(Exception):
                await self._warm
        if self.pty is not None:
            self.pty.close()
            self.pty = None


def sim_nodes(cfg: Config, ctx: NodeContext) -> list[Node]:
    """Daemon factory: the simulator when ``daemon.source = "sim"`` (none otherwise).

    The scenario is ``mission.scenario``, looked up next to the daemon file first
    (``<config dir>/scenarios/<name>.toml``), then in the source tree's ``configs/scenarios``.
    The daemon's vehicle and sensors files take precedence over the scenario's references.
    """
    if cfg.daemon.daemon.source != "sim":
        return []
    name = cfg.mission.scenario
    local = cfg.path.parent / "scenarios" / f"{name}.toml"
    path = local if local.exists() else scenario_path(name)
    if not path.exists():
        raise ConfigError([f"{cfg.path}: mission.scenario {name!r}: no file {path}"])
    scn = load_file(path, ScenarioFile)
    mode = scn.node.oracle
    oracle = mode == "on" or (mode == "auto" and cfg.mission.localisation == "oracle")
    return [SimulatorNode(ctx, scn, path, cfg.sensors, cfg.vehicle, oracle=oracle)]

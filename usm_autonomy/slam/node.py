"""SlamNode: stereo frames and IMU samples in, odometry and SLAM state out.

A thin shell around :class:`~usm_autonomy.slam.odometry.StereoOdometry`: IMU samples are
buffered on the event loop and handed to the core just before each frame, the frame itself is
tracked in a worker thread (the Numba kernels release the GIL), and the node publishes
``slam/odometry`` for every tracked frame and ``slam/state`` on every status change. Nothing
raises out of the node: a failing frame is reported as degraded health and a ``lost`` state.
"""

from __future__ import annotations

import asyncio

import numpy as np

from usm_autonomy.core.messages import (
    HealthLevel,
    ImuSample,
    SlamState,
    SlamStatus,
    StereoFrame,
)
from usm_autonomy.core.node import Node, NodeContext
from usm_autonomy.core.topics import IMU, ODOMETRY, SLAM_STATE, STEREO
from usm_autonomy.slam.frontend import StereoRectifier
from usm_autonomy.slam.odometry import FrameResult, OdometryConfig, StereoCamera, StereoOdometry

__all__ = ["SlamNode"]


class SlamNode(Node):
    """Runs the odometry on ``sensors/stereo`` (+ ``sensors/imu``) and publishes the results."""

    name = "slam"
    boot_step = "slam"

    def __init__(
        self,
        ctx: NodeContext,
        cam: StereoCamera,
        cfg: OdometryConfig | None = None,
        rectifier: StereoRectifier | None = None,
        frame_id: str = "map",
    ) -> None:
        super().__init__(ctx)
        self.odo = StereoOdometry(cam, cfg, frame_id)
        self.rectifier = rectifier
        self._frames = ctx.bus.subscribe(STEREO)
        self._imu_sub = ctx.bus.subscribe(IMU)
        self._imu_buf: list[ImuSample] = []
        self._tracking = asyncio.Event()
        self._last_status: SlamStatus | None = None
        self.frames = 0
        self.errors = 0

    async def wait_ready(self) -> None:
        """Return once the odometry is tracking."""
        await self._tracking.wait()

    async def run(self) -> None:
        imu_task = asyncio.get_running_loop().create_task(self._collect_imu())
        try:
            async for frame in self._frames:
                await self.handle(frame)
        finally:
            imu_task.cancel()

    async def _collect_imu(self) -> None:
        async for s in self._imu_sub:
            self._imu_buf.append(s)

    def _process(self, frame: StereoFrame) -> FrameResult:
        left, right = frame.left, frame.right
        if left.ndim == 3:
            left = left.mean(axis=2).astype(np.uint8)
        if right is not None and right.ndim == 3:
            right = right.mean(axis=2).astype(np.uint8)
        if self.rectifier is not None and right is not None:
            left, right = self.rectifier.rectify(left, right)
        return self.odo.process(frame.t_ns, left, right)

    async def handle(self, frame: StereoFrame) -> FrameResult | None:
        """Track one frame and publish; returns the core's result (None on an internal error)."""
        self._imu_buf.extend(self._imu_sub.drain())
        for s in self._imu_buf:
            self.odo.add_imu(s.t_ns, s.omega_rad_s, s.accel_m_s2)
        self._imu_buf.clear()
        self.frames += 1
        try:
            res = await self.ctx.workers.run(self._process, frame)
        except Exception as exc:  # the node must survive any bad frame
            self.errors += 1
            self.report(HealthLevel.DEGRADED, f"frame {frame.seq} failed: {exc}")
            self.ctx.bus.publish(SLAM_STATE, SlamState(frame.t_ns, SlamStatus.LOST, str(exc)))
            self.odo.frontend.reset()
            self.odo.status = SlamStatus.LOST
            self._last_status = SlamStatus.LOST
            return None
        if res.status is not self._last_status:
            self.ctx.bus.publish(SLAM_STATE, self.odo.slam_state(frame.t_ns))
            self._last_status = res.status
        if res.status is SlamStatus.TRACKING:
            self._tracking.set()
        if res.status in (SlamStatus.TRACKING, SlamStatus.INITIALISING):
            self.ctx.bus.publish(ODOMETRY, self.odo.odometry(frame.t_ns))
        return res

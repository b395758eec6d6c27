"""SlamNode: stereo frames, IMU and depth samples in, odometry and SLAM state out.

A thin shell around :class:`~usm_autonomy.slam.odometry.StereoOdometry`: IMU and
pressure-depth samples are buffered on the event loop and handed to the core just before each
frame, the frame itself is tracked in a worker thread (the Numba kernels release the GIL), and
the node publishes ``slam/odometry`` for every tracked frame and ``slam/state`` on every status
change. Every new keyframe is published on ``slam/keyframe`` (left-camera pose, observed map
point ids and the colour left image, rectified like the tracked one, for perception) and its map
points with their current positions on ``slam/map_points``: what the semantic map of section
16.2 votes on. Nothing raises out of the node: a failing frame is reported as degraded health
and a ``lost`` state.

With a :class:`~usm_autonomy.slam.loop.closer.LoopCloser` every keyframe also goes to loop
closing (its own thread); the published pose is then the odometry pose in the loop-corrected
map frame, and the closer's loops, relocalisations, new maps and merges become ``slam`` events.
"""

from __future__ import annotations

import asyncio
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from usm_autonomy.core.geometry import quat_to_rot, rot_to_quat
from usm_autonomy.core.messages import (
    DepthSample,
    Event,
    HealthLevel,
    ImuSample,
    SlamState,
    SlamStatus,
    StereoFrame,
)
from usm_autonomy.core.node import Node, NodeContext
from usm_autonomy.core.topics import (
    DEPTH,
    EVENTS,
    IMU,
    KEYFRAME,
    MAP_POINTS,
    ODOMETRY,
    SLAM_STATE,
    STEREO,
)
from usm_autonomy.slam.frontend import StereoRectifier
from usm_autonomy.slam.odometry import FrameResult, OdometryConfig, StereoCamera, StereoOdometry

if TYPE_CHECKING:
    from usm_autonomy.slam.loop.closer import LoopCloser

__all__ = ["SlamNode", "slam_nodes"]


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
        loop: LoopCloser | None = None,
    ) -> None:
        super().__init__(ctx)
        self.odo = StereoOdometry(cam, cfg, frame_id)
        self.loop = loop
        self._loop_events_seen = 0
        self.rectifier = rectifier
        self._frames = ctx.bus.subscribe(STEREO)
        self._imu_sub = ctx.bus.subscribe(IMU)
        self._imu_buf: list[ImuSample] = []
        self._depth_sub = ctx.bus.subscribe(DEPTH)
        self._depth_buf: list[DepthSample] = []
        self._tracking = asyncio.Event()
        self._last_status: SlamStatus | None = None
        self.frames = 0
        self.errors = 0

    async def wait_ready(self) -> None:
        """Return once the odometry is tracking."""
        await self._tracking.wait()

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        tasks = [loop.create_task(self._collect_imu()), loop.create_task(self._collect_depth())]
        try:
            async for frame in self._frames:
                await self.handle(frame)
        finally:
            for t in tasks:
                t.cancel()

    async def _collect_imu(self) -> None:
        async for s in self._imu_sub:
            self._imu_buf.append(s)

    async def _collect_depth(self) -> None:
        async for d in self._depth_sub:
            self._depth_buf.append(d)

    def _process(self, frame: StereoFrame) -> FrameResult:
        left, right = frame.left, frame.right
        if left.ndim == 3:
            left = left.mean(axis=2).astype(np.uint8)
        if right is not None and right.ndim == 3:
            right = right.mean(axis=2).astype(np.uint8)
        if self.rectifier is not None and right is not None:
            left, right = self.rectifier.rectify(left, right)
        res = self.odo.process(frame.t_ns, left, right)
        if self.loop is not None and res.is_keyframe and self.odo.keyframes:
            from usm_autonomy.slam.loop.closer import KeyframeInput  # only with loop closing

            kf = self.odo.keyframes[-1]
            self.loop.add_keyframe(KeyframeInput(
                kf.kf_id, frame.t_ns, kf.T_map_cam.copy(), left, right, kf.point_ids.copy(),
                new_segment=res.status is SlamStatus.INITIALISING,
            ))
        return res

    def _publish_loop_events(self) -> None:
        loop = self.loop
        if loop is None:
            return
        for ev in loop.events[self._loop_events_seen:]:
            reason = (f"keyframe {ev.kf_id} ~ {ev.match_id}, {ev.n_inliers} inliers, "
                      f"correction {ev.correction_m:.3f} m in {ev.duration_s:.2f} s, "
                      f"map {ev.map_id}")
            self.log.info("loop closer: %s (%s)", ev.kind, reason)
            self.ctx.bus.publish(EVENTS, Event(ev.t_ns, "slam", ev.kind, reason))
        self._loop_events_seen = len(loop.events)
        if loop.error is not None:
            self.report(HealthLevel.DEGRADED, f"loop closing failed: {loop.error}")

    def _corrected(self, odom: Any) -> Any:
        """The odometry message moved into the loop-corrected map frame (unchanged until a loop
        or merge has corrected the map: bit-identical to the odometry, hence replayable)."""
        M = self._map_from_odom()
        if M is None:
            return odom
        R = M[:3, :3] @ quat_to_rot(np.asarray(odom.q_wb))
        return replace(odom, p_m=M[:3, :3] @ odom.p_m + M[:3, 3], q_wb=rot_to_quat(R),
                       v_m_s=M[:3, :3] @ odom.v_m_s)

    async def handle(self, frame: StereoFrame) -> FrameResult | None:
        """Track one frame and publish; returns the core's result (None on an internal error)."""
        self._imu_buf.extend(self._imu_sub.drain())
        for s in self._imu_buf:
            self.odo.add_imu(s.t_ns, s.omega_rad_s, s.accel_m_s2)
        self._imu_buf.clear()
        self._depth_buf.extend(self._depth_sub.drain())
        for d in self._depth_buf:
            self.odo.add_depth(d.t_ns, d.depth_m)
        self._depth_buf.clear()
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
            self.ctx.bus.publish(ODOMETRY, self._corrected(self.odo.odometry(frame.t_ns)))
            if res.is_keyframe and self.odo.keyframes:
                self._publish_keyframe(frame)
        self._publish_loop_events()
        return res

    def _map_from_odom(self) -> np.ndarray | None:
        """The loop closer's correction of the odometry map frame (None until it has one)."""
        if self.loop is None or not any(e.kind in ("loop", "merge") for e in self.loop.events):
            return None
        return np.asarray(self.loop.map_from_odom()[0], np.float64)

    def _publish_keyframe(self, frame: StereoFrame) -> None:
        """The newest keyframe (with the frame's colour left image) and its map points."""
        kf = self.odo.keyframes[-1]
        pts = self.odo.map_points(frame.t_ns, kf.point_ids)
        T = kf.T_map_cam
        M = self._map_from_odom()
        if M is not None:
            T = M @ T
            pts = replace(pts, p_m=pts.p_m @ M[:3, :3].T + M[:3, 3])
        image = frame.left
        if self.rectifier is not None and not self.rectifier.identity:
            import cv2

            image = np.asarray(cv2.remap(image, *self.rectifier.map0, cv2.INTER_LINEAR), np.uint8)
        self.ctx.bus.publish(KEYFRAME, replace(kf, T_map_cam=T, image=image))
        self.ctx.bus.publish(MAP_POINTS, pts)

    async def stop(self) -> None:
        if self.loop is not None:
            await asyncio.to_thread(self.loop.close)
        await super().stop()


def slam_nodes(cfg: Any, ctx: NodeContext) -> list[Node]:
    """Daemon factory: the SLAM node (with loop closing) whenever it is the pose source
    (``mission.localisation = "slam"``, hardware, or a replay that re-runs it)."""
    if cfg.mission.localisation != "slam" and cfg.daemon.daemon.source == "sim":
        return []
    from usm_autonomy.slam.loop.closer import LoopCloser
    from usm_autonomy.slam.loop.vocabulary import load_default_vocabulary

    c = cfg.sensors.camera
    cam = StereoCamera(c.fx_px, c.fy_px, c.cx_px, c.cy_px, c.baseline_m, c.width_px, c.height_px)
    return [SlamNode(ctx, cam, loop=LoopCloser(cam, load_default_vocabulary()))]

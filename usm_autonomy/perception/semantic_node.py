"""SemanticMapNode: SLAM map points labelled by keyframe detections (section 16.2).

Subscribes ``slam/keyframe`` (left-camera pose in the map frame, observed map-point ids),
``slam/map_points`` (their positions, moved by bundle adjustment) and
``perception/detections``; a keyframe's detections are the ones with its time stamp (the
keyframe-source :class:`~usm_autonomy.perception.node.PerceptionNode` runs the detector on the
keyframe image). The core is :class:`~usm_autonomy.perception.keyframe_voting.KeyframeVoter`:
each keyframe, once its detections are in, is stored in its semantic map and votes once for the
points it observes; points that appear later are voted retroactively by the stored keyframes
they project into. After every keyframe the node publishes the labelled cloud on
``perception/semantic_map`` and, from the pipe-labelled points the recent keyframes observe,
the RANSAC pipe axis ahead of the vehicle on ``perception/pipe_axis`` (polyline with standard
errors, direction and its uncertainty) for the inspection planner. When SLAM starts a new map
(``slam/state`` initialising after a lost track), the semantic map starts anew too: the new
map's frame is not the old one's.

The pipe observer (``inspection/pipe_observer.py``) is the other producer of a semantic map:
it votes depth-image points of every n-th frame at the frame pose (the simulator's, or the
oracle's), and serves the missions that fly without SLAM.
"""

from __future__ import annotations

import asyncio
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from usm_autonomy.core.bus import Latest, Topic
from usm_autonomy.core.messages import (
    Detections,
    FloatArray,
    HealthLevel,
    Keyframe,
    MapPoints,
    SlamStatus,
)
from usm_autonomy.core.node import Node, NodeContext
from usm_autonomy.core.topics import DETECTIONS, KEYFRAME, MAP_POINTS, SLAM_STATE
from usm_autonomy.perception.detector import DetectionSet
from usm_autonomy.perception.keyframe_voting import KeyframeVoter

__all__ = ["PipeAxisEstimate", "SEMANTIC_CLOUD", "PIPE_AXIS", "SemanticMapNode",
           "semantic_nodes"]

@dataclass(frozen=True, slots=True)
class PipeAxisEstimate:
    """The pipe axis fitted to pipe-labelled map points (``semantic_map.PipeAxis``)."""

    t_ns: int
    frame_id: str
    polyline_m: FloatArray  # (K, 3) axis vertices
    sigma_m: FloatArray  # (K,) their standard errors
    direction: FloatArray  # (3,) unit
    direction_sigma_rad: float
    n_points: int
    n_inliers: int
    rmse_m: float


SEMANTIC_CLOUD: Topic[MapPoints] = Topic("perception/semantic_map", MapPoints, Latest())
PIPE_AXIS: Topic[PipeAxisEstimate] = Topic("perception/pipe_axis", PipeAxisEstimate, Latest())


class SemanticMapNode(Node):
    """Keyframes + detections + map points -> labelled cloud and pipe axis (module doc)."""

    name = "semantic_map"
    boot_step = "ready"

    def __init__(self, ctx: NodeContext, K: npt.ArrayLike, hw: tuple[int, int],
                 frame_id: str = "map", **voter: Any) -> None:
        super().__init__(ctx)
        self._voter_args = (K, hw, voter)
        self.voter = KeyframeVoter(K, hw, **voter)
        self.frame_id = frame_id
        self._state_sub = ctx.bus.subscribe(SLAM_STATE)
        self._lock = asyncio.Lock()
        self.maps = 1
        self._kf_sub = ctx.bus.subscribe(KEYFRAME)
        self._pts_sub = ctx.bus.subscribe(MAP_POINTS)
        self._det_sub = ctx.bus.subscribe(DETECTIONS)
        self._waiting: OrderedDict[int, Keyframe] = OrderedDict()  # by stamp, no boxes yet
        self._dets: OrderedDict[int, Detections] = OrderedDict()  # recent boxes by stamp
        self.keyframes = 0
        self.axes = 0

    def _match(self) -> list[tuple[Keyframe, Detections]]:
        ready = [t for t in self._waiting if t in self._dets]
        out = [(self._waiting.pop(t), self._dets.pop(t)) for t in ready]
        while len(self._waiting) > 32:  # keyframes whose detections never came
            self._waiting.popitem(last=False)
        while len(self._dets) > 64:  # detections of frames that are not keyframes
            self._dets.popitem(last=False)
        return out

    async def _collect_states(self) -> None:
        async for st in self._state_sub:
            if st.status is SlamStatus.INITIALISING and self.voter.n_keyframes:
                # SLAM started a new map in a new frame: so does the semantic map
                async with self._lock:
                    K, hw, kw = self._voter_args
                    self.voter = KeyframeVoter(K, hw, **kw)
                    self.maps += 1
                    for t in [t for t in self._waiting if t < st.t_ns]:
                        del self._waiting[t]
                self.log.info("SLAM started a new map: semantic map %d", self.maps)

    async def _collect_points(self) -> None:
        async for msg in self._pts_sub:
            async with self._lock:  # the voter is changed in a worker thread, one job at a time
                await self.ctx.workers.run(self.voter.add_points, msg.ids, msg.p_m)

    async def _collect_detections(self) -> None:
        async for msg in self._det_sub:
            self._dets[msg.t_ns] = msg
            if msg.t_ns in self._waiting:
                await self._process()

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        tasks = [loop.create_task(self._collect_points()),
                 loop.create_task(self._collect_detections()),
                 loop.create_task(self._collect_states())]
        try:
            async for kf in self._kf_sub:
                self._waiting[kf.t_ns] = kf
                await self._process()
        finally:
            for t in tasks:
                t.cancel()

    def _keyframe_step(self, kf: Keyframe, det: Detections
                       ) -> tuple[MapPoints, PipeAxisEstimate | None]:
        """Vote one keyframe, then the labelled cloud and the axis (worker thread)."""
        v = self.voter
        hw = None if kf.image is None else (int(kf.image.shape[0]), int(kf.image.shape[1]))
        v.add_keyframe(kf.kf_id, kf.T_map_cam, kf.point_ids, DetectionSet.from_message(det), hw)
        cloud = v.map.to_message(kf.t_ns, self.frame_id)
        fit = v.fit_axis()
        if fit is None:
            return cloud, None
        ax, n = fit
        return cloud, PipeAxisEstimate(kf.t_ns, self.frame_id, ax.polyline_m, ax.sigma_m,
                                       ax.direction, ax.direction_sigma_rad, n,
                                       int(ax.inliers.sum()), ax.rmse_m)

    async def _process(self) -> None:
        for kf, det in self._match():
            try:
                async with self._lock:
                    cloud, axis = await self.ctx.workers.run(self._keyframe_step, kf, det)
            except Exception as exc:  # a bad keyframe must not stop the map
                self.report(HealthLevel.DEGRADED, f"keyframe {kf.kf_id}: {exc}")
                continue
            self.keyframes += 1
            self.ctx.bus.publish(SEMANTIC_CLOUD, cloud)
            if axis is not None:
                self.axes += 1
                self.ctx.bus.publish(PIPE_AXIS, axis)


def semantic_nodes(cfg: Any, ctx: NodeContext) -> list[Node]:
    """Daemon factory: for a pipe-inspection mission with SLAM running
    (``mission.localisation = "slam"``, hardware, or a replay), the shipped detector on keyframe
    images and the semantic map of the SLAM map points."""
    if cfg.mission.kind != "pipe_inspection":
        return []
    if cfg.mission.localisation != "slam" and cfg.daemon.daemon.source == "sim":
        return []
    from usm_autonomy.perception.node import PerceptionNode
    from usm_autonomy.perception.onnx_detector import OnnxDetector

    c = cfg.sensors.camera
    K = np.array([[c.fx_px, 0.0, c.cx_px], [0.0, c.fy_px, c.cy_px], [0.0, 0.0, 1.0]])
    rgb = cfg.daemon.daemon.source == "sim"  # the simulator's frames are RGB
    return [PerceptionNode(ctx, OnnxDetector(), source="keyframe", rgb_input=rgb,
                           name="perception_keyframes"),
            SemanticMapNode(ctx, K, (c.height_px, c.width_px))]

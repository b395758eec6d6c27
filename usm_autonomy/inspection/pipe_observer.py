"""Pipe observations in NED from perception, and the semantic map on the bus (section 16.2).

Pure core: :func:`backproject` (depth pixels to NED points through the pinhole model),
:func:`in_view` (points inside the camera's image and range), :class:`LabelledCloud` (voxel
accumulation of labelled points) and :class:`FrameVoter` (depth points of a frame voted by its
boxes in a ``perception.semantic_map.SemanticMap``).

Shell: :class:`PipeObserverNode` publishes ``inspection/pipe_points`` and
``inspection/semantic_map`` from one of three named sources (logged at start):

* ``truth_cloud`` (perfect perception, no rendering needed): the simulator's labelled surface
  samples (``sim/truth/cloud``) that lie inside the left camera's view (``sim/truth/links``)
  and range. Buried or covered pipe has no samples, so a hidden section stays hidden.
* ``truth_frame`` (perfect perception on rendered frames): the simulator's per-frame boxes and
  depth image (``sim/truth/frame``) vote in the semantic map; its pipe-labelled points are the
  observations.
* ``detector``: the detector's boxes (``perception/detections``, matched to the frame by
  sequence number) with the simulator's depth image as the depth source, voted the same way.

Frames are the camera pose of the frame (the oracle pose in simulation).
"""

from __future__ import annotations

import asyncio

import numpy as np
import numpy.typing as npt

from usm_autonomy.core.messages import Detections, MapPoints
from usm_autonomy.core.node import Node, NodeContext
from usm_autonomy.core.topics import DETECTIONS
from usm_autonomy.inspection.pipe_follow import voxel_keys
from usm_autonomy.inspection.topics import PIPE_POINTS, SEMANTIC_MAP, PipePoints
from usm_autonomy.perception.detector import PIPE_CLASSES, DetectionSet
from usm_autonomy.perception.semantic_map import SemanticMap

__all__ = ["backproject", "in_view", "LabelledCloud", "FrameVoter",
           "PipeObserverNode"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]



def backproject(depth_m: npt.ArrayLike, T_w_cam: FloatArray, K: FloatArray, stride: int = 8,
                max_range_m: float = 10.0, mask: npt.ArrayLike | None = None
                ) -> tuple[FloatArray, IntArray]:
    """World points (N, 3) of every ``stride``-th pixel with a finite z-depth <= range (and
    inside ``mask`` when given), with their flat pixel indices (N,).

    Inverse pinhole: ``p_c = z [(u - cx) / fx, (v - cy) / fy, 1]``, ``p_w = R p_c + t``.
    """
    z_img = np.asarray(depth_m, np.float64)
    if z_img.ndim != 2:
        raise ValueError(f"depth image must be (H, W), got shape {z_img.shape}")
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    h, w = z_img.shape
    v, u = np.mgrid[0:h:stride, 0:w:stride]
    u, v = u.ravel(), v.ravel()
    z = z_img[v, u]
    ok = np.isfinite(z) & (z > 0) & (z <= max_range_m)
    if mask is not None:
        ok &= np.asarray(mask, bool)[v, u]
    u, v, z = u[ok], v[ok], z[ok]
    p_c = np.column_stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z])
    p_w = p_c @ T_w_cam[:3, :3].T + T_w_cam[:3, 3]
    return p_w, (v * w + u).astype(np.int64)


def in_view(p_ned: FloatArray, T_w_cam: FloatArray, K: FloatArray, hw: tuple[int, int],
            max_range_m: float) -> npt.NDArray[np.bool_]:
    """Points that project inside the image (``hw`` = height, width) within ``max_range_m``."""
    p = np.asarray(p_ned, np.float64).reshape(-1, 3)
    p_c = (p - T_w_cam[:3, 3]) @ T_w_cam[:3, :3]
    z = p_c[:, 2]
    zs = np.where(z > 1e-6, z, 1e-6)
    u = K[0, 0] * p_c[:, 0] / zs + K[0, 2]
    v = K[1, 1] * p_c[:, 1] / zs + K[1, 2]
    rng = np.linalg.norm(p_c, axis=1)
    seen: npt.NDArray[np.bool_] = (
        (z > 1e-6) & (rng <= max_range_m) & (u >= 0) & (u < hw[1]) & (v >= 0) & (v < hw[0])
    )
    return seen


class LabelledCloud:
    """Labelled points accumulated on a voxel grid (first label of a voxel kept)."""

    def __init__(self, voxel_m: float = 0.2) -> None:
        if voxel_m <= 0:
            raise ValueError(f"voxel_m must be > 0, got {voxel_m}")
        self.voxel_m = voxel_m
        self._keys = np.zeros(0, np.int64)
        self._p: list[FloatArray] = []
        self._c: list[IntArray] = []
        self._k: list[IntArray] = []

    def __len__(self) -> int:
        return int(len(self._keys))

    def add(self, p_ned: FloatArray, labels: IntArray) -> npt.NDArray[np.bool_]:
        """Add points; returns the mask of the ones that were new."""
        keys = voxel_keys(p_ned, self.voxel_m)
        uniq, first = np.unique(keys, return_index=True)
        pos = np.searchsorted(self._keys, uniq)
        seen = (pos < len(self._keys)) & (self._keys[np.minimum(pos, len(self._keys) - 1)]
                                          == uniq) if len(self._keys) else np.zeros(len(uniq),
                                                                                    bool)
        idx = first[~seen]
        self._p.append(np.asarray(p_ned, np.float64)[idx])
        self._c.append(np.asarray(labels, np.int64)[idx])
        self._k.append(keys[idx])
        self._keys = np.union1d(self._keys, uniq[~seen])
        new = np.zeros(len(keys), bool)
        new[idx] = True
        return new

    def arrays(self) -> tuple[IntArray, FloatArray, IntArray]:
        """``(ids, p_ned, labels)`` of all points."""
        if not self._p:
            return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0, np.int64)
        k, p, c = np.concatenate(self._k), np.vstack(self._p), np.concatenate(self._c)
        self._k, self._p, self._c = [k], [p], [c]
        return k, p, c


class FrameVoter:
    """Depth points of each processed frame voted by that frame's boxes (section 16.2).

    Every ``stride``-th pixel with depth is a map point (``stride = 0``: about 40 columns
    whatever the image size); map points are voxel cells (``voxel_m``), so the same surface
    seen again is the same point;
    the last ``keep_keyframes`` frames vote retroactively for points first seen later.
    """

    def __init__(self, stride: int = 0, max_range_m: float = 8.0, voxel_m: float = 0.2,
                 keep_keyframes: int = 6, min_certainty_percent: float = 60.0) -> None:
        if keep_keyframes < 1:
            raise ValueError(f"keep_keyframes must be >= 1, got {keep_keyframes}")
        self.stride = stride
        self.max_range_m = max_range_m
        self.voxel_m = voxel_m
        self.keep = keep_keyframes
        self.min_certainty = min_certainty_percent
        self.map = SemanticMap(max_range_m=max_range_m)
        self._order: list[int] = []
        self._known = np.zeros(0, np.int64)

    def add_frame(self, kf_id: int, depth_m: npt.ArrayLike, T_w_cam: FloatArray, K: FloatArray,
                  detections: DetectionSet) -> FloatArray:
        """Vote one frame; returns the pipe-labelled points among the ones it saw (N, 3)."""
        depth = np.asarray(depth_m)
        stride = self.stride if self.stride > 0 else max(1, round(depth.shape[1] / 40))
        p, _ = backproject(depth, T_w_cam, K, stride, self.max_range_m)
        if len(p) == 0:
            return np.zeros((0, 3))
        keys = voxel_keys(p, self.voxel_m)
        keys, first = np.unique(keys, return_index=True)
        centres = (np.floor(p[first] / self.voxel_m) + 0.5) * self.voxel_m
        known = np.isin(keys, self._known)
        self._known = np.union1d(self._known, keys)
        self.map.upsert_points(keys[~known], centres[~known])
        self.map.add_keyframe(kf_id, T_w_cam, K, depth.shape[:2], detections)
        self._order.append(int(kf_id))
        while len(self._order) > self.keep:
            self.map.keyframes.pop(self._order.pop(0), None)
        self.map.vote(kf_id, keys)
        if (~known).any():
            for k in self._order[:-1]:
                self.map.vote(k, keys[~known])
        ids, pts = self.map.labelled_points(PIPE_CLASSES, self.min_certainty)
        return pts[np.isin(ids, keys)]


def _K(cam: object, hw: tuple[int, int]) -> FloatArray:
    """Intrinsics of the sensors file's camera scaled to an image of size ``hw``."""
    s = hw[1] / cam.width_px  # type: ignore[attr-defined]
    return np.array([[cam.fx_px * s, 0.0, cam.cx_px * s],  # type: ignore[attr-defined]
                     [0.0, cam.fy_px * s, cam.cy_px * s],  # type: ignore[attr-defined]
                     [0.0, 0.0, 1.0]])


class PipeObserverNode(Node):
    """Publishes pipe points and the semantic map from the configured source (module doc)."""

    name = "pipe_observer"
    boot_step = "ready"

    def __init__(self, ctx: NodeContext, source: str, camera: object, range_m: float = 7.0,
                 every_n: int = 3, map_period_s: float = 2.0) -> None:
        super().__init__(ctx)
        if source not in ("truth_cloud", "truth_frame", "detector"):
            raise ValueError(f"unknown pipe-observer source {source!r}")
        self.source = source
        self.camera = camera
        self.range_m = range_m
        self.every_n = max(1, every_n)
        self.map_period_ns = int(map_period_s * 1e9)
        self.cloud = LabelledCloud()
        self.voter = FrameVoter(max_range_m=range_m + 1.0)
        self.observations = 0
        self.pipe_points = 0
        self._last_map_ns = -(1 << 62)

    def _publish(self, t_ns: int, p: FloatArray, origin: FloatArray, src: str) -> None:
        self.observations += 1
        self.pipe_points += len(p)
        self.ctx.bus.publish(PIPE_POINTS, PipePoints(t_ns, p, origin, src))

    def _publish_map(self, t_ns: int) -> None:
        if t_ns - self._last_map_ns < self.map_period_ns:
            return
        self._last_map_ns = t_ns
        if self.source == "truth_cloud":
            ids, p, lab = self.cloud.arrays()
            self.ctx.bus.publish(SEMANTIC_MAP, MapPoints(t_ns, "ned", ids, p, lab,
                                                         np.ones(len(ids))))
        else:
            self.ctx.bus.publish(SEMANTIC_MAP, self.voter.map.to_message(t_ns, "ned"))

    async def _run_cloud(self) -> None:
        from usm_autonomy.sim.topics import TRUTH_CLOUD, TRUTH_LINKS

        links = self.ctx.bus.subscribe(TRUTH_LINKS)
        hw = (self.camera.height_px, self.camera.width_px)  # type: ignore[attr-defined]
        K = _K(self.camera, hw)
        T_cam: FloatArray | None = None
        async for c in self.ctx.bus.subscribe(TRUTH_CLOUD):
            for lk in links.drain():
                T_cam = lk.T_w_cam0
            if T_cam is None:
                continue
            view = in_view(c.p_ned, T_cam, K, hw, self.range_m)
            p, cls = c.p_ned[view], c.class_ids[view]
            self.cloud.add(p, np.where(np.isin(cls, PIPE_CLASSES), cls, -1))
            pipe = np.isin(cls, PIPE_CLASSES)
            self._publish(c.t_ns, p[pipe], T_cam[:3, 3].copy(), "truth_cloud")
            self._publish_map(c.t_ns)

    async def _run_frames(self) -> None:
        from usm_autonomy.sim.topics import TRUTH_FRAME

        dets_sub = self.ctx.bus.subscribe(DETECTIONS) if self.source == "detector" else None
        # detections keyed by (frame seq, stamp): keyframe detections (seq = keyframe id)
        # never match another frame
        pending: dict[tuple[int, int], Detections] = {}
        n = 0
        async for fr in self.ctx.bus.subscribe(TRUTH_FRAME):
            n += 1
            if (n - 1) % self.every_n:
                continue
            if dets_sub is None:
                dets = DetectionSet(fr.boxes_px, fr.class_ids, np.ones(len(fr.class_ids)))
                src = "truth_frame"
            else:
                key = (fr.seq, fr.t_ns)
                for d in dets_sub.drain():
                    pending[(d.frame_seq, d.t_ns)] = d
                msg = pending.pop(key, None)
                for _ in range(20):  # the detector may still be working on this frame
                    if msg is not None:
                        break
                    await asyncio.sleep(0.01)
                    for d in dets_sub.drain():
                        pending[(d.frame_seq, d.t_ns)] = d
                    msg = pending.pop(key, None)
                for k in [k for k in pending if k[1] < fr.t_ns]:
                    del pending[k]
                if msg is None:
                    continue
                dets = DetectionSet.from_message(msg)
                src = f"detector:{msg.detector}"
            K = _K(self.camera, fr.depth_m.shape[:2])
            p = await self.ctx.workers.run(self.voter.add_frame, fr.seq, fr.depth_m, fr.T_w_cam0,
                                           K, dets)
            self._publish(fr.t_ns, p, fr.T_w_cam0[:3, 3].copy(), src)
            self._publish_map(fr.t_ns)

    async def run(self) -> None:
        what = {"truth_cloud": "simulator ground-truth labelled cloud in the camera view "
                               "(perfect-perception mode)",
                "truth_frame": "simulator ground-truth boxes and depth (perfect-perception mode)",
                "detector": "detector boxes with the simulator's depth image"}[self.source]
        self.log.warning("pipe observations: %s", what)
        if self.source == "truth_cloud":
            await self._run_cloud()
        else:
            await self._run_frames()

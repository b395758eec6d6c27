"""PerceptionNode: detections from stereo frames (left image) or keyframe images.

Subscribes ``STEREO`` (or ``KEYFRAME``), runs the detector and the optional temporal filter on
the worker pool (``ctx.workers.run``), publishes ``DETECTIONS``. A frame the detector rejects
(:class:`ImageError`, e.g. wrong size or dtype) is skipped and counted in ``bad_frames``; any
other detector error is counted in ``errors`` and reported as degraded health, never raised.
With ``every_n > 1`` only every n-th frame is processed (the camera runs faster than needed).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from usm_autonomy.core.messages import HealthLevel, Keyframe, StereoFrame
from usm_autonomy.core.node import Node, NodeContext
from usm_autonomy.core.topics import DETECTIONS, KEYFRAME, STEREO
from usm_autonomy.perception.detector import DetectionSet, Detector, ImageError, to_bgr
from usm_autonomy.perception.temporal import TemporalBoxFilter

__all__ = ["PerceptionNode"]


class PerceptionNode(Node):
    name = "perception"
    boot_step = "ready"

    def __init__(self, ctx: NodeContext, detector: Detector, source: str = "stereo",
                 temporal: TemporalBoxFilter | None = None, rgb_input: bool = False,
                 every_n: int = 1, name: str | None = None) -> None:
        super().__init__(ctx, name)
        if source not in ("stereo", "keyframe"):
            raise ValueError(f"source must be 'stereo' or 'keyframe', got {source!r}")
        if every_n < 1:
            raise ValueError("every_n must be >= 1")
        self.detector = detector
        self.source = source
        self.temporal = temporal
        self.rgb_input = rgb_input
        self.every_n = every_n
        self.frames = 0
        self.processed = 0
        self.bad_frames = 0
        self.errors = 0
        self.last_error = ""

    def _process(self, image: Any) -> DetectionSet:
        dets = self.detector.detect(to_bgr(image, rgb=self.rgb_input))
        return self.temporal.update(dets) if self.temporal is not None else dets

    async def run(self) -> None:
        topic = STEREO if self.source == "stereo" else KEYFRAME
        sub = self.ctx.bus.subscribe(topic)
        async for msg in sub:
            self.frames += 1
            if (self.frames - 1) % self.every_n:
                continue
            if isinstance(msg, StereoFrame):
                image, seq = msg.left, msg.seq
            elif isinstance(msg, Keyframe):
                image, seq = msg.image, msg.kf_id
            else:
                image, seq = None, -1
            if not isinstance(image, np.ndarray):
                self.bad_frames += 1
                continue
            try:
                dets = await self.ctx.workers.run(self._process, image)
            except ImageError as exc:
                self.bad_frames += 1
                self.last_error = str(exc)
                if self.bad_frames in (1, 10, 100) or self.bad_frames % 1000 == 0:
                    self.log.warning("skipped frame %d: %s (%d bad)", seq, exc, self.bad_frames)
                continue
            except Exception as exc:  # a broken frame or model must not stop the node
                self.errors += 1
                self.last_error = f"{type(exc).__name__}: {exc}"
                self.report(HealthLevel.DEGRADED, f"detector error: {self.last_error}")
                continue
            self.processed += 1
            self.ctx.bus.publish(DETECTIONS, dets.to_message(msg.t_ns, seq, self.detector.name))

    def stats(self) -> dict[str, int]:
        return {"frames": self.frames, "processed": self.processed,
                "bad_frames": self.bad_frames, "errors": self.errors}

"""Temporal filtering of detections: the sliding window over neighbouring frames.

Section 10.1.4 proposes evaluating detections "over the neighboring frames to increase the
robustness" with the sliding-window technique of the edge detector (algorithm 3 line 14),
against false positives and the "trigger happy" duplicate boxes of YOLOv3-tiny.

* :class:`SlidingWindow` is the reusable memory of the last ``n`` values (the thesis's
  separate sliding-memory class), with mean and median.
* :class:`TemporalBoxFilter` first suppresses duplicates inside a frame (same-class NMS plus
  containment: a box lying mostly inside a higher-scoring box of the same class is dropped),
  then associates boxes to tracks by IoU, keeps for each track a window of the last ``n``
  frames (hit/miss and boxes), confirms a track once it was hit in ``min_hits`` of the last
  ``n`` frames, and reports one smoothed (window-median) box per confirmed track, so one pipe
  gives one stable track of boxes. Tracks that overlap strongly are merged.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from usm_autonomy.perception.boxes import iou_matrix, nms
from usm_autonomy.perception.detector import DetectionSet

__all__ = ["SlidingWindow", "TemporalParams", "TemporalBoxFilter", "suppress_duplicates"]

FloatArray = npt.NDArray[np.float64]


class SlidingWindow:
    """Memory of the last ``length`` vectors (all of the same shape)."""

    def __init__(self, length: int) -> None:
        if length < 1:
            raise ValueError(f"sliding window length must be >= 1, got {length}")
        self.length = length
        self._items: deque[FloatArray] = deque(maxlen=length)

    def __len__(self) -> int:
        return len(self._items)

    @property
    def full(self) -> bool:
        return len(self._items) == self.length

    def push(self, value: npt.ArrayLike) -> FloatArray:
        """Append a value (dropping the oldest when full); return the window mean."""
        v = np.asarray(value, dtype=np.float64)
        if self._items and v.shape != self._items[0].shape:
            raise ValueError(f"sliding window value shape {v.shape} != {self._items[0].shape}")
        self._items.append(v.copy())
        return self.mean()

    def values(self) -> FloatArray:
        if not self._items:
            raise ValueError("sliding window is empty")
        return np.stack(self._items)

    def mean(self) -> FloatArray:
        return np.mean(self.values(), axis=0)

    def median(self) -> FloatArray:
        return np.median(self.values(), axis=0)

    def clear(self) -> None:
        self._items.clear()


@dataclass(frozen=True, slots=True)
class TemporalParams:
    window: int = 5  # neighbouring frames considered
    min_hits: int = 3  # hits within the window to confirm a track
    match_iou: float = 0.3  # IoU to associate a detection to a track
    duplicate_iou: float = 0.5  # same-class NMS inside a frame
    containment: float = 0.8  # drop a box whose area lies this much inside a better box
    merge_iou: float = 0.6  # merge tracks whose smoothed boxes overlap this much

    def __post_init__(self) -> None:
        if self.window < 1 or not 1 <= self.min_hits <= self.window:
            raise ValueError(f"need 1 <= min_hits <= window, got {self.min_hits}/{self.window}")
        for k in ("match_iou", "duplicate_iou", "containment", "merge_iou"):
            if not 0.0 < getattr(self, k) <= 1.0:
                raise ValueError(f"{k} must be in (0, 1]")


def suppress_duplicates(
    dets: DetectionSet, iou_threshold: float = 0.5, containment: float = 0.8
) -> DetectionSet:
    """Same-class NMS, then drop boxes lying mostly (``containment``) inside a kept box."""
    if len(dets) == 0:
        return dets
    keep = nms(dets.boxes_px, dets.scores, iou_threshold, dets.class_ids)
    d = dets.select(keep)
    b = d.boxes_px
    area = np.maximum((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]), 1e-9)
    iw = np.clip(np.minimum(b[:, None, 2], b[None, :, 2]) - np.maximum(b[:, None, 0],
                 b[None, :, 0]), 0, None)
    ih = np.clip(np.minimum(b[:, None, 3], b[None, :, 3]) - np.maximum(b[:, None, 1],
                 b[None, :, 1]), 0, None)
    frac_inside = iw * ih / area[:, None]  # [i, j]: fraction of box i inside box j
    same = d.class_ids[:, None] == d.class_ids[None, :]
    ok = np.ones(len(d), bool)
    for i in range(len(d)):  # d is sorted by descending score
        better = np.arange(len(d)) < i
        if np.any(better & ok & same[i] & (frac_inside[i] >= containment)):
            ok[i] = False
    return d.select(ok)


@dataclass
class _Track:
    track_id: int
    class_id: int
    boxes: SlidingWindow
    scores: SlidingWindow
    hits: deque[bool] = field(default_factory=deque)
    age: int = 0

    def box(self) -> FloatArray:
        return self.boxes.median()


class TemporalBoxFilter:
    """Sliding-window confirmation and smoothing of boxes over neighbouring frames."""

    def __init__(self, params: TemporalParams | None = None) -> None:
        self.params = params or TemporalParams()
        self._tracks: list[_Track] = []
        self._next_id = 0
        self.track_ids: npt.NDArray[np.int64] = np.zeros(0, np.int64)

    def reset(self) -> None:
        self._tracks.clear()
        self.track_ids = np.zeros(0, np.int64)

    @property
    def n_tracks(self) -> int:
        return len(self._tracks)

    def update(self, dets: DetectionSet) -> DetectionSet:
        """Feed one frame's detections; return the confirmed, smoothed boxes.

        ``self.track_ids`` holds the track id of each returned box.
        """
        p = self.params
        d = suppress_duplicates(dets, p.duplicate_iou, p.containment)
        matched_det = np.zeros(len(d), bool)
        matched_trk = np.zeros(len(self._tracks), bool)
        if self._tracks and len(d):
            tb = np.stack([t.box() for t in self._tracks])
            iou = iou_matrix(tb, d.boxes_px)
            tc = np.array([t.class_id for t in self._tracks])
            iou[tc[:, None] != d.class_ids[None, :]] = 0.0
            for flat in np.argsort(-iou, axis=None):
                ti, di = np.unravel_index(flat, iou.shape)
                if iou[ti, di] < p.match_iou:
                    break
                if matched_trk[ti] or matched_det[di]:
                    continue
                matched_trk[ti] = matched_det[di] = True
                t = self._tracks[ti]
                t.boxes.push(d.boxes_px[di])
                t.scores.push(d.scores[di])
                t.hits.append(True)
        for ti, t in enumerate(self._tracks):
            if not matched_trk[ti]:
                t.hits.append(False)
            while len(t.hits) > p.window:
                t.hits.popleft()
            t.age += 1
        for di in np.flatnonzero(~matched_det):
            t = _Track(self._next_id, int(d.class_ids[di]), SlidingWindow(p.window),
                       SlidingWindow(p.window), deque([True]))
            t.boxes.push(d.boxes_px[di])
            t.scores.push(d.scores[di])
            self._next_id += 1
            self._tracks.append(t)
        self._tracks = [t for t in self._tracks if any(t.hits)]
        self._merge_tracks()
        return self._output()

    def _merge_tracks(self) -> None:
        p = self.params
        if len(self._tracks) < 2:
            return
        tb = np.stack([t.box() for t in self._tracks])
        iou = iou_matrix(tb, tb)
        alive = np.ones(len(self._tracks), bool)
        order = sorted(range(len(self._tracks)), key=lambda i: (-sum(self._tracks[i].hits), i))
        for a_pos, i in enumerate(order):
            if not alive[i]:
                continue
            for j in order[a_pos + 1:]:
                same = self._tracks[i].class_id == self._tracks[j].class_id
                if alive[j] and same and iou[i, j] >= p.merge_iou:
                    alive[j] = False
                    hi, hj = self._tracks[i].hits, self._tracks[j].hits
                    merged = [a or b for a, b in zip(hi, list(hj)[-len(hi):], strict=False)]
                    self._tracks[i].hits = deque(merged)
        self._tracks = [t for k, t in enumerate(self._tracks) if alive[k]]

    def _output(self) -> DetectionSet:
        p = self.params
        conf = [t for t in self._tracks if sum(t.hits) >= p.min_hits]
        if not conf:
            self.track_ids = np.zeros(0, np.int64)
            return DetectionSet.empty()
        self.track_ids = np.array([t.track_id for t in conf], np.int64)
        boxes = np.stack([t.box() for t in conf])
        scores = np.array([float(t.scores.mean()) * sum(t.hits) / p.window for t in conf])
        return DetectionSet(boxes, np.array([t.class_id for t in conf]), scores)

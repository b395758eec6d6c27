"""Edge/line pipe detector, algorithm 3 of the thesis ("Edge detection based algorithm").

Per frame (algorithm 3 lines 3-8): Gaussian blur, Canny edges, dilation then erosion, and
probabilistic Hough line segments. Each segment (lines 9-11) falls into an angle bin of a
histogram over [0, 180) degrees that accumulates its length; each bin also keeps the
length-weighted running average of the segment midpoints ``(u_avg, v_avg)``: a new segment of
length ``L`` moves the bin's average by ``L / (L_cum + L)`` of its offset. The primary pipe
direction is the bin with the largest cumulative length; its location is taken over that bin
and both neighbouring bins, since the two sides of one pipe often fall into adjacent bins
(line 12). A secondary pipe segment is the strongest bin not adjacent to the primary one whose
length is at least ``secondary_ratio`` of the primary. The average angle is the
length-weighted mean over the primary bins (line 13) and angle, location and box are passed
through a sliding-window memory (line 14, :class:`~usm_autonomy.perception.temporal.
SlidingWindow`).

To fit the box interface the primary (and secondary) segments within ``band_px`` of the
fitted centre line give an axis-aligned box; its score is the share of all segment length that
the pipe's bins hold. The detector is stateful (the memory); call :meth:`reset` between
unrelated sequences.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from usm_autonomy.perception.detector import DetectionSet, validate_image
from usm_autonomy.perception.temporal import SlidingWindow

__all__ = ["EdgeParams", "LineEstimate", "EdgeDetector", "angle_histogram", "edge_segments"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class EdgeParams:
    blur_px: int = 5
    canny_low: float = 20.0
    canny_high: float = 60.0
    morph_px: int = 3
    hough_threshold: int = 40
    min_line_px: float = 40.0
    max_gap_px: float = 10.0
    n_bins: int = 18  # 10 degree bins
    min_support_px: float = 150.0  # cumulative segment length needed to report a pipe
    secondary_ratio: float = 0.5
    band_px: float = 60.0  # segments farther than this from the centre line are not the pipe
    memory: int = 5  # sliding-window length
    class_id: int = 0

    def __post_init__(self) -> None:
        if self.blur_px < 1 or self.blur_px % 2 == 0:
            raise ValueError(f"blur_px must be odd and >= 1, got {self.blur_px}")
        if not 0 < self.canny_low <= self.canny_high:
            raise ValueError("need 0 < canny_low <= canny_high")
        if self.n_bins < 3:
            raise ValueError("need at least 3 angle bins")
        if self.memory < 1 or self.morph_px < 1:
            raise ValueError("memory and morph_px must be >= 1")


@dataclass(frozen=True, slots=True)
class LineEstimate:
    """A pipe direction in the image: centre ``(u, v)`` px, angle rad in [0, pi), support px."""

    u_px: float
    v_px: float
    angle_rad: float
    support_px: float


def edge_segments(image_bgr: npt.NDArray[np.uint8], p: EdgeParams) -> FloatArray:
    """Algorithm 3 lines 4-8: blur, Canny, dilate, erode, Hough -> (N, 4) x1, y1, x2, y2."""
    grey = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY)
    grey = cv2.GaussianBlur(grey, (p.blur_px, p.blur_px), 0)
    edges = cv2.Canny(grey, p.canny_low, p.canny_high)
    k = np.ones((p.morph_px, p.morph_px), np.uint8)
    edges = cv2.erode(cv2.dilate(edges, k), k)
    lines = cv2.HoughLinesP(edges, 1.0, np.pi / 180.0, p.hough_threshold,
                            minLineLength=p.min_line_px, maxLineGap=p.max_gap_px)
    if lines is None:
        return np.zeros((0, 4))
    return lines.reshape(-1, 4).astype(np.float64)


def angle_histogram(
    segments: FloatArray, n_bins: int
) -> tuple[FloatArray, FloatArray, FloatArray, npt.NDArray[np.int64], FloatArray]:
    """Algorithm 3 lines 9-11: per-bin cumulative length and length-weighted mean midpoint.

    Returns ``(length, u_avg, v_avg, bin_of_segment, angle_of_segment)``; the averages are
    updated segment by segment as ``avg += L / (L_cum + L) * (mid - avg)``.
    """
    length = np.zeros(n_bins)
    u_avg = np.zeros(n_bins)
    v_avg = np.zeros(n_bins)
    d = segments[:, 2:4] - segments[:, 0:2]
    seg_len = np.hypot(d[:, 0], d[:, 1])
    ang = np.mod(np.arctan2(d[:, 1], d[:, 0]), np.pi)
    bins = np.minimum((ang / np.pi * n_bins).astype(np.int64), n_bins - 1)
    mid = 0.5 * (segments[:, 0:2] + segments[:, 2:4])
    for k in range(len(segments)):
        b, L = bins[k], seg_len[k]
        w = L / (length[b] + L) if L > 0 else 0.0
        u_avg[b] += w * (mid[k, 0] - u_avg[b])
        v_avg[b] += w * (mid[k, 1] - v_avg[b])
        length[b] += L
    return length, u_avg, v_avg, bins, ang


def _group_estimate(
    group: list[int], length: FloatArray, u_avg: FloatArray, v_avg: FloatArray,
    seg: FloatArray, bins: npt.NDArray[np.int64], ang: FloatArray,
) -> tuple[LineEstimate, npt.NDArray[np.bool_]]:
    """Location over a bin and its neighbours, average (doubled-angle) direction."""
    w = length[group]
    total = float(w.sum())
    u = float(np.dot(w, u_avg[group]) / total)
    v = float(np.dot(w, v_avg[group]) / total)
    member = np.isin(bins, group)
    d = seg[member, 2:4] - seg[member, 0:2]
    seg_len = np.hypot(d[:, 0], d[:, 1])
    c = np.dot(seg_len, np.cos(2.0 * ang[member]))
    s = np.dot(seg_len, np.sin(2.0 * ang[member]))
    angle = float(np.mod(0.5 * np.arctan2(s, c), np.pi))
    return LineEstimate(u, v, angle, total), member


class EdgeDetector:
    """Algorithm 3 behind the detector interface, with its sliding-window memory."""

    name = "edges"

    def __init__(self, params: EdgeParams | None = None) -> None:
        self.params = params or EdgeParams()
        self._memory = SlidingWindow(self.params.memory)
        self.primary: LineEstimate | None = None
        self.secondary: LineEstimate | None = None

    def reset(self) -> None:
        self._memory.clear()
        self.primary = self.secondary = None

    def _box(self, seg: FloatArray, member: npt.NDArray[np.bool_], est: LineEstimate,
             hw: tuple[int, int]) -> FloatArray | None:
        n = np.array([-np.sin(est.angle_rad), np.cos(est.angle_rad)])
        pts = np.concatenate([seg[member, 0:2], seg[member, 2:4]])
        dist = np.abs((pts - np.array([est.u_px, est.v_px])) @ n)
        pts = pts[dist <= self.params.band_px]
        if len(pts) < 2:
            return None
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        return np.array([max(0.0, lo[0]), max(0.0, lo[1]), min(hw[1], hi[0]), min(hw[0], hi[1])])

    def detect(self, image_bgr: npt.NDArray[np.uint8]) -> DetectionSet:
        img = validate_image(image_bgr)
        p = self.params
        hw = (img.shape[0], img.shape[1])
        seg = edge_segments(img, p)
        self.primary = self.secondary = None
        if len(seg) == 0:
            return DetectionSet.empty()
        length, u_avg, v_avg, bins, ang = angle_histogram(seg, p.n_bins)
        nb = p.n_bins
        b0 = int(np.argmax(length))
        g0 = [(b0 - 1) % nb, b0, (b0 + 1) % nb]
        est0, mem0 = _group_estimate(g0, length, u_avg, v_avg, seg, bins, ang)
        if est0.support_px < p.min_support_px:
            return DetectionSet.empty()
        total = float(length.sum())
        rest = length.copy()
        rest[g0] = 0.0
        rest[[(b0 - 2) % nb, (b0 + 2) % nb]] = 0.0
        box0 = self._box(seg, mem0, est0, hw)
        if box0 is None:
            return DetectionSet.empty()
        # sliding-window memory of (u, v, cos 2a, sin 2a, box) for the primary pipe
        state = np.concatenate([[est0.u_px, est0.v_px, np.cos(2 * est0.angle_rad),
                                 np.sin(2 * est0.angle_rad)], box0])
        if len(self._memory) and np.linalg.norm(self._memory.mean()[:2] - state[:2]) > max(hw):
            self._memory.clear()
        m = self._memory.push(state)
        self.primary = LineEstimate(float(m[0]), float(m[1]),
                                    float(np.mod(0.5 * np.arctan2(m[3], m[2]), np.pi)),
                                    est0.support_px)
        boxes = [m[4:8]]
        scores = [est0.support_px / total]
        b1 = int(np.argmax(rest))
        if rest[b1] >= p.secondary_ratio * length[b0] and rest[b1] > 0:
            g1 = [(b1 - 1) % nb, b1, (b1 + 1) % nb]
            g1 = [g for g in g1 if g not in g0]
            est1, mem1 = _group_estimate(g1, length, u_avg, v_avg, seg, bins, ang)
            box1 = self._box(seg, mem1, est1, hw)
            if box1 is not None and est1.support_px >= p.min_support_px:
                self.secondary = est1
                boxes.append(box1)
                scores.append(est1.support_px / total)
        return DetectionSet(np.stack(boxes), np.full(len(boxes), p.class_id, np.int64),
                            np.clip(np.asarray(scores), 0.0, 1.0))

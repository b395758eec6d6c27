"""Keyframe voting of SLAM map points (section 16.2): the pure core of the semantic map node.

:class:`KeyframeVoter` keeps a :class:`~usm_autonomy.perception.semantic_map.SemanticMap` of
SLAM map points. Map points arrive with their (bundle-adjusted) positions; a keyframe arrives
with its camera pose, the ids of the points it observes and its detections, is stored and
votes once for those points; points that reach the map later are voted retroactively by the
stored keyframes they project into. Only the last ``keep_keyframes`` keyframes are kept for
retroactive votes. :meth:`KeyframeVoter.fit_axis` fits the pipe axis (RANSAC line) to the
pipe-labelled points the last ``axis_keyframes`` keyframes observe: the axis ahead of the
vehicle, what the inspection planner follows.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from usm_autonomy.perception.detector import PIPE_CLASSES, DetectionSet
from usm_autonomy.perception.semantic_map import PipeAxis, SemanticMap, fit_pipe_axis

__all__ = ["KeyframeVoter"]


class KeyframeVoter:
    """SLAM keyframes and map points voted into a semantic map (module doc)."""

    def __init__(self, K: npt.ArrayLike, hw: tuple[int, int], keep_keyframes: int = 12,
                 axis_keyframes: int = 6, min_certainty_percent: float = 60.0,
                 min_axis_points: int = 15, max_range_m: float = 8.0,
                 inlier_tol_m: float = 0.35, seed: int = 0) -> None:
        if keep_keyframes < 1 or axis_keyframes < 1:
            raise ValueError("keep_keyframes and axis_keyframes must be >= 1")
        self.K = np.asarray(K, np.float64).reshape(3, 3)
        self.hw = (int(hw[0]), int(hw[1]))
        self.keep = keep_keyframes
        self.axis_keyframes = axis_keyframes
        self.min_certainty = min_certainty_percent
        self.min_axis_points = min_axis_points
        self.inlier_tol_m = inlier_tol_m
        self.map = SemanticMap(max_range_m=max_range_m)
        self._window: list[tuple[int, npt.NDArray[np.int64]]] = []  # (kf id, point ids)
        self._rng = np.random.default_rng(seed)
        self.n_keyframes = 0

    def add_points(self, ids: npt.ArrayLike, p_m: npt.ArrayLike) -> int:
        """Upsert map points; returns the retroactive votes the new ones received."""
        ids_a = np.asarray(ids, np.int64).reshape(-1)
        if len(ids_a) == 0:
            return 0
        new = [i for i in ids_a.tolist() if i not in self.map]
        self.map.upsert_points(ids_a, p_m)
        return self.map.vote_retroactively(new) if new and self.map.keyframes else 0

    def add_keyframe(self, kf_id: int, T_map_cam: npt.ArrayLike, point_ids: npt.ArrayLike,
                     detections: DetectionSet, hw: tuple[int, int] | None = None) -> int:
        """Store a keyframe with its boxes; it votes for the points it observes (returns the
        votes cast)."""
        ids = np.asarray(point_ids, np.int64).reshape(-1)
        self.map.add_keyframe(kf_id, T_map_cam, self.K, hw or self.hw, detections)
        cast = self.map.vote(kf_id, ids)
        self._window.append((int(kf_id), ids))
        while len(self._window) > self.keep:
            self.map.keyframes.pop(self._window.pop(0)[0], None)
        self.n_keyframes += 1
        return cast

    def pipe_points(self, recent_keyframes: int | None = None) -> npt.NDArray[np.float64]:
        """Pipe-labelled points at least ``min_certainty_percent`` certain; with
        ``recent_keyframes`` only those the last that many keyframes observe."""
        ids, p = self.map.labelled_points(PIPE_CLASSES, self.min_certainty)
        if recent_keyframes is not None:
            recent = self._window[-recent_keyframes:]
            seen = (np.unique(np.concatenate([w[1] for w in recent])) if recent
                    else np.zeros(0, np.int64))
            p = p[np.isin(ids, seen)]
        return p

    def fit_axis(self) -> tuple[PipeAxis, int] | None:
        """RANSAC pipe axis of the points the recent keyframes observe, with the number of
        points it was fitted to (None with too few points or no consensus)."""
        pts = self.pipe_points(self.axis_keyframes)
        if len(pts) < self.min_axis_points:
            return None
        try:
            ax = fit_pipe_axis(pts, self._rng, inlier_tol_m=self.inlier_tol_m,
                               min_inliers=max(10, self.min_axis_points // 2))
        except ValueError:
            return None
        return ax, len(pts)

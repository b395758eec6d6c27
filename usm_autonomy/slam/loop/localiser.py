"""Localisation-only mode on a loaded map (thesis table 9.3, "Localisation").

The odometry tracks frame to frame as usual, but its keyframes are not added to the map.
Each odometry keyframe is instead anchored in the loaded map: its ORB features are matched to
the top bag-of-words hits among the map's keyframes (first the covisible neighbours of the
last anchor, then the whole map, i.e. relocalisation) and stereo PnP RANSAC gives the camera
pose in the map frame ``T_map_c``. The anchor sets the correction ``M = T_map_c T_odom_c^-1``
that maps every following odometry pose into the map until the next anchor; frames before
the first anchor are reported as not localised.

The anchoring is the per-keyframe work; in the node it belongs in the worker pool next to
tracking (like the loop closer), so the per-frame cost on the tracking path is one 4x4
product.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from usm_autonomy.slam.loop.closer import LoopCloser
from usm_autonomy.slam.loop.keyframe import OrbFeatures, extract_features, se3_inv
from usm_autonomy.slam.loop.verification import Verification, verify_pnp

__all__ = ["Anchor", "MapLocaliser"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Anchor:
    """One successful anchoring of an odometry keyframe in the map."""

    t_ns: int
    map_kf: int
    n_inliers: int
    T_map_c: FloatArray


class MapLocaliser:
    """Anchors odometry keyframes in a fixed map; never modifies the map."""

    def __init__(
        self,
        slam_map: LoopCloser,
        n_candidates: int = 4,
        min_inliers: int = 30,
        n_orb: int = 1000,
    ) -> None:
        if not slam_map.keyframes:
            raise ValueError("the map has no keyframes")
        self.map = slam_map
        self.n_candidates = n_candidates
        self.min_inliers = min_inliers
        self.n_orb = n_orb
        self.M = np.eye(4)
        self.localised = False
        self.last: Anchor | None = None
        self.anchors: list[Anchor] = []
        self.failures = 0

    def _try(self, feats: OrbFeatures, cands: list[int]) -> tuple[int, Verification] | None:
        best: tuple[int, Verification] | None = None
        for k in cands:
            ver = verify_pnp(feats, self.map.keyframes[k].feats, self.map.cam, self.map.cfg.verify)
            if ver is None or ver.n_inliers < self.min_inliers:
                continue
            if best is None or ver.n_inliers > best[1].n_inliers:
                best = (k, ver)
        return best

    def anchor(
        self,
        t_ns: int,
        T_odom_c: FloatArray,
        left: npt.NDArray[np.uint8],
        right: npt.NDArray[np.uint8] | None,
    ) -> Anchor | None:
        """Anchor one odometry keyframe; updates the correction on success."""
        feats = extract_features(left, right, self.map.cam, self.n_orb)
        return self.anchor_features(t_ns, T_odom_c, feats)

    def anchor_features(
        self, t_ns: int, T_odom_c: FloatArray, feats: OrbFeatures
    ) -> Anchor | None:
        """:meth:`anchor` with the features already extracted."""
        bow = self.map.vocab.transform(feats.desc)
        hits = [k for k, _ in self.map.db.query(bow, self.n_candidates)]
        cands = hits
        if self.last is not None:
            local = [self.last.map_kf, *self.map.graph.best_neighbours(self.last.map_kf, 2)]
            cands = list(dict.fromkeys(local + hits))
        found = self._try(feats, cands)
        if found is None:
            self.failures += 1
            return None
        k, ver = found
        T_map_c = self.map.keyframes[k].T_map @ se3_inv(ver.T_qc)
        self.M = T_map_c @ se3_inv(np.asarray(T_odom_c, dtype=np.float64))
        self.localised = True
        a = Anchor(t_ns, k, ver.n_inliers, T_map_c)
        self.last = a
        self.anchors.append(a)
        return a

    def pose(self, T_odom_c: FloatArray) -> FloatArray | None:
        """The odometry pose in the map frame, or None before the first anchor."""
        if not self.localised:
            return None
        return self.M @ np.asarray(T_odom_c, dtype=np.float64)

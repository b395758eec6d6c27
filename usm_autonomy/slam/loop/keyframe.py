"""Keyframes as the loop closer sees them: pose, ORB features, stereo points, covisibility ids.

The odometry's :class:`~usm_autonomy.core.messages.Keyframe` carries the camera pose and the
ids of the tracked map points (KLT tracks). For place recognition and PnP the loop closer
needs ORB keypoints with descriptors and their stereo depth, so :func:`extract_features`
detects ORB on the rectified left image (FAST + orientation + rBRIEF, scale pyramid) and
matches each keypoint along its row in the right image with the front end's ZNCC search,
giving points in the camera frame ``p_c = Z K^-1 [u, v, 1]`` with ``Z = f b / d``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from usm_autonomy.slam.frontend import FrontendConfig, stereo_match_rows, triangulate_rectified
from usm_autonomy.slam.odometry import StereoCamera

__all__ = ["LoopKeyframe", "OrbFeatures", "extract_features", "se3", "se3_inv"]

FloatArray = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]


def se3(R: FloatArray, t: FloatArray) -> FloatArray:
    """4x4 homogeneous transform from a rotation and a translation."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def se3_inv(T: FloatArray) -> FloatArray:
    """Inverse of a rigid transform."""
    R, t = T[:3, :3], T[:3, 3]
    return se3(R.T, -R.T @ t)


@dataclass(frozen=True)
class OrbFeatures:
    """ORB keypoints of one left image: pixels, descriptors, right-image column, camera points.

    ``u_right_px`` and ``p_c`` are NaN where no stereo match was found.
    """

    uv: FloatArray  # (N, 2)
    desc: U8  # (N, 32)
    u_right_px: FloatArray  # (N,)
    p_c: FloatArray  # (N, 3)

    def __len__(self) -> int:
        return int(self.uv.shape[0])

    @property
    def has_depth(self) -> npt.NDArray[np.bool_]:
        """Keypoints with a stereo point."""
        return np.isfinite(self.p_c[:, 2])


@dataclass
class LoopKeyframe:
    """One keyframe in the loop closer's map (poses are left-camera poses, ``T_w_c``).

    ``T_odom`` is the pose the odometry gave (never changed); ``T_map`` is the loop-corrected
    pose in the frame of map ``map_id``. ``point_ids`` are the odometry's track ids
    (covisibility), ``new_segment`` marks a keyframe with no odometry link to the previous one
    (the tracker was lost before it).
    """

    kf_id: int
    t_ns: int
    T_odom: FloatArray
    feats: OrbFeatures
    point_ids: npt.NDArray[np.int64]
    new_segment: bool = False
    T_map: FloatArray = field(default_factory=lambda: np.eye(4))
    map_id: int = 0

    def points_map(self) -> FloatArray:
        """Stereo points in the map frame (NaN rows where there is no depth)."""
        R, t = self.T_map[:3, :3], self.T_map[:3, 3]
        return self.feats.p_c @ R.T + t


def extract_features(
    left: U8,
    right: U8 | None,
    cam: StereoCamera,
    n_features: int = 1000,
    max_depth_m: float = 20.0,
    orb: cv2.ORB | None = None,
) -> OrbFeatures:
    """ORB on the rectified left image plus row stereo depth for each keypoint."""
    if left.ndim != 2 or left.dtype != np.uint8:
        raise ValueError(f"left image must be 2-D uint8, got {left.shape} {left.dtype}")
    det = orb if orb is not None else cv2.ORB_create(nfeatures=n_features, fastThreshold=12)
    kps, desc = det.detectAndCompute(left, None)
    if desc is None or not kps:
        z2 = np.zeros((0, 2))
        return OrbFeatures(z2, np.zeros((0, 32), np.uint8), np.zeros(0), np.zeros((0, 3)))
    uv = np.array([k.pt for k in kps], dtype=np.float64)
    ur = np.full(uv.shape[0], np.nan)
    pc = np.full((uv.shape[0], 3), np.nan)
    if right is not None:
        disp, _ = stereo_match_rows(left, right, uv, FrontendConfig())
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(disp) & (disp > 0)
        if np.any(ok):
            p = triangulate_rectified(
                uv[ok], disp[ok], cam.fx, cam.cx, cam.cy, cam.baseline_m, cam.fy
            )
            good = np.isfinite(p[:, 2]) & (p[:, 2] > 0.05) & (p[:, 2] < max_depth_m)
            sel = np.flatnonzero(ok)[good]
            pc[sel] = p[good]
            ur[sel] = uv[sel, 0] - disp[sel]
    return OrbFeatures(uv, np.ascontiguousarray(desc, dtype=np.uint8), ur, pc)

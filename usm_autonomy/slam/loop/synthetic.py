"""A synthetic stereo world (tests, benchmarks): floor points with ORB-like descriptors.

Each world point has a random 256-bit descriptor; a keyframe observes the points inside its
image with pixel noise, a few flipped descriptor bits and stereo depth. The camera looks
straight down from ``height_m`` and moves along a circle, so the end of a lap revisits the
start.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from usm_autonomy.slam.loop.keyframe import OrbFeatures, se3
from usm_autonomy.slam.odometry import StereoCamera
from usm_autonomy.slam.so3 import exp_so3

__all__ = ["SYNTHETIC_CAMERA", "SyntheticWorld", "drifted"]

FloatArray = npt.NDArray[np.float64]

SYNTHETIC_CAMERA = StereoCamera(300.0, 300.0, 322.0, 241.0, 0.12, 644, 482)


class SyntheticWorld:
    """Random floor points and their descriptors."""

    def __init__(self, n_points: int = 6000, half_size_m: float = 5.0, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)
        xy = self.rng.uniform(-half_size_m, half_size_m, (n_points, 2))
        self.p_w = np.column_stack([xy, np.zeros(n_points)])
        self.desc = self.rng.integers(0, 256, (n_points, 32), dtype=np.uint8)

    def pose_on_circle(self, angle_rad: float, radius_m: float = 2.0, height_m: float = 2.0
                       ) -> FloatArray:
        """Camera looking down (optical axis = world -z), x axis along the direction of travel."""
        R_down = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
        R = exp_so3(np.array([0.0, 0.0, angle_rad])) @ R_down
        p = np.array([radius_m * np.cos(angle_rad), radius_m * np.sin(angle_rad), height_m])
        return se3(R, p)

    def observe(self, T_wc: FloatArray, cam: StereoCamera = SYNTHETIC_CAMERA, px_sigma: float = 0.3,
                flips: int = 4) -> tuple[OrbFeatures, npt.NDArray[np.int64]]:
        """Features of a keyframe at ``T_wc`` and the world indices they come from."""
        R, t = T_wc[:3, :3], T_wc[:3, 3]
        pc = (self.p_w - t) @ R
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = cam.fx * pc[:, 0] / z + cam.cx
            v = cam.fy * pc[:, 1] / z + cam.cy
        vis = (z > 0.1) & (u > 5) & (u < cam.width - 5) & (v > 5) & (v < cam.height - 5)
        idx = np.flatnonzero(vis)
        uv = np.column_stack([u[idx], v[idx]]) + self.rng.normal(0, px_sigma, (idx.size, 2))
        d = cam.fx * cam.baseline_m / z[idx] + self.rng.normal(0, px_sigma, idx.size)
        ur = uv[:, 0] - d
        Z = cam.fx * cam.baseline_m / d
        p_c = np.column_stack(
            [(uv[:, 0] - cam.cx) * Z / cam.fx, (uv[:, 1] - cam.cy) * Z / cam.fy, Z]
        )
        desc = self.desc[idx].copy()
        for _ in range(flips):
            byte = self.rng.integers(0, 32, idx.size)
            bit = self.rng.integers(0, 8, idx.size).astype(np.uint8)
            desc[np.arange(idx.size), byte] ^= (1 << bit).astype(np.uint8)
        return OrbFeatures(uv, desc, ur, p_c), idx


def drifted(T_true: list[FloatArray], yaw_per_kf_rad: float, scale: float) -> list[FloatArray]:
    """Odometry poses with a yaw drift and a scale error accumulated along the chain."""
    out = [T_true[0].copy()]
    for a, b in zip(T_true[:-1], T_true[1:], strict=True):
        rel = np.linalg.inv(a) @ b
        rel[:3, 3] *= scale
        yaw = se3(exp_so3(np.array([0.0, 0.0, yaw_per_kf_rad])), np.zeros(3))
        out.append(yaw @ out[-1] @ rel)
    return out

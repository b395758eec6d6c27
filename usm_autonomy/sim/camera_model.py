"""Pinhole camera with radial-tangential distortion (section 4.4.1, Kalibr 'pinhole-radtan').

Normalised coordinates (x, y) = (X/Z, Y/Z) in the optical frame (x right, y down, z forward)
are distorted as

    r^2 = x^2 + y^2
    x_d = x (1 + k1 r^2 + k2 r^4) + 2 p1 x y + p2 (r^2 + 2 x^2)
    y_d = y (1 + k1 r^2 + k2 r^4) + p1 (r^2 + 2 y^2) + 2 p2 x y

and mapped to pixels by K of eq. (4.6). The stereo rig of eq. (4.15) has the right camera
displaced by the baseline b along the left camera's x axis, same orientation and intrinsics.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from usm_autonomy.config.schema import CameraSection

__all__ = ["PinholeRadtan", "StereoRig", "camera_mount", "PRESET_SCALE"]

PRESET_SCALE = {"full": 1.0, "half": 0.5, "quarter": 0.25}


@dataclass(frozen=True)
class PinholeRadtan:
    """Intrinsics and distortion of one camera; pixel centres at integer coordinates."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    @classmethod
    def from_section(cls, cam: CameraSection) -> PinholeRadtan:
        k1, k2, p1, p2 = cam.distortion
        return cls(cam.width_px, cam.height_px, cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px,
                   k1, k2, p1, p2)

    def scaled(self, s: float) -> PinholeRadtan:
        """Same optics at ``s`` times the resolution (pixel-centre convention preserved)."""
        if s == 1.0:
            return self
        return replace(
            self,
            width=int(round(self.width * s)),
            height=int(round(self.height * s)),
            fx=self.fx * s,
            fy=self.fy * s,
            cx=(self.cx + 0.5) * s - 0.5,
            cy=(self.cy + 0.5) * s - 0.5,
        )

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def distortion(self) -> np.ndarray:
        return np.array([self.k1, self.k2, self.p1, self.p2])

    def distort(self, xn: np.ndarray) -> np.ndarray:
        """Distort normalised coordinates (N, 2)."""
        x, y = xn[..., 0], xn[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2
        xd = x * radial + 2 * self.p1 * x * y + self.p2 * (r2 + 2 * x * x)
        yd = y * radial + self.p1 * (r2 + 2 * y * y) + 2 * self.p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def undistort(self, xd: np.ndarray, iterations: int = 20) -> np.ndarray:
        """Invert :meth:`distort` by fixed-point iteration (distorted normalised coords)."""
        xn = np.array(xd, dtype=float, copy=True)
        if not np.any(self.distortion):
            return xn
        for _ in range(iterations):
            x, y = xn[..., 0], xn[..., 1]
            r2 = x * x + y * y
            radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2
            dx = 2 * self.p1 * x * y + self.p2 * (r2 + 2 * x * x)
            dy = self.p1 * (r2 + 2 * y * y) + 2 * self.p2 * x * y
            xn = np.stack([(xd[..., 0] - dx) / radial, (xd[..., 1] - dy) / radial], axis=-1)
        return xn

    def project(self, p_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) of camera-frame points (N, 3) and a mask of points in front (z > 0)."""
        p = np.atleast_2d(np.asarray(p_c, float))
        z = p[:, 2]
        front = z > 1e-6
        zs = np.where(front, z, 1.0)
        xd = self.distort(np.column_stack([p[:, 0] / zs, p[:, 1] / zs]))
        uv = np.column_stack([self.fx * xd[:, 0] + self.cx, self.fy * xd[:, 1] + self.cy])
        return uv, front

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        return (
            (uv[:, 0] >= -0.5 + margin)
            & (uv[:, 0] < self.width - 0.5 - margin)
            & (uv[:, 1] >= -0.5 + margin)
            & (uv[:, 1] < self.height - 0.5 - margin)
        )

    def ray_lut(self, vignetting: float = 0.0) -> np.ndarray:
        """(H, W, 4) float32: unit ray of every pixel centre (x, y, z) and a vignetting gain.

        Cached per camera and vignetting; treat the result as read-only.
        """
        return _ray_lut(self, vignetting)

    def _compute_ray_lut(self, vignetting: float) -> np.ndarray:
        v, u = np.mgrid[0 : self.height, 0 : self.width].astype(float)
        xd = np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy], axis=-1)
        xn = self.undistort(xd)
        rays = np.concatenate([xn, np.ones(xn.shape[:-1] + (1,))], axis=-1)
        norm = np.linalg.norm(rays, axis=-1, keepdims=True)
        rays = rays / norm
        r2 = ((u - self.cx) / (0.5 * self.width)) ** 2 + ((v - self.cy) / (0.5 * self.height)) ** 2
        gain = np.clip(1.0 - 0.5 * vignetting * r2, 0.0, 1.0)
        return np.concatenate([rays, gain[..., None]], axis=-1).astype(np.float32)


@lru_cache(maxsize=16)
def _ray_lut(camera: PinholeRadtan, vignetting: float) -> np.ndarray:
    lut = camera._compute_ray_lut(vignetting)
    lut.setflags(write=False)
    return lut


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


#: optical frame (x right, y down, z forward) expressed in the FRD body frame
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def camera_mount(position_m: list[float], pitch_deg: float) -> np.ndarray:
    """T_b_c (4, 4): left optical frame in the body frame, tilted by ``pitch_deg`` about body y.

    Negative pitch looks down (FRD: positive pitch raises the nose).
    """
    T = np.eye(4)
    T[:3, :3] = _rot_y(np.radians(pitch_deg)) @ R_BODY_OPTICAL
    T[:3, 3] = position_m
    return T


@dataclass(frozen=True)
class StereoRig:
    """Left/right cameras (eq. (4.15)) and their mount on the body: T_b_c0, T_b_c1."""

    left: PinholeRadtan
    right: PinholeRadtan
    baseline_m: float
    T_b_c0: np.ndarray
    T_b_c1: np.ndarray

    @classmethod
    def build(
        cls, cam: CameraSection, scale: float, position_m: list[float], pitch_deg: float
    ) -> StereoRig:
        model = PinholeRadtan.from_section(cam).scaled(scale)
        T0 = camera_mount(position_m, pitch_deg)
        T_c0_c1 = np.eye(4)
        T_c0_c1[0, 3] = cam.baseline_m
        return cls(model, model, cam.baseline_m, T0, T0 @ T_c0_c1)

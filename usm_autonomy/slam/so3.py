"""SO(3) helpers: hat, exp, log and the right Jacobian (Forster et al. 2016, eqs. 3-8).

Plain NumPy for Python-level code; the Numba versions used inside preintegration kernels live
in :mod:`usm_autonomy.slam.preintegration`.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["hat", "exp_so3", "log_so3", "right_jacobian", "right_jacobian_inv"]

FloatArray = npt.NDArray[np.float64]


def hat(w: npt.ArrayLike) -> FloatArray:
    """Skew-symmetric matrix ``[w]x`` with ``[w]x v = w x v``."""
    x, y, z = np.asarray(w, dtype=np.float64).reshape(3)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def exp_so3(phi: npt.ArrayLike) -> FloatArray:
    """Rodrigues' formula, Forster eq. (3)."""
    v = np.asarray(phi, dtype=np.float64).reshape(3)
    th = float(np.linalg.norm(v))
    K = hat(v)
    if th < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + np.sin(th) / th * K + (1.0 - np.cos(th)) / (th * th) * K @ K


def log_so3(R: npt.ArrayLike) -> FloatArray:
    """Rotation vector of ``R`` (Forster eq. (5)), robust near 0 and pi."""
    m = np.asarray(R, dtype=np.float64).reshape(3, 3)
    c = np.clip((np.trace(m) - 1.0) * 0.5, -1.0, 1.0)
    th = float(np.arccos(c))
    w = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
    if th < 1e-6:
        return 0.5 * w
    if np.pi - th < 1e-4:
        # axis from the symmetric part: R + I = 2 a a^T near pi
        B = 0.5 * (m + np.eye(3))
        k = int(np.argmax(np.diag(B)))
        a = B[:, k] / np.sqrt(max(B[k, k], 1e-300))
        a = a if np.dot(a, w) >= 0.0 else -a
        return th * a / np.linalg.norm(a)
    return th / (2.0 * np.sin(th)) * w


def right_jacobian(phi: npt.ArrayLike) -> FloatArray:
    """Right Jacobian of SO(3), Forster eq. (8)."""
    v = np.asarray(phi, dtype=np.float64).reshape(3)
    th = float(np.linalg.norm(v))
    K = hat(v)
    if th < 1e-6:
        return np.eye(3) - 0.5 * K + K @ K / 6.0
    return np.eye(3) - (1.0 - np.cos(th)) / (th * th) * K + (th - np.sin(th)) / (th**3) * K @ K


def right_jacobian_inv(phi: npt.ArrayLike) -> FloatArray:
    """Inverse right Jacobian of SO(3), Forster eq. (9)."""
    v = np.asarray(phi, dtype=np.float64).reshape(3)
    th = float(np.linalg.norm(v))
    K = hat(v)
    if th < 1e-6:
        return np.eye(3) + 0.5 * K + K @ K / 12.0
    return (
        np.eye(3)
        + 0.5 * K
        + (1.0 / (th * th) - (1.0 + np.cos(th)) / (2.0 * th * np.sin(th))) * K @ K
    )

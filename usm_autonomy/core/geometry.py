"""Rotation helpers on plain arrays (Hamilton quaternions ``(w, x, y, z)``).

``q_wb`` rotates body vectors into the world frame: ``v_w = R(q_wb) @ v_b``.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["quat_to_rot", "rot_to_quat", "quat_normalise"]

FloatArray = npt.NDArray[np.float64]


def quat_normalise(q: npt.ArrayLike) -> FloatArray:
    """Unit quaternion with non-negative scalar part; raises ValueError for a zero/NaN one."""
    a = np.asarray(q, dtype=np.float64).reshape(4)
    n = float(np.linalg.norm(a))
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"not a valid quaternion: {a}")
    a = a / n
    return -a if a[0] < 0 else a


def quat_to_rot(q: npt.ArrayLike) -> FloatArray:
    """Rotation matrix of a (normalised on the fly) quaternion ``(w, x, y, z)``."""
    w, x, y, z = quat_normalise(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rot_to_quat(R: npt.ArrayLike) -> FloatArray:
    """Quaternion ``(w, x, y, z)`` of a rotation matrix (Shepperd's method, w >= 0)."""
    m = np.asarray(R, dtype=np.float64).reshape(3, 3)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    return quat_normalise(q)

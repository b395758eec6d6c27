"""Camera-IMU time offset by cross-correlating rotation rates.

Thesis section 5.1.2, figure 5.7: the absolute rotation rate measured by the gyro and the one
predicted from the camera's board poses are the same signal shifted by the time offset (the
red curve is the gyro shifted onto the camera). Both magnitudes are resampled on one uniform
grid over their common interval, normalised, and cross-correlated; the lag of the peak, refined
by a parabola through its neighbours, is the offset. ``windowed_time_offset`` repeats that on
consecutive windows to show whether the offset is constant (sync board, figure 5.8: 5.0 ms)
or growing (a driver falling behind, figure 5.7).

Convention: ``offset_s`` = t_camera - t_imu of the same motion, so the corrected camera time
is ``t_cam - offset_s``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = [
    "TimeOffsetError",
    "TimeOffset",
    "rotation_rate_from_quaternions",
    "rotation_rate_from_rotations",
    "estimate_time_offset",
    "windowed_time_offset",
]

F64 = npt.NDArray[np.float64]


class TimeOffsetError(ValueError):
    """Signals that cannot be correlated (too short, no overlap, no motion)."""


@dataclass(frozen=True, slots=True)
class TimeOffset:
    offset_s: float  # t_camera - t_imu
    correlation: float  # normalised peak correlation in [-1, 1]
    n_samples: int  # samples on the common grid
    dt_s: float  # grid step


def _check_times(t: F64, what: str) -> None:
    if t.ndim != 1 or t.size < 4:
        raise TimeOffsetError(f"{what}: need at least 4 time stamps")
    if not np.isfinite(t).all() or not (np.diff(t) > 0).all():
        raise TimeOffsetError(f"{what}: time stamps must be finite and increasing")


def rotation_rate_from_rotations(t_s: npt.ArrayLike, r_wc: npt.ArrayLike) -> tuple[F64, F64]:
    """Rotation-rate magnitude between consecutive orientations R (M, 3, 3).

    Returns (midpoint times (M-1,), |omega| (M-1,) in rad/s): the angle of R_i^T R_{i+1}
    divided by the time step.
    """
    t = np.asarray(t_s, dtype=np.float64)
    r = np.asarray(r_wc, dtype=np.float64)
    _check_times(t, "camera")
    if r.shape != (t.size, 3, 3):
        raise TimeOffsetError(f"rotations must have shape ({t.size}, 3, 3), got {r.shape}")
    rel = np.einsum("nji,njk->nik", r[:-1], r[1:])
    cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    # arccos loses precision near 0; use atan2 of the skew part's norm and the cosine
    skew = np.stack(
        [rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]],
        axis=1,
    )
    angle = np.arctan2(0.5 * np.linalg.norm(skew, axis=1), cos)
    dt = np.diff(t)
    return 0.5 * (t[:-1] + t[1:]), angle / dt


def rotation_rate_from_quaternions(t_s: npt.ArrayLike, q_wxyz: npt.ArrayLike) -> tuple[F64, F64]:
    """As ``rotation_rate_from_rotations`` for unit quaternions (w, x, y, z), (M, 4)."""
    q = np.asarray(q_wxyz, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 4:
        raise TimeOffsetError(f"quaternions must have shape (M, 4), got {q.shape}")
    norm = np.linalg.norm(q, axis=1)
    if not (norm > 1e-9).all():
        raise TimeOffsetError("quaternions must be non-zero")
    w, x, y, z = (q / norm[:, None]).T
    r = np.empty((q.shape[0], 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - w * z)
    r[:, 0, 2] = 2 * (x * z + w * y)
    r[:, 1, 0] = 2 * (x * y + w * z)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - w * x)
    r[:, 2, 0] = 2 * (x * z - w * y)
    r[:, 2, 1] = 2 * (y * z + w * x)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return rotation_rate_from_rotations(t_s, r)


def estimate_time_offset(
    t_imu_s: npt.ArrayLike,
    omega_imu: npt.ArrayLike,
    t_cam_s: npt.ArrayLike,
    rate_cam_rad_s: npt.ArrayLike,
    max_offset_s: float = 1.0,
    dt_s: float | None = None,
) -> TimeOffset:
    """Offset t_cam - t_imu maximising the correlation of |omega_imu| and the camera rate.

    ``omega_imu`` is (N, 3) (its norm is taken) or (N,) magnitudes; ``rate_cam_rad_s`` (M,)
    magnitudes at ``t_cam_s`` (e.g. from ``rotation_rate_from_quaternions``). The grid step
    defaults to the median IMU step. Offsets are searched within +-``max_offset_s``.
    """
    ti = np.asarray(t_imu_s, dtype=np.float64)
    tc = np.asarray(t_cam_s, dtype=np.float64)
    wi = np.asarray(omega_imu, dtype=np.float64)
    rc = np.asarray(rate_cam_rad_s, dtype=np.float64)
    _check_times(ti, "IMU")
    _check_times(tc, "camera")
    if wi.ndim == 2 and wi.shape[1] == 3:
        wi = np.linalg.norm(wi, axis=1)
    if wi.shape != ti.shape or rc.shape != tc.shape:
        raise TimeOffsetError("each signal needs one value per time stamp")
    if not (np.isfinite(wi).all() and np.isfinite(rc).all()):
        raise TimeOffsetError("rates must be finite")
    if not max_offset_s > 0:
        raise TimeOffsetError(f"max_offset_s must be > 0, got {max_offset_s}")
    dt = float(np.median(np.diff(ti))) if dt_s is None else float(dt_s)
    max_lag = int(np.ceil(max_offset_s / dt))
    # The camera grid keeps max_offset_s of IMU data on both sides, so every lag compares
    # the full camera window with a full IMU segment (no shrinking overlap, no bias to 0).
    t0 = max(tc[0], ti[0] + max_lag * dt)
    t1 = min(tc[-1], ti[-1] - max_lag * dt)
    n = int(np.floor((t1 - t0) / dt)) + 1 if t1 > t0 else 0
    if n < 2 * max_lag + 8:
        raise TimeOffsetError(
            f"the camera and IMU signals overlap for {max(t1 - t0, 0.0):.3f} s beyond the "
            f"search range of +-{max_offset_s} s; record longer"
        )
    grid = t0 + dt * np.arange(n)
    b = np.interp(grid, tc, rc)
    b = b - b.mean()
    a = np.interp(t0 + dt * np.arange(-max_lag, n + max_lag), ti, wi)
    sb = float(np.sqrt(b @ b))
    if sb < 1e-12 or float(np.ptp(a)) < 1e-12:
        raise TimeOffsetError("a signal is constant: the rig must rotate during the recording")
    # c[k]: correlation of the camera at t_j with the IMU at t_j - k dt (camera late by k dt)
    lags = np.arange(-max_lag, max_lag + 1)
    c = np.empty(lags.size)
    for i, k in enumerate(lags.tolist()):
        seg = a[max_lag - k : max_lag - k + n]
        seg = seg - seg.mean()
        norm = float(np.sqrt(seg @ seg))
        c[i] = float(b @ seg) / (sb * norm) if norm > 1e-12 else 0.0
    i = int(np.argmax(c))
    frac = 0.0
    if 0 < i < c.size - 1:
        den = c[i - 1] - 2.0 * c[i] + c[i + 1]
        if den < 0:
            frac = 0.5 * (c[i - 1] - c[i + 1]) / den
    return TimeOffset(float((lags[i] + frac) * dt), float(c[i]), n, dt)


def windowed_time_offset(
    t_imu_s: npt.ArrayLike,
    omega_imu: npt.ArrayLike,
    t_cam_s: npt.ArrayLike,
    rate_cam_rad_s: npt.ArrayLike,
    window_s: float,
    max_offset_s: float = 1.0,
) -> tuple[F64, list[TimeOffset]]:
    """``estimate_time_offset`` on consecutive camera windows; returns (window centres,
    offsets). A constant offset means synchronised clocks; a growing one, a growing backlog."""
    tc = np.asarray(t_cam_s, dtype=np.float64)
    rc = np.asarray(rate_cam_rad_s, dtype=np.float64)
    _check_times(tc, "camera")
    if not window_s > 0:
        raise TimeOffsetError(f"window_s must be > 0, got {window_s}")
    centres: list[float] = []
    out: list[TimeOffset] = []
    start = tc[0]
    while start + window_s <= tc[-1] + 1e-9:
        sel = (tc >= start) & (tc < start + window_s)
        if sel.sum() >= 4:
            try:
                out.append(estimate_time_offset(t_imu_s, omega_imu, tc[sel], rc[sel], max_offset_s))
                centres.append(start + 0.5 * window_s)
            except TimeOffsetError:
                pass
        start += window_s
    if not out:
        raise TimeOffsetError(f"no window of {window_s} s could be correlated")
    return np.asarray(centres), out

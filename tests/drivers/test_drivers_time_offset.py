"""Camera-IMU time offset by correlating rotation rates, on synthetic shifted signals."""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.drivers.calibration.time_offset import (
    TimeOffsetError,
    estimate_time_offset,
    rotation_rate_from_quaternions,
    windowed_time_offset,
)


def _omega(t: np.ndarray) -> np.ndarray:
    """A smooth, non-periodic-looking body rate (rad/s)."""
    return np.stack(
        [
            0.5 * np.sin(0.7 * t) + 0.3 * np.sin(2.3 * t + 1.0),
            0.4 * np.sin(1.1 * t + 0.5) + 0.2 * np.sin(3.7 * t),
            0.3 * np.sin(0.45 * t + 2.0) + 0.25 * np.sin(5.1 * t + 2.0),
        ],
        axis=1,
    )


def _euler(t: np.ndarray) -> tuple[np.ndarray, ...]:
    """ZYX Euler angles (roll, pitch, yaw) and their rates for a smooth motion."""
    phi = 0.4 * np.sin(0.9 * t) + 0.1 * np.sin(3.1 * t)
    theta = 0.3 * np.sin(0.6 * t + 1.0) + 0.1 * np.sin(2.7 * t)
    psi = 0.8 * np.sin(0.35 * t) + 0.2 * np.sin(1.9 * t + 0.3)
    dphi = 0.36 * np.cos(0.9 * t) + 0.31 * np.cos(3.1 * t)
    dtheta = 0.18 * np.cos(0.6 * t + 1.0) + 0.27 * np.cos(2.7 * t)
    dpsi = 0.28 * np.cos(0.35 * t) + 0.38 * np.cos(1.9 * t + 0.3)
    return phi, theta, psi, dphi, dtheta, dpsi


def _body_rate(t: np.ndarray) -> np.ndarray:
    phi, theta, _, dphi, dtheta, dpsi = _euler(t)
    p = dphi - dpsi * np.sin(theta)
    q = dtheta * np.cos(phi) + dpsi * np.cos(theta) * np.sin(phi)
    r = -dtheta * np.sin(phi) + dpsi * np.cos(theta) * np.cos(phi)
    return np.stack([p, q, r], axis=1)


def _quaternions(t: np.ndarray) -> np.ndarray:
    phi, theta, psi = _euler(t)[:3]
    cr, sr = np.cos(phi / 2), np.sin(phi / 2)
    cp, sp = np.cos(theta / 2), np.sin(theta / 2)
    cy, sy = np.cos(psi / 2), np.sin(psi / 2)
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=1,
    )


def test_recovers_a_synthetic_shift_from_rates() -> None:
    rng = np.random.default_rng(0)
    ti = np.arange(0.0, 60.0, 1 / 125.0)
    gyro = _omega(ti) + rng.normal(0, 0.01, (ti.size, 3))
    for shift in (0.0317, -0.12, 0.005):
        tc = np.arange(1.0, 59.0, 1 / 20.8)
        rate = np.linalg.norm(_omega(tc - shift), axis=1)
        res = estimate_time_offset(ti, gyro, tc, rate, max_offset_s=0.5)
        assert res.offset_s == pytest.approx(shift, abs=5e-4)
        assert res.correlation > 0.95


def test_recovers_a_shift_from_camera_poses() -> None:
    ti = np.arange(0.0, 40.0, 1 / 125.0)
    shift = 0.05
    t_true = np.arange(0.5, 39.5, 1 / 20.8)
    q = _quaternions(t_true)
    t_stamped = t_true + shift  # camera stamps late by 50 ms
    tm, rate = rotation_rate_from_quaternions(t_stamped, q)
    res = estimate_time_offset(ti, _body_rate(ti), tm, rate, max_offset_s=0.3)
    # rates from finite differences of poses at 20.8 Hz, stamped at the midpoints
    assert res.offset_s == pytest.approx(shift, abs=1e-3)


def test_windowed_offset_shows_a_growing_backlog() -> None:
    """Figure 5.7: a driver slower than the IMU stamps later and later."""
    ti = np.arange(0.0, 90.0, 1 / 125.0)
    tc = np.arange(1.0, 89.0, 1 / 20.8)
    drift = 0.002 * (tc - tc[0])  # 2 ms more lag per second
    rate = np.linalg.norm(_omega(tc - drift), axis=1)
    centres, offs = windowed_time_offset(ti, _omega(ti), tc, rate, window_s=20.0, max_offset_s=0.5)
    values = np.array([o.offset_s for o in offs])
    assert len(values) >= 3 and (np.diff(values) > 0.02).all()
    assert values[0] == pytest.approx(0.002 * (centres[0] - tc[0]), abs=0.01)


def test_bad_input() -> None:
    ti = np.arange(0.0, 10.0, 0.01)
    with pytest.raises(TimeOffsetError, match="constant"):
        estimate_time_offset(ti, np.ones((ti.size, 3)), ti, np.ones(ti.size), 0.5)
    with pytest.raises(TimeOffsetError, match="overlap"):
        estimate_time_offset(ti, _omega(ti), ti + 100.0, np.ones(ti.size), 0.5)
    with pytest.raises(TimeOffsetError, match="increasing"):
        estimate_time_offset(ti[::-1], _omega(ti), ti, np.ones(ti.size), 0.5)
    with pytest.raises(TimeOffsetError, match="one value per"):
        estimate_time_offset(ti, _omega(ti)[:10], ti, np.ones(ti.size), 0.5)

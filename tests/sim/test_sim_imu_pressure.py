"""IMU model of eqs. (4.1)-(4.3) (Allan deviation) and the pressure model of eq. (4.5)."""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.config.schema import DepthSection
from usm_autonomy.sim.imu_model import ImuNoise, ImuSimulator, specific_force, static_imu
from usm_autonomy.sim.pressure_model import G0, PressureModel
from usm_autonomy.sim.scenarios import ImuModelSection, PressureModelSection

RATE = 125.0


def overlapping_allan_variance(x: np.ndarray, rate: float, ms: np.ndarray) -> np.ndarray:
    """Overlapping Allan variance of rate samples x (N, C) at cluster sizes ms (independent)."""
    theta = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)]) / rate
    n = theta.shape[0]
    out = []
    for m in ms:
        d = theta[2 * m :] - 2.0 * theta[m : n - m] + theta[: n - 2 * m]
        out.append((d**2).sum(axis=0) / (2.0 * (m / rate) ** 2 * (n - 2 * m)))
    return np.asarray(out)


def noise_parameters(x: np.ndarray, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """(white-noise density, bias random walk) per channel, read off the Allan deviation as in
    section 4.2.1: the -1/2 slope at tau = 1 s, the +1/2 slope fitted where it dominates."""
    ms = np.unique(np.logspace(0, np.log10(x.shape[0] / 8), 60).astype(int))
    taus = ms / rate
    av = overlapping_allan_variance(x, rate, ms)
    i1 = int(np.argmin(np.abs(taus - 1.0)))
    n_est = np.sqrt(av[i1] * taus[i1])
    sel = (taus >= 30.0) & (taus <= 450.0)
    k2 = 3.0 * ((av[sel] - n_est**2 / taus[sel, None]) / taus[sel, None]).mean(axis=0)
    return n_est, np.sqrt(np.maximum(k2, 0.0))


def _estimate(hours: int, seed: int) -> tuple[float, float, float, float]:
    sec = ImuModelSection()
    xs = []
    for h in range(hours):
        b = static_imu(sec, RATE, 3600.0, seed=seed + h)
        xs.append(np.concatenate([b.omega_rad_s, b.accel_m_s2 - b.accel_m_s2.mean(0)], axis=1))
    ests = [noise_parameters(x, RATE) for x in xs]
    n = np.mean([e[0] for e in ests], axis=0)
    k = np.sqrt(np.mean([e[1] ** 2 for e in ests], axis=0))
    return (float(n[:3].mean()), float(n[3:].mean()), float(np.sqrt((k[:3] ** 2).mean())),
            float(np.sqrt((k[3:] ** 2).mean())))


def test_allan_deviation_of_a_static_hour_recovers_table_4_2() -> None:
    sec = ImuModelSection()
    ng, na, kg, ka = _estimate(1, seed=7)
    assert ng == pytest.approx(sec.gyro_noise_density, rel=0.10)
    assert na == pytest.approx(sec.accel_noise_density, rel=0.10)
    # one hour pins the random walks only to ~7 % (1 sigma, 3 axes pooled): a 3-sigma band
    assert kg == pytest.approx(sec.gyro_bias_random_walk, rel=0.20)
    assert ka == pytest.approx(sec.accel_bias_random_walk, rel=0.20)


@pytest.mark.slow
def test_allan_deviation_of_four_static_hours_recovers_random_walks_within_10_percent() -> None:
    sec = ImuModelSection()  # the thesis recorded 4 h (section 4.2.3)
    ng, na, kg, ka = _estimate(4, seed=11)
    assert ng == pytest.approx(sec.gyro_noise_density, rel=0.05)
    assert na == pytest.approx(sec.accel_noise_density, rel=0.05)
    assert kg == pytest.approx(sec.gyro_bias_random_walk, rel=0.10)
    assert ka == pytest.approx(sec.accel_bias_random_walk, rel=0.10)


def test_static_imu_reads_gravity_up_and_biases_walk() -> None:
    b = static_imu(ImuModelSection(), RATE, 60.0, seed=1)
    assert b.accel_m_s2.mean(0) == pytest.approx([0.0, 0.0, -9.81], abs=0.01)
    assert np.abs(b.omega_rad_s.mean(0)).max() < 5e-4
    assert not np.allclose(b.gyro_bias[0], b.gyro_bias[-1])
    assert b.omega_rad_s.shape == (int(60 * RATE), 3)


def test_specific_force_of_eq_4_2() -> None:
    # body pitched nose-up 90 deg about y: gravity shows on the body x axis
    c = np.cos(np.pi / 2)
    R = np.array([[[c, 0, 1.0], [0, 1, 0], [-1.0, 0, c]]])
    f = specific_force(R, np.array([[0.0, 0.0, 0.0]]), 9.81)
    assert f[0] == pytest.approx([9.81, 0.0, 0.0], abs=1e-9)
    f = specific_force(np.eye(3)[None], np.array([[1.0, 2.0, 3.0]]), 9.81)
    assert f[0] == pytest.approx([1.0, 2.0, 3.0 - 9.81])


def test_lowpass_attenuates_above_16_hz_and_passes_slow_motion() -> None:
    noise = ImuNoise(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, RATE)
    t = np.arange(2000) / RATE
    for hz, lo, hi in ((2.0, 0.97, 1.03), (40.0, 0.0, 0.3)):
        sim = ImuSimulator(noise, np.random.default_rng(0), 16.0)
        w = np.column_stack([np.sin(2 * np.pi * hz * t), 0 * t, 0 * t])
        out = sim.measure(t, w, np.zeros_like(w)).omega_rad_s[500:, 0]
        assert lo <= np.abs(out).max() <= hi
    with pytest.raises(ValueError, match="lowpass_hz"):
        ImuSimulator(noise, np.random.default_rng(0), 70.0)


def test_pressure_voltage_maps_back_to_depth_with_configured_noise() -> None:
    sec = PressureModelSection(noise_pa=100.0)
    cal = DepthSection()
    pm = PressureModel(sec, cal, 1025.0, np.random.default_rng(3))
    depth = np.full(20000, 12.0)
    v = pm.voltage(depth)
    d = cal.slope_m_per_v * v + cal.offset_m  # section 4.3.3 calibration
    assert d.mean() == pytest.approx(12.0, abs=0.002)
    assert d.std() == pytest.approx(100.0 / (1025.0 * G0), rel=0.05)
    assert pm.voltage(np.array([0.0]))[0] == pytest.approx(14.29 / 8.86, abs=0.01)
    assert pm.voltage(np.array([200.0]))[0] == pytest.approx(4.5)  # PX3 saturates

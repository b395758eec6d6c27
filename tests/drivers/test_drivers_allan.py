"""Allan deviation and the noise parameters of section 4.2.3 on signals with known noise."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from usm_autonomy.drivers.calibration.allan import (
    TABLE_4_2,
    AllanError,
    analyse_imu,
    compare_with_table_4_2,
    overlapping_allan_deviation,
    plot_allan,
)


def _imu(seconds: float, fs: float, n_white: float, k_rw: float, seed: int = 1) -> tuple:
    rng = np.random.default_rng(seed)
    n = int(seconds * fs)
    white = rng.normal(0.0, n_white * np.sqrt(fs), (n, 3))  # N = sigma / sqrt(fs)
    walk = np.cumsum(rng.normal(0.0, k_rw / np.sqrt(fs), (n, 3)), axis=0)  # AD = K sqrt(tau/3)
    return np.arange(n) / fs, white + walk + 0.01  # a constant bias changes nothing


def test_white_noise_allan_deviation_is_sigma_over_sqrt_tau() -> None:
    rng = np.random.default_rng(0)
    fs, sigma = 100.0, 0.5
    tau, adev = overlapping_allan_deviation(rng.normal(0, sigma, 200_000), fs)
    assert tau[0] == pytest.approx(1 / fs)
    expected = sigma / np.sqrt(fs * tau)
    short = tau < 10
    np.testing.assert_allclose(adev[short], expected[short], rtol=0.05)


def test_parameters_recovered_from_known_noise(tmp_path: Path) -> None:
    fs = 125.0
    t, gyro = _imu(3000, fs, 1e-3, 1e-4, seed=1)
    _, acc = _imu(3000, fs, 1e-2, 1e-3, seed=2)
    res = analyse_imu(t, gyro, acc)
    assert sorted(res) == ["ax", "ay", "az", "gx", "gy", "gz"]
    for name, r in res.items():
        scale = 1.0 if name.startswith("g") else 10.0
        assert r.fs_hz == pytest.approx(fs)
        assert r.white_noise == pytest.approx(1e-3 * scale, rel=0.05)
        assert r.random_walk == pytest.approx(1e-4 * scale, rel=0.35)
        # the minimum lies between the two regimes, near tau = sqrt(3) N / K ~ 17 s
        assert 3 < r.tau_bias_instability_s < 80
        assert r.bias_instability < r.white_noise  # below the white-noise line at 1 s
    rows = compare_with_table_4_2(res)
    gx = next(row for row in rows if row["channel"] == "gx")
    assert gx["table_white_noise"] == TABLE_4_2["gyro"]["white_noise"]
    assert gx["white_ratio"] == pytest.approx(res["gx"].white_noise / 4e-5)
    png = plot_allan(res, tmp_path / "allan.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_short_log_has_no_random_walk_estimate() -> None:
    t, gyro = _imu(20, 125.0, 1e-3, 0.0)
    r = analyse_imu(t, gyro)["gx"]
    assert np.isnan(r.random_walk)
    assert r.white_noise == pytest.approx(1e-3, rel=0.1)


def test_bad_input_is_rejected() -> None:
    t, gyro = _imu(10, 125.0, 1e-3, 0.0)
    t_bad = t.copy()
    t_bad[100] = t_bad[99]
    with pytest.raises(AllanError, match="increase"):
        analyse_imu(t_bad, gyro)
    t_gap = t.copy()
    t_gap[500:] += 1.0
    with pytest.raises(AllanError, match="uniform"):
        analyse_imu(t_gap, gyro)
    with pytest.raises(AllanError, match="shape"):
        analyse_imu(t, gyro[:, :2])
    with pytest.raises(AllanError, match="8 samples"):
        overlapping_allan_deviation(np.zeros(3), 1.0)
    with pytest.raises(AllanError, match="positive"):
        analyse_imu(t, np.zeros_like(gyro))

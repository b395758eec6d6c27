"""AUX voltage -> depth (section 4.3.3) and the least-squares calibration fit."""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.config.schema import DepthSection
from usm_autonomy.drivers.depth import (
    DepthCalibration,
    DepthCalibrationError,
    fit_depth_calibration,
)


def test_default_is_the_thesis_line() -> None:
    cal = DepthCalibration()
    assert cal.depth_m(2.0) == pytest.approx(8.86 * 2.0 - 14.29)
    assert cal.voltage_v(cal.depth_m(1.7)) == pytest.approx(1.7)
    assert DepthCalibration.from_section(DepthSection(slope_m_per_v=9.0, offset_m=-15.0)).depth_m(
        2.0
    ) == pytest.approx(3.0)
    np.testing.assert_allclose(cal.depth_m_array([1.0, 2.0]), [8.86 - 14.29, 17.72 - 14.29])


def test_fit_recovers_a_known_line() -> None:
    rng = np.random.default_rng(3)
    v = np.linspace(1.6, 4.3, 40)
    d = 8.86 * v - 14.29 + rng.normal(0, 0.01, v.size)
    fit = fit_depth_calibration(v, d)
    assert fit.slope_m_per_v == pytest.approx(8.86, abs=0.02)
    assert fit.offset_m == pytest.approx(-14.29, abs=0.05)
    assert 0.9999 < fit.r2 <= 1.0
    assert fit.n == 40 and fit.residual_std_m == pytest.approx(0.01, rel=0.3)
    exact = fit_depth_calibration([1.0, 2.0, 3.0], [1.0, 3.0, 5.0])
    assert (exact.slope_m_per_v, exact.offset_m, exact.r2) == pytest.approx((2.0, -1.0, 1.0))
    assert exact.calibration.depth_m(4.0) == pytest.approx(7.0)


@pytest.mark.parametrize(
    ("v", "d", "match"),
    [
        ([1.0], [2.0], "at least 2"),
        ([1.0, 1.0, 1.0], [1.0, 2.0, 3.0], "equal"),
        ([1.0, np.nan], [1.0, 2.0], "finite"),
        ([1.0, 2.0], [1.0], "voltages but"),
    ],
)
def test_fit_rejects_bad_data(v: list[float], d: list[float], match: str) -> None:
    with pytest.raises(DepthCalibrationError, match=match):
        fit_depth_calibration(v, d)
    with pytest.raises(ValueError):  # a ValueError subclass
        fit_depth_calibration(v, d)

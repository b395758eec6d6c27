"""Metrics of the simulation tests."""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.control.metrics import (
    ErrorStats,
    TrackLog,
    compute_metrics,
    format_metrics,
    overshoot,
    path_errors,
)
from usm_autonomy.control.path import SplinePath


def test_overshoot() -> None:
    assert overshoot(np.array([2.0, 1.0, 0.5, 0.1, 0.01])) == 0.0
    assert overshoot(np.array([2.0, 1.0, -0.05, -0.2, -0.1, 0.0])) == pytest.approx(0.2)
    assert overshoot(np.array([-1.0, 0.3, 0.1])) == pytest.approx(0.3)


def test_path_errors_sign_conventions() -> None:
    line = SplinePath([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    pts = np.array([[1.0, 0.5, 0.0], [2.0, -0.25, 0.3], [12.0, 0.1, 0.0]])
    s, e = path_errors(line, pts)
    np.testing.assert_allclose(s, [1.0, 2.0, 12.0], atol=1e-9)  # past the end: extension
    np.testing.assert_allclose(e[:, 1], [0.5, -0.25, 0.1], atol=1e-9)  # starboard positive
    np.testing.assert_allclose(e[:, 2], [0.0, 0.3, 0.0], atol=1e-9)  # down positive


def test_error_stats_and_table() -> None:
    err = np.array([1.0, -1.0, 0.2, -0.1])
    st = ErrorStats.of(err, np.array([False, False, True, True]))
    assert st.max == 1.0 and st.ss_max == pytest.approx(0.2)
    assert st.ss_bias == pytest.approx(0.05) and st.rms == pytest.approx(np.sqrt(0.5125))
    line = SplinePath([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    n = 50
    t = np.linspace(0.0, 4.9, n)
    pb = np.c_[t, 0.1 * np.exp(-t), np.zeros(n)]
    log = TrackLog(t, pb, pb + [1.0, 0.0, 0.0], pb - [1.0, 0.0, 0.0], np.zeros(n), np.zeros(n),
                   np.zeros(n), np.zeros(n), np.zeros((n, 2)), np.zeros((n, 2, 3)) + pb[:, None],
                   np.zeros((n, 2)))
    m = compute_metrics(line, log, 2.0)
    assert m.base.cross.max == pytest.approx(0.1)
    assert m.base.cross.ss_max == pytest.approx(0.1 * np.exp(-t[t >= 2.0][0]))
    assert m.full_body_ss_max_m == pytest.approx(m.base.cross.ss_max)
    text = format_metrics(m, "demo")
    assert text.splitlines()[0] == "demo" and "overshoot" in text

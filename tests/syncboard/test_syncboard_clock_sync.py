"""Clock offset/drift estimation from NTP-style exchanges, on synthetic exchanges with a known
board clock (offset, drift, asymmetric jitter, outliers)."""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.drivers.syncboard.clock_sync import (
    ClockModel,
    ClockSyncError,
    ClockSyncEstimator,
    SyncExchange,
    fit_clock_model,
)

EPOCH_NS = 1_700_000_000_000_000_000  # a Unix-epoch host clock


class TrueClock:
    """board_us(h) = b0 + (h - h0) * (1 + drift) / 1000."""

    def __init__(self, h0_ns: int, b0_us: int, drift_ppm: float) -> None:
        self.h0, self.b0, self.d = h0_ns, b0_us, drift_ppm * 1e-6

    def board_us(self, h_ns: int) -> int:
        return self.b0 + int((h_ns - self.h0) * (1 + self.d) // 1000)

    def host_ns(self, b_us: int) -> int:
        return self.h0 + round((b_us - self.b0) * 1000 / (1 + self.d))


def exchanges(
    clock: TrueClock,
    n: int,
    period_ns: int,
    jitter_ns: float,
    seed: int,
    base_delay_ns: int = 50_000,
    outlier_every: int = 0,
) -> list[SyncExchange]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        t1 = clock.h0 + 1_000_000 + i * period_ns
        up = base_delay_ns + rng.uniform(0, jitter_ns)
        down = base_delay_ns + rng.uniform(0, jitter_ns)
        if outlier_every and i % outlier_every == 0:
            up += 30_000_000  # a 30 ms stall on one path
        t2 = clock.board_us(t1 + int(up))
        t3 = t2 + int(rng.integers(5, 40))  # board processing, us
        t4 = clock.host_ns(t3) + int(down)
        out.append(SyncExchange(t1, t2, t3, t4))
    return out


def true_error_ns(model: ClockModel, clock: TrueClock, b_us: int) -> int:
    return model.board_to_host_ns(b_us) - clock.host_ns(b_us)


def test_exchange_quantities() -> None:
    ex = SyncExchange(t1_host_ns=1_000_000, t2_board_us=500, t3_board_us=510, t4_host_ns=1_030_000)
    assert ex.rtt_ns == 30_000 - 10_000
    # host - board at the midpoint: ((1e6 + 1.03e6) - 1000 * 1010) / 2
    assert ex.offset_ns == 510_000
    assert ex.board_mid_us == 505.0


def test_malformed_exchanges_are_rejected() -> None:
    with pytest.raises(ClockSyncError, match="before the request was sent"):
        SyncExchange(10, 0, 1, 9)
    with pytest.raises(ClockSyncError, match="board sent before it received"):
        SyncExchange(10, 5, 4, 20)
    est = ClockSyncEstimator(min_samples=4)
    with pytest.raises(ClockSyncError, match="0 time-sync exchanges, need at least 4"):
        est.estimate()
    with pytest.raises(ClockSyncError, match="no usable time-sync exchanges"):
        fit_clock_model([])
    with pytest.raises(ClockSyncError, match="exchanges_per_segment"):
        fit_clock_model(
            exchanges(TrueClock(EPOCH_NS, 0, 0), 5, 10**6, 0, 1), exchanges_per_segment=1
        )
    # an exchange with a round trip shorter than the board's own processing is dropped
    bad = SyncExchange(EPOCH_NS, 0, 1000, EPOCH_NS + 10_000)
    assert bad.rtt_ns < 0
    with pytest.raises(ClockSyncError, match="no usable"):
        fit_clock_model([bad])
    with pytest.raises(ClockSyncError, match="window"):
        ClockSyncEstimator(window=2, min_samples=4)


def test_constant_offset_with_2ms_jitter_is_within_0_1ms() -> None:
    clock = TrueClock(EPOCH_NS, 123_456_789, 0.0)
    ex = exchanges(clock, 200, 5_000_000, 2e6, seed=1)
    model = fit_clock_model(ex)
    assert not model.drift_fitted
    for b in (ex[0].t2_board_us, ex[-1].t3_board_us):
        assert abs(true_error_ns(model, clock, b)) < 100_000
    assert model.n_used == 200


def test_drift_is_estimated_over_a_long_window() -> None:
    clock = TrueClock(EPOCH_NS, 5_000_000, 40.0)
    ex = exchanges(clock, 240, 250_000_000, 2e6, seed=2)  # one minute at 4 Hz
    model = fit_clock_model(ex)
    assert model.drift_fitted
    assert model.drift_ppm == pytest.approx(40.0, abs=8.0)
    for b in (ex[0].t2_board_us, ex[120].t2_board_us, ex[-1].t3_board_us):
        assert abs(true_error_ns(model, clock, b)) < 100_000
    # extrapolating 10 s past the last exchange stays well inside a millisecond
    b_future = ex[-1].t3_board_us + 10_000_000
    assert abs(true_error_ns(model, clock, b_future)) < 200_000


def test_outliers_and_stalls_are_rejected() -> None:
    clock = TrueClock(EPOCH_NS, 0, -25.0)
    ex = exchanges(clock, 150, 20_000_000, 1e6, seed=3, outlier_every=3)
    model = fit_clock_model(ex)
    assert model.rtt_min_ns < 2_000_000  # the stalled exchanges (> 30 ms) never bind
    for b in (ex[0].t2_board_us, ex[-1].t3_board_us):
        assert abs(true_error_ns(model, clock, b)) < 100_000
    # the same exchanges without the stalled ones give nearly the same answer
    clean = fit_clock_model([e for i, e in enumerate(ex) if i % 3])
    assert (
        abs(clean.board_to_host_ns(ex[-1].t3_board_us) - model.board_to_host_ns(ex[-1].t3_board_us))
        < 50_000
    )


def test_epoch_sized_host_times_keep_nanosecond_precision() -> None:
    clock = TrueClock(EPOCH_NS + 987_654_321, 42, 0.0)
    ex = [
        SyncExchange(t1, clock.board_us(t1 + 10_000), clock.board_us(t1 + 10_000), t4)
        for t1, t4 in (
            (EPOCH_NS + 10**9 + k * 10**7, EPOCH_NS + 10**9 + k * 10**7 + 20_000) for k in range(10)
        )
    ]
    model = fit_clock_model(ex)
    err = [true_error_ns(model, clock, e.t2_board_us) for e in ex]
    assert max(abs(x) for x in err) <= 1_000  # only the board's 1 us quantisation remains


def test_array_mapping_matches_scalar_mapping() -> None:
    clock = TrueClock(EPOCH_NS, 1_000, 30.0)
    model = fit_clock_model(exchanges(clock, 200, 100_000_000, 5e5, seed=4))
    b = np.array([1_000, 5_000_000, 20_000_000, 40_000_000], dtype=np.int64)
    arr = model.board_to_host_ns(b)
    assert arr.dtype == np.int64
    assert list(arr) == [model.board_to_host_ns(int(x)) for x in b]
    for x in b:
        h = model.board_to_host_ns(int(x))
        assert abs(model.host_to_board_us(h) - int(x)) <= 1


def test_estimator_window_and_reset() -> None:
    clock = TrueClock(EPOCH_NS, 0, 0.0)
    est = ClockSyncEstimator(window=64)
    for e in exchanges(clock, 100, 10_000_000, 1e6, seed=5):
        est.add(e)
    assert est.n_exchanges == 64
    assert est.ready
    model = est.estimate()
    assert model.n_window == 64
    assert abs(true_error_ns(model, clock, 500_000)) < 150_000
    est.reset()
    assert not est.ready
    est.add_times(EPOCH_NS, 10, 11, EPOCH_NS + 50_000)
    assert est.n_exchanges == 1
    with pytest.raises(ClockSyncError):
        est.add_times(EPOCH_NS, 10, 9, EPOCH_NS + 1)

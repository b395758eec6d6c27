"""Board -> host clock mapping from NTP-style exchanges (thesis section 5.1.1, fig. 5.4).

The host sends t1 (host clock, ns); the board stamps t2 on reception and t3 on transmission
(board clock, us); the host stamps t4 on reception. Per exchange (NTP, RFC 5905 eq. for
offset and delay, with the offset taken host minus board)::

    rtt    = (t4 - t1) - (t3 - t2)
    offset = ((t1 + t4) - (t2 + t3)) / 2          # host time minus board time

The offset error of one exchange is half the difference of its two one-way delays; since both
are >= 0, the true offset lies in ``[offset - rtt/2, offset + rtt/2]``. The estimator keeps a
window of exchanges and takes the centre of the tightest of these bounds (the largest lower and
the smallest upper bound): its error is set by the smallest one-way delays in the window, not
by their spread, and exchanges with a long round trip (network stalls, scheduling hiccups) give
loose bounds that never bind: that is the outlier rejection, in the spirit of NTP's minimum-
delay filter. With drift the window is split into time segments; the band centres of the
segments are fitted by a weighted line whose slope is the board clock's drift (used once the
window spans a few seconds; shorter windows take the offset as constant, since a slope fitted
over a second of jittery exchanges costs more than the drift it would correct).

All times are integers (ns or us); large epochs are subtracted as integers before any float
arithmetic, so Unix-epoch host clocks keep nanosecond precision.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import overload

import numpy as np
import numpy.typing as npt

__all__ = [
    "ClockSyncError",
    "SyncExchange",
    "ClockModel",
    "fit_clock_model",
    "ClockSyncEstimator",
]

_RTT_TOLERANCE_NS = 2_000  # board stamps are 1 us quanta: allow a slightly negative round trip
_WIDTH_FLOOR_NS = 1_000.0


class ClockSyncError(ValueError):
    """Malformed exchange times, or too few exchanges to estimate the clock."""


@dataclass(frozen=True, slots=True)
class SyncExchange:
    """One request/reply: t1/t4 host clock [ns], t2/t3 board clock [us]."""

    t1_host_ns: int
    t2_board_us: int
    t3_board_us: int
    t4_host_ns: int

    def __post_init__(self) -> None:
        if self.t4_host_ns < self.t1_host_ns:
            raise ClockSyncError(
                f"reply received before the request was sent (t4 {self.t4_host_ns} < "
                f"t1 {self.t1_host_ns})"
            )
        if self.t3_board_us < self.t2_board_us:
            raise ClockSyncError(
                f"board sent before it received (t3 {self.t3_board_us} < t2 {self.t2_board_us})"
            )

    @property
    def rtt_ns(self) -> int:
        """Network round trip: total time minus the board's processing time."""
        return (self.t4_host_ns - self.t1_host_ns) - 1000 * (self.t3_board_us - self.t2_board_us)

    @property
    def offset_ns(self) -> int:
        """Host time minus board time at the exchange midpoint (rounded down to 1 ns)."""
        host_sum = self.t1_host_ns + self.t4_host_ns
        return (host_sum - 1000 * (self.t2_board_us + self.t3_board_us)) // 2

    @property
    def board_mid_us(self) -> float:
        return 0.5 * (self.t2_board_us + self.t3_board_us)


@dataclass(frozen=True, slots=True)
class ClockModel:
    """host_ns = 1000 * board_us + offset_ns + slope * (board_us - board_ref_us)."""

    board_ref_us: int
    offset_ns: int
    slope: float  # ns of offset change per us of board time (= -drift, to first order)
    n_used: int
    n_window: int
    rtt_min_ns: int
    residual_rms_ns: float
    drift_fitted: bool

    @property
    def drift_ppm(self) -> float:
        """Board clock rate relative to the host clock, minus one, in ppm (positive: fast)."""
        return (1000.0 / (1000.0 + self.slope) - 1.0) * 1e6

    @overload
    def board_to_host_ns(self, t_board_us: int) -> int: ...

    @overload
    def board_to_host_ns(self, t_board_us: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]: ...

    def board_to_host_ns(
        self, t_board_us: int | npt.NDArray[np.int64]
    ) -> int | npt.NDArray[np.int64]:
        """Host time [ns] of a board timestamp [us] (a scalar int or an int64 array)."""
        if isinstance(t_board_us, np.ndarray):
            b = t_board_us.astype(np.int64)
            corr = np.rint(self.slope * (b - self.board_ref_us).astype(np.float64))
            return b * 1000 + self.offset_ns + corr.astype(np.int64)
        b_int = int(t_board_us)
        return b_int * 1000 + self.offset_ns + round(self.slope * (b_int - self.board_ref_us))

    def host_to_board_us(self, t_host_ns: int) -> int:
        """Board time [us] at a host time [ns] (the inverse map, rounded to 1 us)."""
        rel = int(t_host_ns) - self.offset_ns - 1000 * self.board_ref_us
        return self.board_ref_us + round(rel / (1000.0 + self.slope))


def _band_centre(
    t: npt.NDArray[np.float64],
    lo: npt.NDArray[np.float64],
    up: npt.NDArray[np.float64],
    b: float,
) -> tuple[float, float, float]:
    """Centre of the band that bounds the detrended offsets of one group of exchanges:
    returns (intercept at t = 0, band width, time of the binding exchanges)."""
    lo_d = lo - b * t
    up_d = up - b * t
    i = int(np.argmax(lo_d))
    j = int(np.argmin(up_d))
    return 0.5 * (lo_d[i] + up_d[j]), up_d[j] - lo_d[i], 0.5 * (t[i] + t[j])


def fit_clock_model(
    exchanges: list[SyncExchange] | tuple[SyncExchange, ...],
    *,
    min_span_for_drift_us: int = 3_000_000,
    exchanges_per_segment: int = 20,
    drift_significance: float = 0.0,
    max_abs_drift_ppm: float = 500.0,
) -> ClockModel:
    """Board -> host clock model from exchanges, by their error bounds.

    Both one-way delays are >= 0, so each exchange bounds the true offset at its midpoint:
    ``offset - rtt/2 <= true offset <= offset + rtt/2``. The estimate is the centre of the
    tightest bounds: the largest lower and the smallest upper bound (error ~ the minimum one-way
    delay jitter, shrinking as 1/n). Exchanges with a large round trip (network stalls,
    scheduling hiccups) give loose bounds that never bind, which is the outlier rejection.
    With drift, the window is cut into time segments of ``exchanges_per_segment``; each segment
    gives a band centre after removing the current slope, and a weighted least-squares line
    through the centres (weights 1/width^2) corrects the slope, iterated to convergence. The
    line is used if the exchanges span ``min_span_for_drift_us``, there are >= 3 segments, the
    slope exceeds ``drift_significance`` standard errors (default 0: no test; a test that
    flips between line and constant makes the map jump by drift x half the window) and stays
    within ``max_abs_drift_ppm``; otherwise the offset is taken constant over the window.
    Exchanges with a negative round trip (inconsistent stamps) are dropped.
    """
    if exchanges_per_segment < 2:
        raise ClockSyncError(f"exchanges_per_segment {exchanges_per_segment} must be >= 2")
    ex = [e for e in exchanges if e.rtt_ns >= -_RTT_TOLERANCE_NS]
    n = len(ex)
    if n == 0:
        raise ClockSyncError("no usable time-sync exchanges to fit")
    ex.sort(key=lambda e: e.t2_board_us)
    off0 = ex[0].offset_ns
    mid0 = ex[0].t2_board_us
    off = np.array([e.offset_ns - off0 for e in ex], dtype=np.float64)
    half = 0.5 * np.maximum(np.array([e.rtt_ns for e in ex], dtype=np.float64), 0.0)
    t = np.array([e.board_mid_us - mid0 for e in ex], dtype=np.float64)
    lo, up = off - half, off + half
    t_ref = float(np.mean(t))
    tc = t - t_ref

    n_seg = n // exchanges_per_segment
    drift_fitted = float(t[-1] - t[0]) >= min_span_for_drift_us and n_seg >= 3
    b = 0.0
    a, _, _ = _band_centre(tc, lo, up, 0.0)
    if drift_fitted:
        segs = np.array_split(np.arange(n), n_seg)
        se = math.inf
        for _ in range(8):
            cs = np.array([_band_centre(tc[s], lo[s], up[s], b) for s in segs])
            y, wid, ts = cs[:, 0], cs[:, 1], cs[:, 2]
            w = 1.0 / np.maximum(np.abs(wid), _WIDTH_FLOOR_NS) ** 2
            sw = float(np.sum(w))
            tw = float(np.dot(w, ts) / sw)
            yw = float(np.dot(w, y) / sw)
            sxx = float(np.dot(w, (ts - tw) ** 2))
            if sxx <= 0:
                break
            db = float(np.dot(w, (ts - tw) * (y - yw)) / sxx)
            b += db
            a = yw - db * tw
            r = y - (yw + db * (ts - tw))
            se = math.sqrt(float(np.dot(w, r * r)) / max(len(segs) - 2, 1) / sxx)
            if abs(db) < 1e-9:
                break
        if not (abs(b) > drift_significance * se and abs(b) * 1e3 <= max_abs_drift_ppm):
            drift_fitted = False
            b = 0.0
            a, _, _ = _band_centre(tc, lo, up, 0.0)
    r_mid = off - (a + b * tc)
    ref = round(t_ref)
    return ClockModel(
        board_ref_us=mid0 + ref,
        offset_ns=off0 + round(a + b * (ref - t_ref)),
        slope=b,
        n_used=n,
        n_window=len(exchanges),
        rtt_min_ns=int(2 * float(np.min(half))),
        residual_rms_ns=float(np.sqrt(np.mean(r_mid * r_mid))),
        drift_fitted=drift_fitted,
    )


class ClockSyncEstimator:
    """Keeps a window of exchanges and fits the clock model on demand."""

    def __init__(
        self,
        window: int = 256,
        *,
        min_samples: int = 4,
        min_span_for_drift_us: int = 3_000_000,
        exchanges_per_segment: int = 20,
        drift_significance: float = 0.0,
        max_abs_drift_ppm: float = 500.0,
    ) -> None:
        if window < min_samples or min_samples < 1:
            raise ClockSyncError(f"window {window} must be >= min_samples {min_samples} >= 1")
        self._ex: deque[SyncExchange] = deque(maxlen=window)
        self._min_samples = min_samples
        self._min_span_for_drift_us = min_span_for_drift_us
        self._exchanges_per_segment = exchanges_per_segment
        self._drift_significance = drift_significance
        self._max_abs_drift_ppm = max_abs_drift_ppm

    def add(self, exchange: SyncExchange) -> None:
        self._ex.append(exchange)

    def add_times(
        self, t1_host_ns: int, t2_board_us: int, t3_board_us: int, t4_host_ns: int
    ) -> None:
        """Adds one exchange from its four times (validated)."""
        self._ex.append(SyncExchange(t1_host_ns, t2_board_us, t3_board_us, t4_host_ns))

    def reset(self) -> None:
        """Forget all exchanges (call on a board reboot: its clock restarted)."""
        self._ex.clear()

    @property
    def n_exchanges(self) -> int:
        return len(self._ex)

    @property
    def ready(self) -> bool:
        return len(self._ex) >= self._min_samples

    def estimate(self) -> ClockModel:
        if not self.ready:
            raise ClockSyncError(
                f"{len(self._ex)} time-sync exchanges, need at least {self._min_samples}"
            )
        return fit_clock_model(
            list(self._ex),
            min_span_for_drift_us=self._min_span_for_drift_us,
            exchanges_per_segment=self._exchanges_per_segment,
            drift_significance=self._drift_significance,
            max_abs_drift_ppm=self._max_abs_drift_ppm,
        )

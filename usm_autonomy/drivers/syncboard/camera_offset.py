"""Camera-clock offset from the sync board's trigger times (thesis section 5.1.1).

Start-up routine: once the board clock is synchronised with the host, the board triggers the
cameras every 2 s and reports each trigger time. "If an image and a trigger-time message from
the micro-controller arrives within 1 second apart, then they must be matching. After finding
10 such matches, the median time difference is calculated and added to every future
time-stamp." Matching uses host arrival times; the offset is the median of (trigger time on the
host clock - camera timestamp) over the first 10 matches. Integer nanoseconds throughout; the
median is taken relative to the first difference so epoch-sized values keep full precision.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = [
    "CameraOffsetError",
    "CameraOffsetEstimate",
    "match_by_arrival",
    "estimate_camera_offset",
    "CameraOffsetCalibrator",
]

MATCH_WINDOW_NS = 1_000_000_000
N_MATCHES = 10


class CameraOffsetError(ValueError):
    """Inconsistent inputs, or too few trigger/frame matches."""


@dataclass(frozen=True, slots=True)
class CameraOffsetEstimate:
    offset_ns: int  # add to a camera timestamp to get host time
    n_matches: int
    mad_ns: float  # median absolute deviation of the matched differences
    trigger_index: npt.NDArray[np.int64]
    frame_index: npt.NDArray[np.int64]

    def camera_to_host_ns(self, t_camera_ns: int) -> int:
        return int(t_camera_ns) + self.offset_ns


def _as_int_1d(name: str, a: npt.ArrayLike) -> npt.NDArray[np.int64]:
    arr = np.asarray(a)
    if arr.ndim != 1:
        raise CameraOffsetError(f"{name} must be 1-D, got shape {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise CameraOffsetError(f"{name} must hold integer nanoseconds, got dtype {arr.dtype}")
    return arr.astype(np.int64, copy=False)


def match_by_arrival(
    trigger_arrival_ns: npt.ArrayLike,
    frame_arrival_ns: npt.ArrayLike,
    *,
    window_ns: int = MATCH_WINDOW_NS,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Pairs (trigger i, frame j) whose host arrival times lie within ``window_ns``.

    A frame within the window of two triggers, or a trigger within the window of two frames,
    is ambiguous and left unmatched. Pairs are returned in order of frame arrival."""
    ta = _as_int_1d("trigger_arrival_ns", trigger_arrival_ns)
    fa = _as_int_1d("frame_arrival_ns", frame_arrival_ns)
    if window_ns <= 0:
        raise CameraOffsetError(f"window_ns must be > 0, got {window_ns}")
    t_order = np.argsort(ta, kind="stable")
    ts = ta[t_order]
    f_order = np.argsort(fa, kind="stable")
    fs = fa[f_order]
    # triggers within the window of each frame: [lo, hi)
    lo = np.searchsorted(ts, fs - window_ns, side="left")
    hi = np.searchsorted(ts, fs + window_ns, side="right")
    single = (hi - lo) == 1
    cand_t = lo[single]
    cand_f = np.nonzero(single)[0]
    # a trigger claimed by two frames is ambiguous too
    uniq, counts = np.unique(cand_t, return_counts=True)
    claimed_once = np.isin(cand_t, uniq[counts == 1])
    ti = t_order[cand_t[claimed_once]].astype(np.int64)
    fi = f_order[cand_f[claimed_once]].astype(np.int64)
    return ti, fi


def estimate_camera_offset(
    trigger_host_ns: npt.ArrayLike,
    trigger_arrival_ns: npt.ArrayLike,
    frame_stamp_ns: npt.ArrayLike,
    frame_arrival_ns: npt.ArrayLike,
    *,
    window_ns: int = MATCH_WINDOW_NS,
    n_matches: int = N_MATCHES,
) -> CameraOffsetEstimate:
    """Offset camera clock -> host clock: the median of (trigger time - camera stamp) over the
    first ``n_matches`` trigger/frame pairs that arrived within ``window_ns`` (section 5.1.1).

    ``trigger_host_ns``: trigger times mapped to the host clock (``ClockModel.board_to_host_ns``);
    ``frame_stamp_ns``: the cameras' own frame timestamps; ``*_arrival_ns``: host receive times.
    """
    th = _as_int_1d("trigger_host_ns", trigger_host_ns)
    ta = _as_int_1d("trigger_arrival_ns", trigger_arrival_ns)
    fs = _as_int_1d("frame_stamp_ns", frame_stamp_ns)
    fa = _as_int_1d("frame_arrival_ns", frame_arrival_ns)
    if th.shape != ta.shape:
        raise CameraOffsetError(
            f"trigger_host_ns ({th.size}) and trigger_arrival_ns ({ta.size}) differ in length"
        )
    if fs.shape != fa.shape:
        raise CameraOffsetError(
            f"frame_stamp_ns ({fs.size}) and frame_arrival_ns ({fa.size}) differ in length"
        )
    if n_matches < 1:
        raise CameraOffsetError(f"n_matches must be >= 1, got {n_matches}")
    ti, fi = match_by_arrival(ta, fa, window_ns=window_ns)
    if ti.size < n_matches:
        raise CameraOffsetError(
            f"only {ti.size} trigger/frame matches within {window_ns / 1e9:g} s, need {n_matches}"
        )
    ti, fi = ti[:n_matches], fi[:n_matches]
    diff = th[ti] - fs[fi]
    base = int(diff[0])
    rel = (diff - base).astype(np.float64)
    med = float(np.median(rel))
    mad = float(np.median(np.abs(rel - med)))
    return CameraOffsetEstimate(
        offset_ns=base + round(med),
        n_matches=int(ti.size),
        mad_ns=mad,
        trigger_index=ti,
        frame_index=fi,
    )


class CameraOffsetCalibrator:
    """Collects trigger reports and frames as they arrive during the start-up routine and
    yields the offset once ``n_matches`` unambiguous matches exist (section 5.1.1).

    Feed ``add_trigger`` with each offset-calibration TRIGGER (its time mapped to the host
    clock) and ``add_frame`` with each frame of one camera; ``result`` is None until done."""

    def __init__(self, *, window_ns: int = MATCH_WINDOW_NS, n_matches: int = N_MATCHES) -> None:
        if window_ns <= 0 or n_matches < 1:
            raise CameraOffsetError("window_ns must be > 0 and n_matches >= 1")
        self._window_ns = window_ns
        self._n = n_matches
        self._trig_host: list[int] = []
        self._trig_arrival: list[int] = []
        self._frame_stamp: list[int] = []
        self._frame_arrival: list[int] = []
        self._result: CameraOffsetEstimate | None = None

    def add_trigger(self, t_host_ns: int, arrival_ns: int) -> CameraOffsetEstimate | None:
        self._trig_host.append(int(t_host_ns))
        self._trig_arrival.append(int(arrival_ns))
        return self._update()

    def add_frame(self, stamp_ns: int, arrival_ns: int) -> CameraOffsetEstimate | None:
        self._frame_stamp.append(int(stamp_ns))
        self._frame_arrival.append(int(arrival_ns))
        return self._update()

    @property
    def result(self) -> CameraOffsetEstimate | None:
        return self._result

    @property
    def n_matches_so_far(self) -> int:
        if not self._trig_arrival or not self._frame_arrival:
            return 0
        ti, _ = match_by_arrival(
            np.array(self._trig_arrival, dtype=np.int64),
            np.array(self._frame_arrival, dtype=np.int64),
            window_ns=self._window_ns,
        )
        return int(ti.size)

    def _update(self) -> CameraOffsetEstimate | None:
        if (
            self._result is not None
            or min(len(self._trig_arrival), len(self._frame_arrival)) < self._n
        ):
            return self._result
        try:
            self._result = estimate_camera_offset(
                np.array(self._trig_host, dtype=np.int64),
                np.array(self._trig_arrival, dtype=np.int64),
                np.array(self._frame_stamp, dtype=np.int64),
                np.array(self._frame_arrival, dtype=np.int64),
                window_ns=self._window_ns,
                n_matches=self._n,
            )
        except CameraOffsetError:
            return None  # not enough matches yet
        return self._result

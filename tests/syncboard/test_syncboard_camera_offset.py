"""Camera-clock offset from trigger times: median of 10 matches within 1 s (section 5.1.1)."""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.drivers.syncboard.camera_offset import (
    CameraOffsetCalibrator,
    CameraOffsetError,
    estimate_camera_offset,
    match_by_arrival,
)

EPOCH_NS = 1_700_000_000_000_000_000


def routine(
    n: int,
    offset_ns: int,
    seed: int,
    *,
    stamp_jitter_ns: float = 20_000,
    drop: tuple[int, ...] = (),
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Triggers every 2 s; frames stamped by a camera clock = host - offset, arriving later."""
    rng = np.random.default_rng(seed)
    trig = EPOCH_NS + 5_000_000_000 + np.arange(n, dtype=np.int64) * 2_000_000_000
    trig_arrival = trig + rng.integers(200_000, 3_000_000, n)  # UDP report: < 3 ms
    stamp = trig - offset_ns + rng.normal(0, stamp_jitter_ns, n).astype(np.int64)
    frame_arrival = trig + rng.integers(30_000_000, 900_000_000, n)  # image transfer < 1 s
    keep = np.array([i not in drop for i in range(n)])
    return trig, trig_arrival, stamp[keep], frame_arrival[keep]


def test_offset_is_recovered() -> None:
    offset = 123_456_789_012  # camera clock runs from its own power-up
    est = estimate_camera_offset(*routine(15, offset, seed=1))
    assert est.n_matches == 10
    assert abs(est.offset_ns - offset) < 100_000
    assert est.camera_to_host_ns(1_000) == 1_000 + est.offset_ns
    assert list(est.trigger_index) == list(range(10))


def test_dropped_frames_and_an_outlier_stamp() -> None:
    trig, ta, stamp, fa = routine(16, -42_000_000, seed=2, drop=(2, 5))
    stamp = stamp.copy()
    stamp[3] += 50_000_000  # one badly stamped frame
    est = estimate_camera_offset(trig, ta, stamp, fa)
    assert est.n_matches == 10
    assert 2 not in est.trigger_index and 5 not in est.trigger_index
    assert abs(est.offset_ns - (-42_000_000)) < 100_000


def test_too_few_matches_is_an_error() -> None:
    trig, ta, stamp, fa = routine(9, 0, seed=3)
    with pytest.raises(CameraOffsetError, match="only 9 trigger/frame matches within 1 s, need 10"):
        estimate_camera_offset(trig, ta, stamp, fa)


def test_ambiguous_arrivals_are_not_matched() -> None:
    ta = np.array([0, 1_500_000_000, 10_000_000_000], dtype=np.int64)
    fa = np.array([800_000_000, 10_100_000_000, 10_200_000_000], dtype=np.int64)
    ti, fi = match_by_arrival(ta, fa)
    # frame 0 is within 1 s of triggers 0 and 1; trigger 2 is claimed by frames 1 and 2
    assert ti.size == 0 and fi.size == 0


def test_bad_inputs() -> None:
    z = np.zeros(3, dtype=np.int64)
    with pytest.raises(CameraOffsetError, match="differ in length"):
        estimate_camera_offset(z, z[:2], z, z)
    with pytest.raises(CameraOffsetError, match="integer nanoseconds"):
        estimate_camera_offset(z.astype(float), z, z, z)
    with pytest.raises(CameraOffsetError, match="1-D"):
        estimate_camera_offset(z.reshape(3, 1), z, z, z)
    with pytest.raises(CameraOffsetError, match="n_matches"):
        estimate_camera_offset(z, z, z, z, n_matches=0)


def test_incremental_calibrator_matches_the_batch_function() -> None:
    offset = 7_000_000_123
    trig, ta, stamp, fa = routine(14, offset, seed=4)
    cal = CameraOffsetCalibrator()
    events = sorted(
        [(int(a), "t", i) for i, a in enumerate(ta)] + [(int(a), "f", i) for i, a in enumerate(fa)]
    )
    done_at = None
    for k, (_, kind, i) in enumerate(events):
        res = (
            cal.add_trigger(int(trig[i]), int(ta[i]))
            if kind == "t"
            else cal.add_frame(int(stamp[i]), int(fa[i]))
        )
        if res is not None and done_at is None:
            done_at = k
    assert cal.result is not None and done_at is not None
    assert cal.n_matches_so_far >= 10
    batch = estimate_camera_offset(trig, ta, stamp, fa)
    assert cal.result.offset_ns == batch.offset_ns
    assert abs(cal.result.offset_ns - offset) < 100_000

"""Pure-core tests: block ids and dropped frames, trigger sequencing, stereo pairing, link loss
and back-off. Synthetic data throughout."""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.drivers.gige.camera import CameraConfigError, CameraSettings
from usm_autonomy.drivers.gige.frame_sequence import (
    BlockIdTracker,
    SequenceAssigner,
    TriggerGrid,
    TriggerLog,
)
from usm_autonomy.drivers.gige.link_watch import Backoff, LinkState, LinkWatch
from usm_autonomy.drivers.gige.stereo_pairing import StereoPairer

MS = 1_000_000
PERIOD = 48 * MS  # 125 Hz / 6


# -- block ids -------------------------------------------------------------------------------


def test_block_ids_unwrap_and_count_gaps() -> None:
    t = BlockIdTracker()
    ids = [65533, 65534, 65535, 1, 2, 5, 6]
    ups = [t.update(b) for b in ids]
    assert [u.frame_id for u in ups if u] == [1, 2, 3, 4, 5, 8, 9]
    assert [u.dropped for u in ups if u] == [0, 0, 0, 0, 0, 2, 0]
    assert t.dropped == 2 and t.frames == 7
    # gap across the wrap: 65535 is followed by 3 -> 1 and 2 were lost
    t2 = BlockIdTracker()
    t2.update(65535)
    u = t2.update(3)
    assert u is not None and u.dropped == 2


def test_block_id_duplicates_stale_invalid_and_restart() -> None:
    t = BlockIdTracker(max_gap=100)
    t.update(10)
    t.update(11)
    assert t.update(11) is None and t.duplicates == 1
    assert t.update(9) is None and t.stale == 1
    assert t.update(0) is None and t.invalid == 1  # block id 0 is not used by GVSP 1.x
    u = t.update(5000)  # far beyond max_gap: the camera restarted its numbering
    assert u is not None and u.resynced and u.dropped == 0
    t.reset()
    u = t.update(1)
    assert u is not None and u.dropped == 0 and u.frame_id > 3


def test_extended_block_ids() -> None:
    t = BlockIdTracker(extended_ids=True)
    base = 1 << 40
    assert [t.update(base + k).dropped for k in (0, 1, 4)] == [0, 0, 2]  # type: ignore[union-attr]
    assert t.update(base + 3) is None and t.stale == 1


# -- trigger sequencing -----------------------------------------------------------------------


def test_sequencer_follows_block_ids_through_lost_frames() -> None:
    log = TriggerLog()
    for seq in range(1, 40):
        log.record(seq, seq * PERIOD)
    sq = SequenceAssigner(max_latency_ns=20 * MS)
    rng = np.random.default_rng(1)
    # the camera exposes at every trigger; frames 7, 8 and 20 never reach the host
    for frame_id in range(1, 38):
        if frame_id in (7, 8, 20):
            continue
        t_rx = (frame_id + 2) * PERIOD + int(rng.uniform(2, 8) * MS)  # started at trigger 3
        m = sq.assign(frame_id, t_rx, log)
        assert m is not None and m.seq == frame_id + 2
        assert m.t_trigger_ns == (frame_id + 2) * PERIOD
    assert sq.resyncs == 0


def test_sequencer_reanchors_and_rejects_unmatched() -> None:
    log = TriggerLog()
    sq = SequenceAssigner(max_latency_ns=20 * MS)
    assert sq.assign(1, 5 * MS, log) is None and sq.unsequenced == 1  # no trigger recorded yet
    for seq in range(1, 10):
        log.record(seq, seq * PERIOD)
    assert sq.assign(1, PERIOD + 3 * MS, log).seq == 1  # type: ignore[union-attr]
    # the camera missed trigger 2 electrically: frame 2 is really trigger 3
    m = sq.assign(2, 3 * PERIOD + 3 * MS, log)
    assert m is not None and m.seq == 3 and sq.resyncs == 1
    assert sq.assign(3, 4 * PERIOD + 2 * MS, log).seq == 4  # type: ignore[union-attr]
    assert log.match(3 * PERIOD + 19 * MS, 20 * MS).seq == 3  # type: ignore[union-attr]
    assert log.match(4 * PERIOD + 30 * MS, 20 * MS) is None  # too long after the trigger
    log.record(1, 100 * PERIOD)  # board rebooted: numbering restarts
    assert len(log) == 1 and log.restarts == 1


def test_trigger_grid_without_recorded_times() -> None:
    grid = TriggerGrid(PERIOD, latency_ns=4 * MS)
    assert grid.match(1000 * MS, 0).seq == 0  # type: ignore[union-attr]
    assert grid.match(1000 * MS + 3 * PERIOD + 7 * MS, 0).seq == 3  # type: ignore[union-attr]
    assert grid.time_of(3) is None
    with pytest.raises(ValueError, match="period"):
        TriggerGrid(0)


# -- stereo pairing ---------------------------------------------------------------------------


def test_pairs_by_sequence_in_any_arrival_order() -> None:
    p: StereoPairer[str] = StereoPairer(max_wait_ns=30 * MS)
    assert p.add("left", 1, "L1", 0) == []
    r = p.add("right", 1, "R1", 1)
    assert [(x.seq, x.left, x.right) for x in r] == [(1, "L1", "R1")]
    assert p.add("right", 2, "R2", 2) == []
    assert [(x.seq, x.paired) for x in p.add("left", 2, "L2", 3)] == [(2, True)]
    assert p.stats.pairs == 2


def test_lost_partner_is_released_when_the_other_camera_moves_on() -> None:
    p: StereoPairer[str] = StereoPairer(max_wait_ns=10_000 * MS)
    p.add("left", 1, "L1", 0)
    p.add("left", 2, "L2", 0)  # right 1 is lost...
    r = p.add("right", 2, "R2", 0)  # ... as right 2 shows
    assert [(x.seq, x.left, x.right) for x in r] == [(1, "L1", None), (2, "L2", "R2")]
    p.add("right", 3, "R3", 0)
    r = p.add("left", 4, "L4", 0)  # left 3 lost: right 3 goes alone, left 4 waits
    assert [(x.seq, x.left, x.right) for x in r] == [(3, None, "R3")]
    assert p.pending("left") == 1
    r = p.add("right", 6, "R6", 0)  # right 4 and 5 lost
    assert [(x.seq, x.left) for x in r] == [(4, "L4")]
    r = p.add("left", 5, "L5", 0)  # the right camera is already at 6: no partner will come
    assert [(x.seq, x.left, x.right) for x in r] == [(5, "L5", None)]
    assert p.stats.left_only == 3 and p.stats.right_only == 1


def test_bounded_wait_order_late_and_duplicates() -> None:
    p: StereoPairer[str] = StereoPairer(max_wait_ns=30 * MS, max_pending=3)
    p.add("left", 10, "L10", 0)
    p.add("left", 11, "L11", 20 * MS)
    assert p.expire(25 * MS) == []
    r = p.expire(31 * MS)  # L10 waited too long; nothing older remains
    assert [(x.seq, x.left) for x in r] == [(10, "L10")]
    assert p.add("right", 10, "R10", 32 * MS) == [] and p.stats.late == 1
    assert p.add("left", 11, "again", 33 * MS) == [] and p.stats.duplicates == 1
    for s in (12, 13, 14):
        p.add("left", s, f"L{s}", 40 * MS)
    assert p.stats.evicted == 1 and p.pending("left") == 3
    seqs = [r.seq for r in p.expire(10_000 * MS)]
    assert seqs == sorted(seqs) == [12, 13, 14]
    with pytest.raises(ValueError, match="side"):
        p.add("middle", 1, "x", 0)  # type: ignore[arg-type]


def test_random_loss_keeps_every_result_ordered_and_accounted() -> None:
    rng = np.random.default_rng(7)
    p: StereoPairer[int] = StereoPairer(max_wait_ns=30 * MS)
    delivered = {"left": 0, "right": 0}
    results = []
    for seq in range(1, 2001):
        now = seq * PERIOD
        sides = ["left", "right"]
        rng.shuffle(sides)
        for k, side in enumerate(sides):
            if rng.random() < 0.1:
                continue  # lost on the way
            delivered[side] += 1
            results += p.add(side, seq, seq, now + k * MS)  # type: ignore[arg-type]
        results += p.expire(now + 5 * MS)
    results += p.expire(10**15)
    seqs = [r.seq for r in results]
    assert seqs == sorted(set(seqs))
    assert all(r.left in (None, r.seq) and r.right in (None, r.seq) for r in results)
    n_left = sum(r.left is not None for r in results)
    n_right = sum(r.right is not None for r in results)
    assert (n_left, n_right) == (delivered["left"], delivered["right"])
    assert p.stats.pairs == sum(r.paired for r in results) > 1500


# -- link watch, back-off, settings -----------------------------------------------------------


def test_link_watch_declares_loss_once() -> None:
    w = LinkWatch(loss_timeout_ns=100 * MS, first_frame_timeout_ns=2000 * MS)
    w.started(0)
    assert w.check(1500 * MS) is None  # waiting for the first trigger
    assert w.frame(1600 * MS) is True and w.state is LinkState.STREAMING
    assert w.frame(1648 * MS) is False
    assert w.deadline_ns() == 1748 * MS
    assert w.check(1748 * MS) is None
    reason = w.check(1749 * MS)
    assert reason is not None and "no frame for 0.101 s" in reason
    assert w.check(5000 * MS) is None and w.state is LinkState.LOST
    assert w.deadline_ns() is None
    assert w.frame(5001 * MS) is False and w.state is LinkState.LOST  # straggler ignored
    w.started(6000 * MS)
    assert "no first frame" in (w.check(8001 * MS) or "")
    with pytest.raises(ValueError, match="first_frame_timeout_ns"):
        LinkWatch(100, 10)


def test_backoff_doubles_up_to_the_cap() -> None:
    b = Backoff(0.1, 1.0)
    assert [b.next() for _ in range(6)] == pytest.approx([0.1, 0.2, 0.4, 0.8, 1.0, 1.0])
    b.reset()
    assert b.next() == pytest.approx(0.1) and b.attempts == 1
    with pytest.raises(ValueError, match="back-off"):
        Backoff(1.0, 0.5)


def test_camera_settings_are_validated() -> None:
    for kwargs, msg in (
        ({"width_px": 0}, "image size"),
        ({"pixel_format": "YUV422"}, "not supported"),
        ({"exposure_s": 0.0}, "exposure_s"),
        ({"trigger_source": "Line3"}, "trigger_source"),
        ({"packet_size_bytes": 100}, "packet_size_bytes"),
    ):
        with pytest.raises(ValueError, match=msg):
            CameraSettings(**kwargs)  # type: ignore[arg-type]
    assert issubclass(CameraConfigError, ValueError)

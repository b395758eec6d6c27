"""Sequence loss/reorder/duplication counting and board-reboot detection."""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.drivers.syncboard.link_monitor import (
    LinkMonitorError,
    RebootDetector,
    SeqEvent,
    SequenceTracker,
)


def test_in_order_gap_late_duplicate() -> None:
    t = SequenceTracker(window=16)
    events = [t.observe(s) for s in (0, 1, 2, 5, 3, 3, 6, 6, 4)]
    assert events == [
        SeqEvent.FIRST,
        SeqEvent.IN_ORDER,
        SeqEvent.IN_ORDER,
        SeqEvent.GAP,
        SeqEvent.LATE,
        SeqEvent.DUPLICATE,
        SeqEvent.IN_ORDER,
        SeqEvent.DUPLICATE,
        SeqEvent.LATE,
    ]
    c = t.counters
    assert (c.received, c.gaps, c.lost, c.late, c.duplicates) == (9, 1, 0, 2, 2)
    assert t.highest == 6 and t.first == 0


def test_counters_add_up_on_a_lossy_reordering_duplicating_channel() -> None:
    rng = np.random.default_rng(7)
    sent = np.arange(1_000, 21_000)
    keep = sent[rng.random(sent.size) > 0.05]  # 5 % loss
    dup = keep[rng.random(keep.size) < 0.02]  # 2 % duplicated
    arrivals = np.concatenate([keep, dup]).astype(np.float64)
    order = np.argsort(np.concatenate([keep, dup]) + rng.uniform(0, 8, arrivals.size))
    stream = np.concatenate([keep, dup])[order]
    t = SequenceTracker(window=64)
    for s in stream:
        t.observe(int(s))
    c = t.counters
    unique = len(set(stream.tolist()))
    assert c.received == stream.size
    assert c.duplicates == stream.size - unique
    assert c.stale == 0
    first, highest = t.first, t.highest
    assert first is not None and highest is not None
    assert unique == (highest - first + 1) - c.lost
    assert c.lost == np.count_nonzero((sent >= first) & (sent <= highest)) - unique
    assert c.late > 0


def test_u32_wraparound_is_in_order() -> None:
    t = SequenceTracker()
    for s in (2**32 - 2, 2**32 - 1, 0, 1):
        t.observe(s)
    assert t.counters.in_order == 3 and t.counters.lost == 0


def test_big_jump_is_a_reset_and_reset_starts_a_new_run() -> None:
    t = SequenceTracker(window=32, reset_threshold=100)
    for s in range(500, 600):
        t.observe(s)
    assert t.observe(0) is SeqEvent.RESET
    assert t.counters.resets == 1
    assert t.observe(1) is SeqEvent.IN_ORDER
    assert t.observe((1 - 50) % 2**32) is SeqEvent.STALE  # in the threshold, past the window
    t.reset()
    assert t.observe(7) is SeqEvent.FIRST
    assert t.counters.received == 104


def test_bad_inputs() -> None:
    with pytest.raises(LinkMonitorError, match="outside u32"):
        SequenceTracker().observe(-1)
    with pytest.raises(LinkMonitorError, match="window"):
        SequenceTracker(window=10, reset_threshold=5)
    with pytest.raises(LinkMonitorError, match="boot id"):
        RebootDetector().observe_boot_id(2**32)


def test_reboot_from_boot_id() -> None:
    d = RebootDetector()
    assert not d.observe_boot_id(0x1234)
    assert not d.observe_boot_id(0x1234)
    assert d.observe_boot_id(0x9999)
    assert d.reboots == 1 and d.boot_id == 0x9999


def test_reboot_from_counters_is_not_counted_twice() -> None:
    d = RebootDetector(time_tolerance_us=2_000_000, pulse_tolerance=250)
    d.observe_boot_id(1)
    for k in range(1, 2000):
        assert not d.observe_counters(10_000 + 8_000 * k, k)
    # reordered datagrams a few pulses old are not a reboot
    assert not d.observe_counters(10_000 + 8_000 * 1990, 1990)
    # the board restarted: time and pulses near zero, before its BOOT frame arrives
    assert d.observe_counters(9_000, 1)
    assert d.reboots == 1
    assert not d.observe_boot_id(2)  # the new run's id: the same reboot
    assert d.reboots == 1
    assert not d.observe_counters(17_000, 2)
    # pulse counter reset alone (time check disabled by a huge tolerance)
    d2 = RebootDetector(time_tolerance_us=10**12, pulse_tolerance=10)
    d2.observe_counters(1_000_000, 500)
    assert d2.observe_counters(1_008_000, 3)

"""Health of the board -> host link: sequence loss/reorder/duplication and board reboots.

Every sync-board frame carries a u32 sequence number that starts at 0 when the board boots
(docs/syncboard-protocol.md). :class:`SequenceTracker` classifies each arriving number against
the highest one seen, with a bitmap of the recent window, and keeps counters that add up::

    unique frames received == (highest - first + 1) - lost      (no reset, no stale arrivals)

:class:`RebootDetector` recognises a board restart from a new boot id (BOOT, STATUS) or from
the board clock / pulse counter jumping backwards further than network reordering can explain.
A reboot is the caller's cue to reset the sequence tracker and the clock-sync estimator.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

__all__ = [
    "LinkMonitorError",
    "SeqEvent",
    "SequenceCounters",
    "SequenceTracker",
    "RebootDetector",
]

_MOD = 1 << 32


class LinkMonitorError(ValueError):
    """A sequence number or counter outside its wire range."""


class SeqEvent(Enum):
    FIRST = "first"
    IN_ORDER = "in_order"
    GAP = "gap"  # ahead of the next expected number: the ones between are missing (for now)
    LATE = "late"  # fills an earlier gap: reordered, not lost
    DUPLICATE = "duplicate"
    STALE = "stale"  # older than the window: cannot tell late from duplicate
    RESET = "reset"  # jumped further than reset_threshold: the sender restarted


@dataclass(slots=True)
class SequenceCounters:
    received: int = 0
    in_order: int = 0
    gaps: int = 0
    lost: int = 0  # currently missing numbers (late arrivals take theirs back)
    late: int = 0
    duplicates: int = 0
    stale: int = 0
    resets: int = 0


class SequenceTracker:
    """Classifies u32 sequence numbers as they arrive."""

    def __init__(self, window: int = 1024, reset_threshold: int = 4096) -> None:
        if not 1 <= window <= reset_threshold < _MOD // 2:
            raise LinkMonitorError(
                f"need 1 <= window ({window}) <= reset_threshold ({reset_threshold}) < 2^31"
            )
        self._window = window
        self._full = (1 << window) - 1
        self._reset_threshold = reset_threshold
        self._highest: int | None = None
        self._first: int | None = None
        self._mask = 0  # bit i set: (highest - i) was received
        self.counters = SequenceCounters()

    @property
    def highest(self) -> int | None:
        return self._highest

    @property
    def first(self) -> int | None:
        """First number of the current run (since construction, reset() or a RESET)."""
        return self._first

    def reset(self) -> None:
        """Start a new run (e.g. after the board rebooted); counters are kept."""
        self._highest = None
        self._first = None
        self._mask = 0

    def observe(self, seq: int) -> SeqEvent:
        if not 0 <= seq < _MOD:
            raise LinkMonitorError(f"sequence number {seq} outside u32")
        c = self.counters
        c.received += 1
        if self._highest is None:
            self._start(seq)
            return SeqEvent.FIRST
        d = (seq - self._highest) % _MOD
        if d >= _MOD // 2:
            d -= _MOD
        if d > self._reset_threshold or -d > self._reset_threshold:
            c.resets += 1
            self._start(seq)
            return SeqEvent.RESET
        if d > 0:
            self._mask = ((self._mask << d) | 1) & self._full if d < self._window else 1
            self._highest = seq
            if d == 1:
                c.in_order += 1
                return SeqEvent.IN_ORDER
            c.gaps += 1
            c.lost += d - 1
            return SeqEvent.GAP
        back = -d
        if back >= self._window:
            c.stale += 1
            return SeqEvent.STALE
        bit = 1 << back
        if self._mask & bit:
            c.duplicates += 1
            return SeqEvent.DUPLICATE
        self._mask |= bit
        c.late += 1
        c.lost -= 1
        return SeqEvent.LATE

    def _start(self, seq: int) -> None:
        self._highest = seq
        self._first = seq
        self._mask = 1


class RebootDetector:
    """Detects board restarts from boot ids and backwards jumps of board time or pulse count."""

    def __init__(self, time_tolerance_us: int = 2_000_000, pulse_tolerance: int = 250) -> None:
        if time_tolerance_us < 0 or pulse_tolerance < 0:
            raise LinkMonitorError("tolerances must be >= 0")
        self._time_tol = time_tolerance_us
        self._pulse_tol = pulse_tolerance
        self._boot_id: int | None = None
        self._boot_id_stale = False  # a reboot was seen in the counters before its boot id
        self._last_t_us: int | None = None
        self._last_pulse: int | None = None
        self.reboots = 0

    @property
    def boot_id(self) -> int | None:
        return self._boot_id

    def observe_boot_id(self, boot_id: int) -> bool:
        """From BOOT or STATUS. True when it reveals a reboot not already reported."""
        if not 0 <= boot_id < _MOD:
            raise LinkMonitorError(f"boot id {boot_id} outside u32")
        if self._boot_id is None or self._boot_id_stale:
            # the first id seen, or the id of a run whose reboot the counters already reported
            self._boot_id = boot_id
            self._boot_id_stale = False
            return False
        if boot_id == self._boot_id:
            return False
        self._boot_id = boot_id
        self._restart(None, None)
        return True

    def observe_counters(self, t_board_us: int, pulse_count: int | None = None) -> bool:
        """From any timestamped message. True when board time or the pulse counter went back
        further than reordering explains (the boot id of the new run is then adopted without
        counting a second reboot)."""
        back_t = self._last_t_us is not None and t_board_us < self._last_t_us - self._time_tol
        back_p = (
            pulse_count is not None
            and self._last_pulse is not None
            and pulse_count < self._last_pulse - self._pulse_tol
        )
        if back_t or back_p:
            self._restart(t_board_us, pulse_count)
            self._boot_id_stale = True
            return True
        if self._last_t_us is None or t_board_us > self._last_t_us:
            self._last_t_us = t_board_us
        if pulse_count is not None and (self._last_pulse is None or pulse_count > self._last_pulse):
            self._last_pulse = pulse_count
        return False

    def _restart(self, t_board_us: int | None, pulse_count: int | None) -> None:
        self.reboots += 1
        self._last_t_us = t_board_us
        self._last_pulse = pulse_count

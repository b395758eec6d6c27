"""Frame numbering: block-id unwrapping, dropped-frame detection, trigger sequence numbers.

A GigE Vision camera numbers its image blocks 1, 2, ... (16 bits, 0 skipped on wrap; 64 bits
with extended ids). The block id advances once per exposure, so a gap in the received ids is
a frame lost on the way (the camera exposed it, the host never got it) and the numbering
stays aligned with the triggers. ``BlockIdTracker`` turns raw ids into a monotonic
``frame_id`` and counts the gaps.

Both cameras are triggered together (section 5.1.1: the sync board triggers them on every
n-th IMU sample), so a trigger sequence number identifies a stereo pair. ``SequenceAssigner``
anchors a camera's frame ids to trigger numbers once per acquisition session, by matching the
first frame's arrival time to a trigger reference - ``TriggerLog`` (recorded trigger times:
the sync board's reports, or the software triggers the node issued) or ``TriggerGrid`` (a
nominal grid at the trigger rate when no trigger times are known) - and from then on counts
with the block ids, re-anchoring when a recorded trigger time disagrees.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Protocol

__all__ = [
    "BlockIdUpdate",
    "BlockIdTracker",
    "TriggerMatch",
    "TriggerReference",
    "TriggerLog",
    "TriggerGrid",
    "SequenceAssigner",
]

_MOD16 = 0xFFFF  # standard block ids run 1..65535


@dataclass(frozen=True, slots=True)
class BlockIdUpdate:
    frame_id: int  # monotonic within the tracker's life
    dropped: int  # frames lost since the previous accepted one
    resynced: bool  # the id jumped too far to be a gap: numbering restarted (device restart)


class BlockIdTracker:
    """Unwrap block ids and count dropped, duplicate and out-of-order frames."""

    def __init__(self, *, extended_ids: bool = False, max_gap: int = 1000) -> None:
        if max_gap < 1:
            raise ValueError(f"max_gap must be >= 1, got {max_gap}")
        self.extended_ids = extended_ids
        self.max_gap = max_gap
        self._last_raw: int | None = None
        self._frame_id = 0
        self.frames = 0
        self.dropped = 0
        self.duplicates = 0
        self.stale = 0
        self.invalid = 0
        self.resyncs = 0

    def reset(self) -> None:
        """Forget the last id (a new acquisition session follows); frame ids keep growing."""
        self._last_raw = None

    def update(self, block_id: int) -> BlockIdUpdate | None:
        """Account one received block; None for a duplicate, stale or invalid id."""
        if block_id < 0 or (not self.extended_ids and not 1 <= block_id <= _MOD16):
            self.invalid += 1
            return None
        last = self._last_raw
        if last is None:
            self._last_raw = block_id
            self._frame_id += 1
            self.frames += 1
            return BlockIdUpdate(self._frame_id, 0, False)
        if self.extended_ids:
            delta = block_id - last
            forward, back = delta > 0, -delta
        else:
            delta = (block_id - last) % _MOD16
            forward, back = delta <= _MOD16 // 2, _MOD16 - delta
        if delta == 0:
            self.duplicates += 1
            return None
        resynced = False
        if not forward and back <= self.max_gap:
            self.stale += 1
            return None
        if not forward or delta - 1 > self.max_gap:
            resynced = True  # too far either way to be a gap: the numbering restarted
            self.resyncs += 1
            delta = 1
        self._last_raw = block_id
        dropped = delta - 1
        self._frame_id += delta
        self.frames += 1
        self.dropped += dropped
        return BlockIdUpdate(self._frame_id, dropped, resynced)


@dataclass(frozen=True, slots=True)
class TriggerMatch:
    seq: int
    t_trigger_ns: int | None  # None when the trigger time is not known (nominal grid)


class TriggerReference(Protocol):
    def match(self, t_rx_ns: int, max_latency_ns: int) -> TriggerMatch | None: ...

    def time_of(self, seq: int) -> int | None: ...


class TriggerLog:
    """Recorded triggers (sequence number, time on the vehicle clock), newest last."""

    def __init__(self, maxlen: int = 512) -> None:
        if maxlen < 1:
            raise ValueError(f"TriggerLog maxlen must be >= 1, got {maxlen}")
        self._log: deque[tuple[int, int]] = deque(maxlen=maxlen)
        self._times: dict[int, int] = {}
        self.restarts = 0

    def __len__(self) -> int:
        return len(self._log)

    def record(self, seq: int, t_ns: int) -> None:
        """Add a trigger; a sequence number that does not increase restarts the log."""
        if self._log and seq <= self._log[-1][0]:
            self._log.clear()
            self._times.clear()
            self.restarts += 1
        if len(self._log) == self._log.maxlen:
            old_seq, _ = self._log[0]
            self._times.pop(old_seq, None)
        self._log.append((seq, t_ns))
        self._times[seq] = t_ns

    def time_of(self, seq: int) -> int | None:
        return self._times.get(seq)

    def match(self, t_rx_ns: int, max_latency_ns: int) -> TriggerMatch | None:
        """The latest trigger at or before ``t_rx_ns`` and at most ``max_latency_ns`` older."""
        for seq, t in reversed(self._log):
            if t <= t_rx_ns:
                return TriggerMatch(seq, t) if t_rx_ns - t <= max_latency_ns else None
        return None


class TriggerGrid:
    """A nominal trigger grid: seq = round((t_rx - latency - t0) / period), t0 = first call."""

    def __init__(self, period_ns: int, latency_ns: int = 0) -> None:
        if period_ns <= 0:
            raise ValueError(f"trigger period must be > 0 ns, got {period_ns}")
        self.period_ns = period_ns
        self.latency_ns = latency_ns
        self._t0_ns: int | None = None

    def match(self, t_rx_ns: int, max_latency_ns: int) -> TriggerMatch | None:
        t = t_rx_ns - self.latency_ns
        if self._t0_ns is None:
            self._t0_ns = t
        return TriggerMatch(int(round((t - self._t0_ns) / self.period_ns)), None)

    def time_of(self, seq: int) -> int | None:
        return None


class SequenceAssigner:
    """Trigger sequence numbers for one camera (see the module docstring)."""

    def __init__(self, max_latency_ns: int) -> None:
        if max_latency_ns <= 0:
            raise ValueError(f"max_latency_ns must be > 0, got {max_latency_ns}")
        self.max_latency_ns = max_latency_ns
        self._anchor: int | None = None  # seq - frame_id
        self.unsequenced = 0
        self.resyncs = 0

    @property
    def anchored(self) -> bool:
        return self._anchor is not None

    def reset(self) -> None:
        """A new acquisition session: anchor again on the next frame."""
        self._anchor = None

    def assign(
        self, frame_id: int, t_rx_ns: int, reference: TriggerReference
    ) -> TriggerMatch | None:
        if self._anchor is not None:
            seq = frame_id + self._anchor
            t = reference.time_of(seq)
            if t is None or 0 <= t_rx_ns - t <= self.max_latency_ns:
                return TriggerMatch(seq, t)
            self.resyncs += 1
        m = reference.match(t_rx_ns, self.max_latency_ns)
        if m is None:
            self._anchor = None
            self.unsequenced += 1
            return None
        self._anchor = m.seq - frame_id
        return m

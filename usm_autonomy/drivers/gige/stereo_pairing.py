"""Stereo pairing by trigger sequence number, with a bounded wait.

Both cameras expose on the same trigger (section 5.1.1, figure 5.9), so the left and right
frames of a pair carry the same trigger sequence number. Frames of one camera arrive in
sequence order; the pairer holds a frame until its partner arrives, until the other camera
has delivered a later sequence (the partner was lost), or until ``max_wait_ns`` has passed.
Results leave in increasing sequence order: a pair, or a single frame whose partner never
came. A frame older than the last result is late and dropped (counted).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Generic, Literal, TypeVar

__all__ = ["Side", "PairResult", "PairingStats", "StereoPairer"]

T = TypeVar("T")
Side = Literal["left", "right"]
_SIDES: tuple[Side, Side] = ("left", "right")


@dataclass(frozen=True, slots=True)
class PairResult(Generic[T]):
    seq: int
    left: T | None
    right: T | None

    @property
    def paired(self) -> bool:
        return self.left is not None and self.right is not None


@dataclass(slots=True)
class PairingStats:
    pairs: int = 0
    left_only: int = 0  # left frame whose right partner never arrived
    right_only: int = 0
    late: int = 0  # arrived after a later sequence had been emitted
    duplicates: int = 0
    evicted: int = 0  # pushed out by the pending limit


class StereoPairer(Generic[T]):
    """Match left/right items by sequence number (pure; times are passed in)."""

    def __init__(self, max_wait_ns: int, *, max_pending: int = 16) -> None:
        if max_wait_ns <= 0:
            raise ValueError(f"max_wait_ns must be > 0, got {max_wait_ns}")
        if max_pending < 1:
            raise ValueError(f"max_pending must be >= 1, got {max_pending}")
        self.max_wait_ns = max_wait_ns
        self.max_pending = max_pending
        self.stats = PairingStats()
        self._pending: dict[Side, dict[int, tuple[T, int]]] = {"left": {}, "right": {}}
        self._last_seq: int | None = None
        self._high: dict[Side, int | None] = {"left": None, "right": None}

    def pending(self, side: Side) -> int:
        return len(self._pending[side])

    def reset(self) -> None:
        """Forget everything pending and the last emitted sequence (trigger numbering restart)."""
        self._pending = {"left": {}, "right": {}}
        self._last_seq = None
        self._high = {"left": None, "right": None}

    def add(self, side: Side, seq: int, item: T, now_ns: int) -> list[PairResult[T]]:
        """Offer one frame; return the results it releases, oldest first."""
        if side not in _SIDES:
            raise ValueError(f"side must be 'left' or 'right', got {side!r}")
        if self._last_seq is not None and seq <= self._last_seq:
            self.stats.late += 1
            return []
        other_side: Side = "right" if side == "left" else "left"
        own = self._pending[side]
        other = self._pending[other_side]
        if seq in own:
            self.stats.duplicates += 1
            return []
        high_other = self._high[other_side]
        high_own = self._high[side]
        if high_own is None or seq > high_own:
            self._high[side] = seq
        out: list[PairResult[T]] = []
        if seq in other:
            partner, _ = other.pop(seq)
            self._release_below(seq, out)  # every older frame lost its partner
            left, right = (item, partner) if side == "left" else (partner, item)
            self._emit(PairResult(seq, left, right), out)
            return out
        if high_other is not None and seq < high_other:
            # the other camera is already past this sequence: the partner was lost
            self._release_below(seq, out)
            single = PairResult(seq, item, None) if side == "left" else PairResult(seq, None, item)
            self._emit(single, out)
            return out
        # every frame the other camera holds is older than this one: their partners were lost
        self._release_below(seq, out, only=other_side)
        own[seq] = (item, now_ns)
        if len(own) > self.max_pending:
            self.stats.evicted += 1
            self._release_below(min(own) + 1, out)
        return out

    def expire(self, now_ns: int) -> list[PairResult[T]]:
        """Release every frame that has waited longer than ``max_wait_ns`` (and older ones)."""
        newest_expired: int | None = None
        for side in _SIDES:
            for seq, (_, t) in self._pending[side].items():
                if now_ns - t > self.max_wait_ns and (
                    newest_expired is None or seq > newest_expired
                ):
                    newest_expired = seq
        out: list[PairResult[T]] = []
        if newest_expired is not None:
            self._release_below(newest_expired + 1, out)
        return out

    def _release_below(self, seq: int, out: list[PairResult[T]], only: Side | None = None) -> None:
        """Emit every pending frame with a sequence below ``seq`` as a single, in order."""
        singles: list[PairResult[T]] = []
        for side in _SIDES if only is None else (only,):
            pend = self._pending[side]
            for s in [s for s in pend if s < seq]:
                item, _ = pend.pop(s)
                singles.append(
                    PairResult(s, item, None) if side == "left" else PairResult(s, None, item)
                )
        for r in sorted(singles, key=lambda r: r.seq):
            self._emit(r, out)

    def _emit(self, r: PairResult[T], out: list[PairResult[T]]) -> None:
        if r.left is not None and r.right is not None:
            self.stats.pairs += 1
        elif r.left is not None:
            self.stats.left_only += 1
        else:
            self.stats.right_only += 1
        self._last_seq = r.seq
        out.append(r)

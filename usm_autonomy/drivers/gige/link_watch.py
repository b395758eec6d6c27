"""Camera link supervision: silence detection and reconnect back-off (pure, times passed in).

A camera whose frames stop for longer than ``loss_timeout_ns`` (100 ms by default, issue 4:
"degraded health within 100 ms") is declared lost. After a (re)start the first frame may take
longer - the first trigger may still be coming - so a started link is given
``first_frame_timeout_ns`` before it is declared lost. Reconnect attempts are spaced by an
exponential back-off that resets once a frame flows again.
"""

from __future__ import annotations

import enum

__all__ = ["LinkState", "LinkWatch", "Backoff"]


class LinkState(enum.Enum):
    DOWN = "down"  # not started, or stopped
    STARTING = "starting"  # started, waiting for the first frame
    STREAMING = "streaming"
    LOST = "lost"


class LinkWatch:
    """Per-camera watchdog state machine."""

    def __init__(self, loss_timeout_ns: int, first_frame_timeout_ns: int) -> None:
        if loss_timeout_ns <= 0:
            raise ValueError(f"loss_timeout_ns must be > 0, got {loss_timeout_ns}")
        if first_frame_timeout_ns < loss_timeout_ns:
            raise ValueError(
                f"first_frame_timeout_ns ({first_frame_timeout_ns}) must be >= "
                f"loss_timeout_ns ({loss_timeout_ns})"
            )
        self.loss_timeout_ns = loss_timeout_ns
        self.first_frame_timeout_ns = first_frame_timeout_ns
        self.state = LinkState.DOWN
        self._t_ref_ns = 0

    def started(self, now_ns: int) -> None:
        self.state = LinkState.STARTING
        self._t_ref_ns = now_ns

    def frame(self, now_ns: int) -> bool:
        """A frame arrived; True when this is the first one after a (re)start."""
        first = self.state is not LinkState.STREAMING
        if self.state is LinkState.LOST:
            return False  # a straggler from the lost session: the link is being rebuilt
        self.state = LinkState.STREAMING
        self._t_ref_ns = now_ns
        return first

    def silence_ns(self, now_ns: int) -> int:
        return now_ns - self._t_ref_ns

    def deadline_ns(self) -> int | None:
        """When the link will be declared lost if no frame comes (None: not watched)."""
        if self.state is LinkState.STREAMING:
            return self._t_ref_ns + self.loss_timeout_ns
        if self.state is LinkState.STARTING:
            return self._t_ref_ns + self.first_frame_timeout_ns
        return None

    def check(self, now_ns: int) -> str | None:
        """The reason when the link has just become lost, else None."""
        if self.state is LinkState.STREAMING:
            limit = self.loss_timeout_ns
            what = "no frame"
        elif self.state is LinkState.STARTING:
            limit = self.first_frame_timeout_ns
            what = "no first frame"
        else:
            return None
        silence = now_ns - self._t_ref_ns
        if silence > limit:
            self.lost()
            return f"{what} for {silence / 1e9:.3f} s (limit {limit / 1e9:.3f} s)"
        return None

    def lost(self) -> None:
        self.state = LinkState.LOST

    def resumed(self, now_ns: int) -> None:
        """Frames flow again on the same session (the silence was a stall, not a loss)."""
        self.state = LinkState.STREAMING
        self._t_ref_ns = now_ns

    def stopped(self) -> None:
        self.state = LinkState.DOWN


class Backoff:
    """Exponential back-off: initial, initial * factor, ... capped at ``max_s``."""

    def __init__(self, initial_s: float, max_s: float, factor: float = 2.0) -> None:
        if initial_s <= 0 or max_s < initial_s or factor < 1.0:
            raise ValueError(
                f"back-off needs 0 < initial_s <= max_s and factor >= 1, got "
                f"initial_s={initial_s}, max_s={max_s}, factor={factor}"
            )
        self.initial_s = initial_s
        self.max_s = max_s
        self.factor = factor
        self._next_s = initial_s
        self.attempts = 0

    def next(self) -> float:
        """The delay before the next attempt (and advance)."""
        d = self._next_s
        self._next_s = min(self._next_s * self.factor, self.max_s)
        self.attempts += 1
        return d

    def reset(self) -> None:
        self._next_s = self.initial_s
        self.attempts = 0

"""Vehicle clocks behind one interface, in integer nanoseconds.

- ``RealClock``: host time, monotonic, expressed on the Unix epoch of start-up.
- ``SimClock``: simulated time that only moves when told (``advance_to``) or when its pacer
  (``run``) moves it, at a real-time factor or as fast as possible (jumping from one sleeper's
  deadline to the next). Sleepers are woken in deadline order.
- ``ReplayClock``: a ``SimClock`` driven by the timestamps of a recording.

No module reads ``time.time()`` on its own: nodes use ``ctx.clock``. Wall-time measurements of
the software itself (loop lag, benchmarks) use ``time.perf_counter`` and are not vehicle time.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import time
from typing import Protocol, runtime_checkable

__all__ = ["Clock", "RealClock", "SimClock", "ReplayClock", "NS_PER_S", "seconds_to_ns"]

NS_PER_S = 1_000_000_000


def seconds_to_ns(t_s: float) -> int:
    return int(round(t_s * NS_PER_S))


@runtime_checkable
class Clock(Protocol):
    """What every node may ask of time."""

    @property
    def kind(self) -> str: ...

    def now_ns(self) -> int: ...

    async def sleep_until(self, t_ns: int) -> None: ...

    async def sleep(self, dt_ns: int) -> None: ...


class RealClock:
    """Host time: monotonic (immune to NTP steps) but offset to read as Unix-epoch ns."""

    kind = "real"

    def __init__(self) -> None:
        self._offset_ns = time.time_ns() - time.monotonic_ns()

    def now_ns(self) -> int:
        return time.monotonic_ns() + self._offset_ns

    async def sleep_until(self, t_ns: int) -> None:
        dt = t_ns - self.now_ns()
        if dt > 0:
            await asyncio.sleep(dt / NS_PER_S)
        else:
            await asyncio.sleep(0)

    async def sleep(self, dt_ns: int) -> None:
        await asyncio.sleep(max(dt_ns, 0) / NS_PER_S)


class SimClock:
    """Stepped simulated time.

    Parameters
    ----------
    start_ns:
        Initial simulated time [ns].
    """

    kind = "sim"

    def __init__(self, start_ns: int = 0) -> None:
        self._now = int(start_ns)
        self._heap: list[tuple[int, int, asyncio.Future[None]]] = []
        self._seq = itertools.count()
        self._new_sleeper: asyncio.Event | None = None

    def now_ns(self) -> int:
        return self._now

    @property
    def sleepers(self) -> int:
        return sum(1 for _, _, f in self._heap if not f.done())

    def next_deadline_ns(self) -> int | None:
        """Earliest pending sleeper deadline, or None."""
        while self._heap and self._heap[0][2].done():
            heapq.heappop(self._heap)  # cancelled sleepers
        return self._heap[0][0] if self._heap else None

    async def sleep_until(self, t_ns: int) -> None:
        if t_ns <= self._now:
            await asyncio.sleep(0)
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        heapq.heappush(self._heap, (int(t_ns), next(self._seq), fut))
        if self._new_sleeper is not None:
            self._new_sleeper.set()
        await fut

    async def sleep(self, dt_ns: int) -> None:
        await self.sleep_until(self._now + max(int(dt_ns), 0))

    def advance_to(self, t_ns: int) -> int:
        """Move time forward to ``t_ns`` and wake every sleeper due by then.

        Returns the number of sleepers woken. Time never goes backwards.
        """
        if t_ns < self._now:
            raise ValueError(f"SimClock cannot go backwards: now {self._now} ns, asked {t_ns} ns")
        self._now = int(t_ns)
        woken = 0
        while self._heap and self._heap[0][0] <= self._now:
            _, _, fut = heapq.heappop(self._heap)
            if not fut.done():
                fut.set_result(None)
                woken += 1
        return woken

    def advance(self, dt_ns: int) -> int:
        return self.advance_to(self._now + int(dt_ns))

    async def run(
        self,
        rate: float | None = 1.0,
        until_ns: int | None = None,
        idle_step_ns: int = 10_000_000,
        settle_yields: int = 3,
    ) -> None:
        """Pace simulated time.

        ``rate`` is the real-time factor (2.0 = twice as fast as real time); ``None`` runs as
        fast as possible, jumping to the next sleeper once woken tasks have had
        ``settle_yields`` loop iterations to run. With a finite rate and no sleepers, time moves
        in ``idle_step_ns`` steps. Returns at ``until_ns`` (or runs until cancelled).
        """
        if rate is not None and rate <= 0:
            raise ValueError(f"rate must be > 0 or None, got {rate}")
        self._new_sleeper = asyncio.Event()
        wall0 = time.perf_counter()
        sim0 = self._now
        try:
            while until_ns is None or self._now < until_ns:
                nxt = self.next_deadline_ns()
                if nxt is None:
                    if rate is None:
                        if until_ns is not None:
                            self.advance_to(until_ns)
                            break
                        self._new_sleeper.clear()
                        await self._new_sleeper.wait()
                        continue
                    nxt = self._now + idle_step_ns
                if until_ns is not None:
                    nxt = min(nxt, until_ns)
                if rate is not None:
                    wall_target = wall0 + (nxt - sim0) / (rate * NS_PER_S)
                    delay = wall_target - time.perf_counter()
                    if delay > 0:
                        self._new_sleeper.clear()
                        try:
                            # an earlier sleeper may arrive while we wait: re-plan then
                            await asyncio.wait_for(self._new_sleeper.wait(), delay)
                            continue
                        except TimeoutError:
                            pass
                self.advance_to(max(nxt, self._now))
                for _ in range(settle_yields):
                    await asyncio.sleep(0)
        finally:
            self._new_sleeper = None


class ReplayClock(SimClock):
    """Simulated clock driven by a recording's timestamps (``advance_to`` per message)."""

    kind = "replay"

"""In-process message bus: typed topics with an explicit queue policy per topic.

One bus per daemon, owned by the asyncio event loop. Policies:

- ``Latest()``: a subscriber sees only the newest message (state topics); an unread message that
  is overwritten counts as dropped for that subscriber.
- ``Fifo(maxlen)``: a bounded queue per subscriber (sensor streams); when full, the oldest
  message is dropped and counted.

``publish`` may be called from any thread: from a foreign thread (a Numba worker, a Zenoh or
serial callback) the delivery is handed to the loop with ``loop.call_soon_threadsafe``.
Subscribers read with ``async for msg in sub``, ``await sub.get()``, ``sub.poll()`` or
``sub.drain()``. ``Bus.stats()`` gives per-topic rates, queue depths and drop counts for the
monitor.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections import deque
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

__all__ = [
    "Latest",
    "Fifo",
    "Policy",
    "Topic",
    "Subscription",
    "Bus",
    "BusClosed",
    "TopicStats",
]

T = TypeVar("T")


@dataclass(frozen=True, slots=True)
class Latest:
    """Keep only the newest message per subscriber."""


@dataclass(frozen=True, slots=True)
class Fifo:
    """Bounded first-in-first-out queue per subscriber; the oldest message is dropped when full."""

    maxlen: int = 256

    def __post_init__(self) -> None:
        if self.maxlen < 1:
            raise ValueError(f"Fifo.maxlen must be >= 1, got {self.maxlen}")


Policy = Latest | Fifo


@dataclass(frozen=True, slots=True, eq=False)
class Topic(Generic[T]):
    """A named, typed channel. Two topics are the same only if they are the same object."""

    name: str
    msg_type: type[T]
    policy: Policy = Latest()


class BusClosed(Exception):
    """Raised by ``Subscription.get`` once the bus (or the subscription) is closed."""


@dataclass(frozen=True, slots=True)
class TopicStats:
    name: str
    msg_type: str
    policy: str
    published: int
    rate_hz: float
    subscribers: int
    queued: int
    dropped: int


class Subscription(Generic[T]):
    """One subscriber's view of a topic (see the module docstring for the policies)."""

    __slots__ = (
        "topic",
        "_fifo",
        "_maxlen",
        "_latest",
        "_has_latest",
        "_waiter",
        "_closed",
        "_bus",
        "dropped",
        "received",
    )

    def __init__(self, bus: Bus, topic: Topic[T]) -> None:
        self.topic = topic
        self._bus = bus
        policy = topic.policy
        self._maxlen = policy.maxlen if isinstance(policy, Fifo) else 0
        self._fifo: deque[T] = deque()
        self._latest: T | None = None
        self._has_latest = False
        self._waiter: asyncio.Future[None] | None = None
        self._closed = False
        self.dropped = 0
        self.received = 0

    # -- delivery side (event-loop thread only) --------------------------------------------
    def _deliver(self, msg: T) -> None:
        if self._maxlen:
            q = self._fifo
            if len(q) >= self._maxlen:
                q.popleft()
                self.dropped += 1
            q.append(msg)
        else:
            if self._has_latest:
                self.dropped += 1
            self._latest = msg
            self._has_latest = True
        w = self._waiter
        if w is not None:
            self._waiter = None
            if not w.done():
                w.set_result(None)

    def _close(self) -> None:
        self._closed = True
        w = self._waiter
        if w is not None:
            self._waiter = None
            if not w.done():
                w.set_result(None)

    # -- reading side ----------------------------------------------------------------------
    @property
    def pending(self) -> int:
        """Messages waiting to be read."""
        return len(self._fifo) if self._maxlen else int(self._has_latest)

    def poll(self) -> T | None:
        """Return the next message without waiting, or None when there is none."""
        if self._maxlen:
            if self._fifo:
                self.received += 1
                return self._fifo.popleft()
            return None
        if self._has_latest:
            self._has_latest = False
            msg = self._latest
            self._latest = None
            self.received += 1
            return msg
        return None

    def drain(self) -> list[T]:
        """Return every waiting message at once (oldest first)."""
        if self._maxlen:
            out = list(self._fifo)
            self._fifo.clear()
            self.received += len(out)
            return out
        msg = self.poll()
        return [] if msg is None else [msg]

    async def get(self) -> T:
        """Wait for the next message; raises BusClosed when closed and empty."""
        while True:
            msg = self.poll()
            if msg is not None:
                return msg
            if self._closed:
                raise BusClosed(self.topic.name)
            fut: asyncio.Future[None] = self._bus.loop.create_future()
            self._waiter = fut
            try:
                await fut
            finally:
                if self._waiter is fut:
                    self._waiter = None

    def __aiter__(self) -> AsyncIterator[T]:
        return self

    async def __anext__(self) -> T:
        try:
            return await self.get()
        except BusClosed:
            raise StopAsyncIteration from None

    def close(self) -> None:
        """Stop receiving; pending messages can still be read."""
        self._bus._unsubscribe(self)
        self._close()


class _TopicState:
    __slots__ = ("topic", "subs", "published", "last", "rate_mark_t", "rate_mark_n", "rate_hz")

    def __init__(self, topic: Topic[Any]) -> None:
        self.topic = topic
        self.subs: tuple[Subscription[Any], ...] = ()
        self.published = 0
        self.last: Any = None
        self.rate_mark_t = time.monotonic()
        self.rate_mark_n = 0
        self.rate_hz = 0.0


class Bus:
    """The daemon's message bus. Create it inside the running loop, or pass ``loop``."""

    def __init__(self, loop: asyncio.AbstractEventLoop | None = None) -> None:
        self.loop = loop if loop is not None else asyncio.get_running_loop()
        self._loop_thread: int | None = None
        self._topics: dict[str, _TopicState] = {}
        self._closed = False
        self._lock = threading.Lock()
        if loop is None:
            self._loop_thread = threading.get_ident()
        else:
            loop.call_soon_threadsafe(self._bind_thread)

    def _bind_thread(self) -> None:
        self._loop_thread = threading.get_ident()

    def _state(self, topic: Topic[Any]) -> _TopicState:
        st = self._topics.get(topic.name)
        if st is None:
            with self._lock:
                st = self._topics.get(topic.name)
                if st is None:
                    st = _TopicState(topic)
                    self._topics[topic.name] = st
        if st.topic is not topic:
            raise ValueError(
                f"topic name {topic.name!r} is already registered with a different definition "
                f"({st.topic.msg_type.__name__}, {st.topic.policy}); "
                f"got ({topic.msg_type.__name__}, {topic.policy})"
            )
        return st

    def subscribe(self, topic: Topic[T]) -> Subscription[T]:
        """Create a subscription; call from the loop thread."""
        st = self._state(topic)
        sub: Subscription[T] = Subscription(self, topic)
        if self._closed:
            sub._close()
        else:
            st.subs = (*st.subs, sub)
        return sub

    def _unsubscribe(self, sub: Subscription[Any]) -> None:
        st = self._topics.get(sub.topic.name)
        if st is not None:
            st.subs = tuple(s for s in st.subs if s is not sub)

    def publish(self, topic: Topic[T], msg: T) -> None:
        """Publish ``msg``; thread-safe (foreign threads are marshalled onto the loop)."""
        if not isinstance(msg, topic.msg_type):
            raise TypeError(
                f"topic {topic.name!r} carries {topic.msg_type.__name__}, got {type(msg).__name__}"
            )
        if threading.get_ident() == self._loop_thread:
            self._publish_local(topic, msg)
        else:
            self.loop.call_soon_threadsafe(self._publish_local, topic, msg)

    def _publish_local(self, topic: Topic[T], msg: T) -> None:
        if self._closed:
            return
        st = self._topics.get(topic.name)
        if st is None or st.topic is not topic:
            st = self._state(topic)
        st.published += 1
        st.last = msg
        for sub in st.subs:
            sub._deliver(msg)

    def latest(self, topic: Topic[T]) -> T | None:
        """The last message published on ``topic`` (None before the first)."""
        st = self._topics.get(topic.name)
        if st is None:
            return None
        last: T | None = st.last
        return last

    def topics(self) -> list[Topic[Any]]:
        return [st.topic for st in self._topics.copy().values()]  # copy: safe from any thread

    def stats(self) -> list[TopicStats]:
        """Per-topic introspection; rates are averaged since the previous call (>= 0.5 s)."""
        now = time.monotonic()
        out = []
        for st in list(self._topics.values()):
            dt = now - st.rate_mark_t
            if dt >= 0.5:
                st.rate_hz = (st.published - st.rate_mark_n) / dt
                st.rate_mark_t, st.rate_mark_n = now, st.published
            subs = st.subs
            out.append(
                TopicStats(
                    name=st.topic.name,
                    msg_type=st.topic.msg_type.__name__,
                    policy=type(st.topic.policy).__name__.lower(),
                    published=st.published,
                    rate_hz=st.rate_hz,
                    subscribers=len(subs),
                    queued=sum(s.pending for s in subs),
                    dropped=sum(s.dropped for s in subs),
                )
            )
        return out

    def close(self) -> None:
        """Close every subscription; later publishes are ignored."""
        self._closed = True
        for st in self._topics.values():
            for sub in st.subs:
                sub._close()
            st.subs = ()

    @property
    def closed(self) -> bool:
        return self._closed

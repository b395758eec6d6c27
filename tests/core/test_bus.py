from __future__ import annotations

import asyncio
import threading
from dataclasses import dataclass

import pytest

from usm_autonomy.core.bus import Bus, BusClosed, Fifo, Latest, Topic


@dataclass(frozen=True)
class Msg:
    t_ns: int


FIFO: Topic[Msg] = Topic("test/fifo", Msg, Fifo(4))
LATEST: Topic[Msg] = Topic("test/latest", Msg, Latest())


async def test_fifo_keeps_order_and_counts_drops() -> None:
    bus = Bus()
    sub = bus.subscribe(FIFO)
    for i in range(6):
        bus.publish(FIFO, Msg(i))
    assert sub.dropped == 2
    assert [m.t_ns for m in sub.drain()] == [2, 3, 4, 5]
    assert sub.poll() is None


async def test_latest_overwrites_and_counts_unread_as_dropped() -> None:
    bus = Bus()
    sub = bus.subscribe(LATEST)
    for i in range(3):
        bus.publish(LATEST, Msg(i))
    assert sub.dropped == 2
    assert (await sub.get()).t_ns == 2
    assert sub.poll() is None
    assert bus.latest(LATEST) == Msg(2)


async def test_each_subscriber_gets_every_fifo_message() -> None:
    bus = Bus()
    subs = [bus.subscribe(FIFO) for _ in range(3)]
    got: list[list[int]] = [[] for _ in subs]

    async def reader(i: int) -> None:
        async for m in subs[i]:
            got[i].append(m.t_ns)
            if m.t_ns == 9:
                return

    tasks = [asyncio.create_task(reader(i)) for i in range(3)]
    for i in range(10):
        bus.publish(FIFO, Msg(i))
        await asyncio.sleep(0)
    await asyncio.wait_for(asyncio.gather(*tasks), 2)
    assert got == [list(range(10))] * 3


async def test_publish_from_worker_thread_is_delivered_on_loop_thread() -> None:
    bus = Bus()
    sub = bus.subscribe(Topic("test/thread", Msg, Fifo(1000)))
    loop_thread = threading.get_ident()
    seen_threads: set[int] = set()

    def worker() -> None:
        for i in range(500):
            bus.publish(sub.topic, Msg(i))

    th = threading.Thread(target=worker)
    th.start()
    out = []
    while len(out) < 500:
        m = await asyncio.wait_for(sub.get(), 2)
        seen_threads.add(threading.get_ident())
        out.append(m.t_ns)
    th.join()
    assert out == list(range(500))
    assert seen_threads == {loop_thread}


async def test_wrong_type_is_refused() -> None:
    bus = Bus()
    with pytest.raises(TypeError, match="carries Msg"):
        bus.publish(FIFO, "not a message")  # type: ignore[arg-type]


async def test_same_name_different_definition_is_refused() -> None:
    bus = Bus()
    bus.subscribe(FIFO)
    other: Topic[Msg] = Topic("test/fifo", Msg, Latest())
    with pytest.raises(ValueError, match="already registered"):
        bus.subscribe(other)


async def test_close_ends_iteration_and_get_raises() -> None:
    bus = Bus()
    sub = bus.subscribe(FIFO)

    async def consume() -> list[int]:
        return [m.t_ns async for m in sub]

    task = asyncio.create_task(consume())
    bus.publish(FIFO, Msg(1))
    await asyncio.sleep(0)
    bus.close()
    assert await asyncio.wait_for(task, 1) == [1]
    with pytest.raises(BusClosed):
        await sub.get()
    bus.publish(FIFO, Msg(2))  # ignored after close, no error


async def test_unsubscribe_stops_delivery() -> None:
    bus = Bus()
    a, b = bus.subscribe(FIFO), bus.subscribe(FIFO)
    a.close()
    bus.publish(FIFO, Msg(1))
    assert a.poll() is None
    assert b.poll() == Msg(1)


async def test_stats_report_rates_queues_and_drops() -> None:
    bus = Bus()
    bus.subscribe(FIFO)
    for i in range(10):
        bus.publish(FIFO, Msg(i))
    (st,) = [s for s in bus.stats() if s.name == "test/fifo"]
    assert st.published == 10
    assert st.queued == 4
    assert st.dropped == 6
    assert st.subscribers == 1
    assert st.policy == "fifo"


def test_fifo_maxlen_must_be_positive() -> None:
    with pytest.raises(ValueError):
        Fifo(0)

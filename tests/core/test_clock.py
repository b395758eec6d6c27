from __future__ import annotations

import asyncio

import pytest

from usm_autonomy.core.clock import Clock, RealClock, ReplayClock, SimClock


async def test_sim_clock_wakes_sleepers_in_deadline_order() -> None:
    clock = SimClock(0)
    woke: list[tuple[str, int]] = []

    async def sleeper(name: str, t: int) -> None:
        await clock.sleep_until(t)
        woke.append((name, clock.now_ns()))

    tasks = [asyncio.create_task(sleeper(n, t)) for n, t in (("b", 200), ("a", 100), ("c", 300))]
    await asyncio.sleep(0)
    assert clock.next_deadline_ns() == 100
    clock.advance_to(150)
    await asyncio.sleep(0)
    assert woke == [("a", 150)]
    clock.advance_to(300)
    await asyncio.gather(*tasks)
    assert [n for n, _ in woke] == ["a", "b", "c"]


async def test_sim_clock_never_goes_backwards() -> None:
    clock = SimClock(1000)
    with pytest.raises(ValueError, match="backwards"):
        clock.advance_to(10)


async def test_run_as_fast_as_possible_jumps_between_deadlines() -> None:
    clock = SimClock(0)
    ticks: list[int] = []

    async def ticker() -> None:
        for _ in range(100):
            await clock.sleep(10_000_000)  # 10 ms of sim time
            ticks.append(clock.now_ns())

    t = asyncio.create_task(ticker())
    await asyncio.wait_for(clock.run(rate=None, until_ns=1_000_000_000), 5)
    await t
    assert ticks == [10_000_000 * (i + 1) for i in range(100)]


async def test_run_at_rate_advances_faster_than_real_time() -> None:
    clock = SimClock(0)
    real = RealClock()
    r0 = real.now_ns()
    await asyncio.wait_for(clock.run(rate=50.0, until_ns=1_000_000_000), 5)
    assert clock.now_ns() == 1_000_000_000
    # 1 s of sim time at 50x; the ratio (not a timing bound) shows it ran faster than real time
    assert (real.now_ns() - r0) < 1_000_000_000


async def test_cancelled_sleepers_are_discarded() -> None:
    clock = SimClock(0)
    t = asyncio.create_task(clock.sleep_until(100))
    await asyncio.sleep(0)
    t.cancel()
    await asyncio.gather(t, return_exceptions=True)
    assert clock.next_deadline_ns() is None


async def test_clocks_share_one_interface() -> None:
    for c in (RealClock(), SimClock(), ReplayClock()):
        assert isinstance(c, Clock)
        assert isinstance(c.now_ns(), int)
    assert ReplayClock().kind == "replay"
    rc = RealClock()
    a = rc.now_ns()
    await rc.sleep(1_000_000)
    assert rc.now_ns() > a


def test_rate_must_be_positive() -> None:
    async def go() -> None:
        await SimClock().run(rate=0.0, until_ns=1)

    with pytest.raises(ValueError):
        asyncio.run(go())

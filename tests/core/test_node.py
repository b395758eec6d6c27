from __future__ import annotations

import asyncio
import json
import logging

from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import SimClock
from usm_autonomy.core.logsetup import JsonFormatter, journald_priority
from usm_autonomy.core.looplag import LoopLagMonitor, lag_stats
from usm_autonomy.core.messages import HealthLevel
from usm_autonomy.core.node import Node, NodeContext, RestartPolicy, Supervisor, WorkerPool
from usm_autonomy.core.topics import HEALTH, LOOP_LAG


def make_ctx() -> NodeContext:
    return NodeContext(Bus(), SimClock(), WorkerPool(1))


class Flaky(Node):
    name = "flaky"
    restart_policy = RestartPolicy(max_restarts=2, backoff_s=0.001)

    def __init__(self, ctx: NodeContext, fail_times: int) -> None:
        super().__init__(ctx)
        self.fail_times = fail_times
        self.runs = 0
        self.stopped = False

    async def run(self) -> None:
        self.runs += 1
        if self.runs <= self.fail_times:
            raise RuntimeError(f"boom {self.runs}")

    async def stop(self) -> None:
        self.stopped = True


async def test_failing_node_is_restarted_and_reported() -> None:
    ctx = make_ctx()
    health = ctx.bus.subscribe(HEALTH)
    sup = Supervisor(ctx)
    node = sup.add(Flaky(ctx, fail_times=2))
    await sup.start_all()
    await asyncio.sleep(0.1)
    assert node.runs == 3
    levels = [h.level for h in health.drain()]
    assert levels == [HealthLevel.DEGRADED, HealthLevel.DEGRADED]
    assert sup.status["flaky"].restarts == 2
    await sup.stop_all()
    assert node.stopped
    ctx.workers.shutdown()


async def test_exhausted_restarts_escalate() -> None:
    ctx = make_ctx()
    health = ctx.bus.subscribe(HEALTH)
    escalated: list[str] = []

    async def escalate(node: Node, exc: BaseException) -> None:
        escalated.append(f"{node.name}: {exc}")

    sup = Supervisor(ctx, escalate=escalate)
    sup.add(Flaky(ctx, fail_times=10))
    await sup.start_all()
    await asyncio.sleep(0.2)
    assert escalated == ["flaky: boom 3"]
    last = health.drain()[-1]
    assert last.level is HealthLevel.FAILED and "gave up" in last.message
    await sup.stop_all()
    ctx.workers.shutdown()


async def test_stop_all_cancels_running_nodes() -> None:
    ctx = make_ctx()

    class Forever(Node):
        name = "forever"
        cancelled = False

        async def run(self) -> None:
            try:
                await asyncio.Event().wait()
            except asyncio.CancelledError:
                Forever.cancelled = True
                raise

    sup = Supervisor(ctx)
    sup.add(Forever(ctx))
    await sup.start_all()
    await asyncio.sleep(0)
    await sup.stop_all()
    assert Forever.cancelled
    ctx.workers.shutdown()


async def test_worker_pool_runs_off_the_loop_thread() -> None:
    import threading

    pool = WorkerPool(2)
    here = threading.get_ident()
    there = await pool.run(threading.get_ident)
    assert there != here
    assert await pool.run(sum, [1, 2, 3]) == 6
    pool.shutdown()


async def test_loop_lag_monitor_sees_a_blocking_callback() -> None:
    import time

    ctx = make_ctx()
    lag = ctx.bus.subscribe(LOOP_LAG)
    health = ctx.bus.subscribe(HEALTH)
    mon = LoopLagMonitor(ctx, period_s=0.005, report_s=0.2, warn_p99_ms=20.0)
    task = asyncio.create_task(mon.run())
    await asyncio.sleep(0.05)
    time.sleep(0.12)  # deliberately block the loop for 120 ms
    stats = await asyncio.wait_for(lag.get(), 2)
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)
    assert stats.max_ms > 50.0
    assert any(h.level is HealthLevel.DEGRADED for h in health.drain())
    ctx.workers.shutdown()


def test_lag_stats_of_empty_window() -> None:
    assert lag_stats([]) == (0.0, 0.0, 0.0)
    p50, p99, mx = lag_stats([1.0, 2.0, 3.0])
    assert p50 == 2.0 and mx == 3.0 and 2.9 < p99 <= 3.0


def test_json_log_lines_carry_journald_priority() -> None:
    rec = logging.LogRecord("usm", logging.WARNING, __file__, 1, "lag %d ms", (30,), None)
    rec.fields = {"node": "x"}
    line = JsonFormatter().format(rec)
    assert line.startswith("<4>")
    doc = json.loads(line[3:])
    assert doc["msg"] == "lag 30 ms" and doc["node"] == "x" and doc["level"] == "warning"
    assert [journald_priority(v) for v in (10, 20, 30, 40, 50)] == [7, 6, 4, 3, 2]

"""Event-loop lag monitor.

A timer asks to be woken every ``period_s`` of wall time; how late it actually wakes is the loop
lag (time some callback held the loop). Every ``report_s`` the window's p50/p99/max go out on
``daemon/loop_lag`` and health turns DEGRADED while p99 exceeds ``warn_p99_ms``. Lag is about
the host, so it is measured on ``time.perf_counter`` even under the simulated clock.
"""

from __future__ import annotations

import asyncio
import time

import numpy as np

from usm_autonomy.core.messages import HealthLevel, LoopLag
from usm_autonomy.core.node import Node, NodeContext
from usm_autonomy.core.topics import LOOP_LAG

__all__ = ["LoopLagMonitor", "lag_stats"]


def lag_stats(lags_ms: list[float]) -> tuple[float, float, float]:
    """(p50, p99, max) of a window of lag samples [ms]; zeros for an empty window."""
    if not lags_ms:
        return 0.0, 0.0, 0.0
    a = np.asarray(lags_ms)
    p50, p99 = np.percentile(a, [50.0, 99.0])
    return float(p50), float(p99), float(a.max())


class LoopLagMonitor(Node):
    name = "loop_lag"

    def __init__(
        self,
        ctx: NodeContext,
        period_s: float = 0.01,
        report_s: float = 1.0,
        warn_p99_ms: float = 20.0,
    ) -> None:
        super().__init__(ctx)
        if period_s <= 0 or report_s < period_s:
            raise ValueError("loop-lag monitor needs 0 < period_s <= report_s")
        self.period_s = period_s
        self.report_s = report_s
        self.warn_p99_ms = warn_p99_ms
        self.last: LoopLag | None = None
        self._degraded = False

    async def run(self) -> None:
        window: list[float] = []
        t_report = time.perf_counter() + self.report_s
        while True:
            t0 = time.perf_counter()
            await asyncio.sleep(self.period_s)
            t1 = time.perf_counter()
            window.append(max(0.0, (t1 - t0 - self.period_s) * 1e3))
            if t1 >= t_report:
                p50, p99, mx = lag_stats(window)
                self.last = LoopLag(self.ctx.clock.now_ns(), p50, p99, mx, len(window))
                self.ctx.bus.publish(LOOP_LAG, self.last)
                degraded = p99 > self.warn_p99_ms
                if degraded != self._degraded:
                    self._degraded = degraded
                    if degraded:
                        msg = f"event-loop lag p99 {p99:.1f} ms > {self.warn_p99_ms:.1f} ms"
                        self.log.warning(msg)
                        self.report(HealthLevel.DEGRADED, msg)
                    else:
                        self.report(HealthLevel.OK, f"event-loop lag p99 {p99:.1f} ms")
                window.clear()
                t_report = t1 + self.report_s

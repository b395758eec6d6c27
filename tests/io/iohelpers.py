"""Shared helpers for the io tests: synthetic streams and a deterministic node.

Imported by the test modules (``tests/io`` is put on ``sys.path`` by conftest.py) and run as a
script by the subprocess tests.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import numpy as np

from usm_autonomy.core import messages as m
from usm_autonomy.core import topics as T
from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import SimClock
from usm_autonomy.core.node import Node, NodeContext, WorkerPool

__all__ = [
    "imu_sample",
    "stereo_frame",
    "DeadReckoner",
    "make_ctx",
    "stop_task",
    "read_messages",
]


def imu_sample(i: int, t_ns: int) -> m.ImuSample:
    """Deterministic IMU sample number i (values exercise float bits, not only integers)."""
    w = np.array([0.01 * np.sin(0.1 * i), 0.02 * np.cos(0.07 * i), 0.1 + 1e-3 * i / 7.0])
    a = np.array([0.1 * np.cos(0.05 * i), -0.05, 9.81 + 1e-4 * i])
    return m.ImuSample(t_ns, w, a, counter=i, temperature_c=20.0 + (i // 50) * 0.5, status=i % 3)


def stereo_frame(seq: int, t_ns: int, h: int = 48, w: int = 64) -> m.StereoFrame:
    rng = np.random.default_rng(seq)
    left = rng.integers(0, 255, (h, w), dtype=np.uint8)
    right = None if seq % 5 == 4 else rng.integers(0, 255, (h, w), dtype=np.uint8)
    return m.StereoFrame(t_ns, seq, left, right)


class DeadReckoner(Node):
    """Deterministic stand-in for an estimator: integrates IMU rates into an attitude-ish pose.

    Publishes one Odometry per IMU sample; the output depends on every input bit and order.
    """

    name = "dead_reckoner"

    def __init__(self, ctx: NodeContext) -> None:
        super().__init__(ctx)
        self._sub = ctx.bus.subscribe(T.IMU)

    async def run(self) -> None:
        p = np.zeros(3)
        v = np.zeros(3)
        last: int | None = None
        async for s in self._sub:
            dt = 0.0 if last is None else (s.t_ns - last) * 1e-9
            last = s.t_ns
            v = v + (s.accel_m_s2 - np.array([0.0, 0.0, 9.81])) * dt
            p = p + v * dt + 0.5 * s.omega_rad_s * dt * dt
            self.ctx.bus.publish(
                T.ODOMETRY,
                m.Odometry(s.t_ns, "map", p.copy(), np.array([1.0, 0.0, 0.0, 0.0]), v.copy()),
            )


def make_ctx(start_ns: int = 1_000_000_000) -> tuple[NodeContext, SimClock]:
    clock = SimClock(start_ns)
    return NodeContext(Bus(), clock, WorkerPool(1)), clock


async def stop_task(task: asyncio.Task[Any]) -> None:
    task.cancel()
    try:
        await task
    except asyncio.CancelledError:
        pass


def read_messages(path: Path, topics: list[str] | None = None) -> list[tuple[str, int, bytes]]:
    """(channel, log time, data) of every message of a finished MCAP file, in log-time order."""
    from mcap.reader import make_reader

    with path.open("rb") as f:
        return [
            (ch.topic, msg.log_time, bytes(msg.data))
            for _, ch, msg in make_reader(f).iter_messages(topics=topics, log_time_order=True)
        ]

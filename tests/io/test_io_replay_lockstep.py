"""Replay lockstep: a node working on a frame in a worker sees exactly the recorded messages.

``FrameCounter`` takes a frame, reads how many IMU samples reached it so far, and works on the
frame in a worker thread for a while. Fed as fast as possible without lockstep, the IMU samples
recorded after the frame keep arriving during that work, so what the node has seen at the next
frame depends on the machine; with lockstep (the default) it is exactly the recorded count.
"""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path

import pytest
from iohelpers import imu_sample, make_ctx, read_messages, stereo_frame

from usm_autonomy.core import messages as m
from usm_autonomy.core import topics as T
from usm_autonomy.core.node import Node, NodeContext, Supervisor
from usm_autonomy.io.recorder import RecorderNode
from usm_autonomy.io.replay import ReplayError, ReplayOptions, TrackedWorkerPool, replay
from usm_autonomy.io.settings import RecordingSection
from usm_autonomy.io.sources import open_source

N_FRAMES = 12
IMU_PER_FRAME = 6


class FrameCounter(Node):
    """Publishes, per frame, the number of IMU samples it had received when the frame came."""

    name = "frame_counter"

    def __init__(self, ctx: NodeContext) -> None:
        super().__init__(ctx)
        self._frames = ctx.bus.subscribe(T.STEREO)
        self._imu = ctx.bus.subscribe(T.IMU)
        self.seen = 0

    async def _count_imu(self) -> None:
        async for _ in self._imu:
            self.seen += 1

    async def run(self) -> None:
        counter = asyncio.get_running_loop().create_task(self._count_imu())
        try:
            async for f in self._frames:
                n = self.seen
                await self.ctx.workers.run(time.sleep, 0.02)  # the frame's work, off the loop
                self.ctx.bus.publish(
                    T.EVENTS, m.Event(f.t_ns, "frame_counter", "counted", json.dumps([f.seq, n]))
                )
        finally:
            counter.cancel()


async def _record(out: Path) -> Path:
    ctx, clock = make_ctx()
    sup = Supervisor(ctx)
    rec = RecorderNode(ctx, RecordingSection(enabled=True), directory=out)
    sup.add(rec)
    await rec.configure()
    sup.start(rec)
    await asyncio.sleep(0)
    for i in range(N_FRAMES):
        clock.advance(48_000_000)
        ctx.bus.publish(T.STEREO, stereo_frame(i, clock.now_ns()))
        await asyncio.sleep(0)  # the recorder stamps it before the clock moves on
        for k in range(IMU_PER_FRAME):
            clock.advance(1_000_000)
            ctx.bus.publish(T.IMU, imu_sample(IMU_PER_FRAME * i + k, clock.now_ns()))
            await asyncio.sleep(0)
    await asyncio.sleep(0.05)
    await sup.stop_all()
    return rec.writer.stats.files[0]


def _counts(path: Path) -> list[list[int]]:
    out = []
    for _, _, d in read_messages(path, ["mission/events"]):
        out.append(json.loads(json.loads(d)["reason"]))
    return out


async def test_lockstep_feeds_each_frame_exactly_the_recorded_messages(tmp_path: Path) -> None:
    original = await _record(tmp_path / "a")
    s = await replay(
        open_source(original),
        ReplayOptions(nodes=["counter"], output_dir=tmp_path / "b"),
        cfg=object(),
        factories={"counter": lambda cfg, ctx: [FrameCounter(ctx)]},
    )
    order = [ch for ch, _, _ in read_messages(original, ["sensors/stereo/left", "sensors/imu"])]
    frames_at = [k for k, ch in enumerate(order) if ch == "sensors/stereo/left"]
    expected = [[i, order[:k].count("sensors/imu")] for i, k in enumerate(frames_at)]
    assert [e[1] for e in expected] == [IMU_PER_FRAME * i for i in range(N_FRAMES)]
    # frame i is processed having seen exactly the samples recorded before it, nothing later
    assert _counts(s.files[0]) == expected


async def test_worker_count_and_bad_options(tmp_path: Path) -> None:
    pool = TrackedWorkerPool(1)
    try:
        assert pool.in_flight == 0
        job = asyncio.ensure_future(pool.run(time.sleep, 0.05))
        await asyncio.sleep(0.01)
        assert pool.in_flight == 1
        await job
        assert pool.in_flight == 0
    finally:
        pool.shutdown()
    original = await _record(tmp_path / "a")
    with pytest.raises(ReplayError, match="workers must be >= 1"):
        await replay(open_source(original), ReplayOptions(workers=0), cfg=object(), factories={})

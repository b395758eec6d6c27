"""Subprocess bodies for the io tests (run as ``python iohelpers_procs.py MODE DIR ...``).

- ``fill DIR fsize|enospc|minfree``: record until the file system (or RLIMIT_FSIZE) refuses,
  then report the recorder's state and that the event loop still runs, as one JSON line;
- ``crash DIR``: record, close a chunk through a mission-state change, write more into the
  open chunk, print what was written and SIGKILL itself.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from iohelpers import imu_sample, make_ctx, stereo_frame, stop_task  # noqa: E402

from usm_autonomy.core import messages as m  # noqa: E402
from usm_autonomy.core import topics as T  # noqa: E402
from usm_autonomy.io.recorder import RecorderNode  # noqa: E402
from usm_autonomy.io.repair import scan  # noqa: E402
from usm_autonomy.io.settings import RecordingSection  # noqa: E402


async def fill(directory: Path, kind: str) -> None:
    ctx, clock = make_ctx()
    health = ctx.bus.subscribe(T.HEALTH)
    min_free = {"fsize": 0.0, "enospc": 0.0, "minfree": 1.0}[kind]
    rec = RecorderNode(
        ctx,
        RecordingSection(enabled=True, chunk_s=0.01, chunk_max_mb=0.05, min_free_mb=min_free),
        directory=directory,
        rescan_s=0.02,
    )
    await rec.configure()
    task = asyncio.create_task(rec.run())
    ticks = 0

    async def other_work() -> None:  # stands in for the rest of the daemon
        nonlocal ticks
        while True:
            await asyncio.sleep(0.005)
            ticks += 1

    other = asyncio.create_task(other_work())
    for i in range(400):
        if rec.writer.failed:
            break
        clock.advance(50_000_000)
        ctx.bus.publish(T.STEREO, stereo_frame(i, clock.now_ns(), 96, 128))
        await asyncio.sleep(0.01)
    await asyncio.wait_for(task, 5.0)
    before = ticks
    await asyncio.sleep(0.1)
    await rec.stop()
    await stop_task(other)
    levels = [h for h in health.drain() if h.source == "recorder"]
    chunks_ok = 0
    if rec.writer.stats.files and rec.writer.stats.files[0].exists():
        chunks_ok = scan(rec.writer.stats.files[0])[0].chunks_ok
    print(
        json.dumps(
            {
                "failed": rec.writer.failed,
                "error": rec.writer.error,
                "health": levels[-1].level.name if levels else "",
                "loop_alive": ticks > before,
                "chunks_ok": chunks_ok,
            }
        )
    )


async def crash(directory: Path) -> None:
    ctx, clock = make_ctx()
    rec = RecorderNode(
        ctx, RecordingSection(enabled=True, chunk_s=30.0), directory=directory, rescan_s=0.05
    )
    await rec.configure()
    task = asyncio.create_task(rec.run())
    w = rec.writer

    async def until(cond) -> None:  # type: ignore[no-untyped-def]
        for _ in range(5000):
            if cond():
                return
            await asyncio.sleep(0.002)
        raise TimeoutError("writer did not catch up")

    await until(lambda: w.stats.messages >= 1)  # the recorder's own health message
    base = w.stats.messages
    for i in range(100):
        clock.advance(8_000_000)
        ctx.bus.publish(T.IMU, imu_sample(i, clock.now_ns()))
    await until(lambda: w.stats.messages >= base + 100)
    ctx.bus.publish(T.MISSION_STATE, m.MissionState(clock.now_ns(), "DP", "IDLE", "x"))
    await until(lambda: w.stats.fsyncs >= 1)
    for i in range(100, 137):
        clock.advance(8_000_000)
        ctx.bus.publish(T.IMU, imu_sample(i, clock.now_ns()))
    await until(lambda: w.stats.messages >= base + 138)
    print(
        json.dumps(
            {"file": str(w.stats.files[0]), "closed": 100, "published": 137, "open_chunk": 37}
        ),
        flush=True,
    )
    os.kill(os.getpid(), signal.SIGKILL)
    await stop_task(task)


if __name__ == "__main__":
    mode, d = sys.argv[1], Path(sys.argv[2])
    if mode == "fill":
        asyncio.run(fill(d, sys.argv[3]))
    else:
        asyncio.run(crash(d))

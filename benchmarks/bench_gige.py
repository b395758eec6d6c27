"""GigE camera benchmark against real ``arv-fake-gv-camera-0.8`` peers on this host.

Figures (target in brackets):
- A: two cameras, 644 x 482 Mono8, free running at 20.83 Hz: frames/s per camera [20.83],
  incomplete and dropped frames [0], CPU per frame of this process (receiver threads + loop);
- B: headroom: one camera at the highest rate the fake sustains, frames/s and loss;
- C: stereo node, software-triggered: receive-to-publish latency p50/p99 (last packet in the
  receiver thread -> StereoFrame published on the bus), pairs;
- D: camera loss with the default 100 ms window: kill -> camera_lost event [<= 100 ms after
  the last frame], restart -> camera_restored, worst event-loop stall meanwhile;
- E: camera-offset routine of section 5.1.1 (``syncboard.camera_offset``, fed as the node
  feeds it) on synthetic trigger/image streams: worst error over 1000 trials [<= 0.1 ms].

Run: ``.venv/bin/python benchmarks/bench_gige.py``. Needs ``aravis-tools`` (apt); the two-camera
parts use 127.0.0.1 and a second loopback address, 127.0.0.2 (added to lo as root).
"""

from __future__ import annotations

import asyncio
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "gige"))  # the fake-camera process helper

from gige_peers import FAKE_CAMERA, FakeCamera, second_loopback_ipv4  # noqa: E402

from usm_autonomy.config.schema import CameraSection  # noqa: E402
from usm_autonomy.core.bus import Bus  # noqa: E402
from usm_autonomy.core.clock import RealClock  # noqa: E402
from usm_autonomy.core.messages import Event  # noqa: E402
from usm_autonomy.core.node import NodeContext, WorkerPool  # noqa: E402
from usm_autonomy.core.topics import EVENTS, STEREO  # noqa: E402
from usm_autonomy.drivers.gige.camera import CameraSettings, GigECamera  # noqa: E402
from usm_autonomy.drivers.gige.config import GigESection  # noqa: E402
from usm_autonomy.drivers.gige.node import StereoCameraNode, make_stereo_camera_node  # noqa: E402
from usm_autonomy.drivers.syncboard.camera_offset import CameraOffsetCalibrator  # noqa: E402

RATE_HZ = 20.83
MS = 1e6


def line(name: str, value: str, target: object) -> None:
    print(f"  {name:<44} {value:>22}   target {target}")


async def acquire(cams: list[GigECamera], seconds: float) -> dict[str, object]:
    for c in cams:
        await c.start()
    counts = {c.name: 0 for c in cams}

    async def drain(c: GigECamera) -> None:
        while True:
            await c.next_frame()
            counts[c.name] += 1

    await asyncio.sleep(0.5)  # settle; then measure
    for c in cams:
        while True:
            try:
                c._queue.popleft()  # drop what queued during settling
            except IndexError:
                break
    before = {c.name: (c.stats.frames, c.stats.incomplete, c.stats.dropped) for c in cams}
    tasks = [asyncio.get_running_loop().create_task(drain(c)) for c in cams]
    cpu0, t0 = time.process_time(), time.perf_counter()
    await asyncio.sleep(seconds)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - t0
    for t in tasks:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
    out: dict[str, object] = {}
    for c in cams:
        f0, i0, d0 = before[c.name]
        out[c.name] = (
            (c.stats.frames - f0) / wall,
            c.stats.incomplete - i0,
            c.stats.dropped - d0,
        )
        await c.stop()
    total = sum(int(v[0] * wall) for v in out.values())  # type: ignore[index]
    out["cpu_ms_per_frame"] = 1e3 * cpu / max(total, 1)
    out["cpu_share"] = cpu / wall
    out["rcvbuf"] = cams[0].stats.rcvbuf_bytes
    return out


async def part_a(ips: list[str]) -> None:
    print(f"A. {len(ips)} camera(s), 644 x 482 Mono8, free running at {RATE_HZ} Hz, 5 s")
    s = CameraSettings(trigger_source="Off", frame_rate_hz=RATE_HZ, exposure_s=0.002)
    cams = [GigECamera(ip, s, name=f"cam{i}") for i, ip in enumerate(ips)]
    r = await acquire(cams, 5.0)
    for c in cams:
        fps, inc, drop = r[c.name]  # type: ignore[misc]
        line(f"{c.name} ({c.device_ip}) frames/s", f"{fps:.2f}", f"{RATE_HZ}")
        line(f"{c.name} incomplete / dropped frames", f"{inc} / {drop}", "0 / 0")
    line("CPU per frame (this process)", f"{r['cpu_ms_per_frame']:.2f} ms", "-")
    line("CPU share of one core", f"{100 * r['cpu_share']:.1f} %", "-")  # type: ignore[operator]
    line("stream socket receive buffer", f"{r['rcvbuf']} B", ">= 1 frame burst")


async def part_b(ip: str) -> None:
    print("B. headroom: one camera, 644 x 482 Mono8, free running at 200 Hz asked, 3 s")
    s = CameraSettings(trigger_source="Off", frame_rate_hz=200.0, exposure_s=0.0005)
    cam = GigECamera(ip, s, name="fast", queue_frames=64)
    r = await acquire([cam], 3.0)
    fps, inc, drop = r["fast"]  # type: ignore[misc]
    line("frames/s", f"{fps:.1f}", f">= {2 * RATE_HZ:.2f} (2 x rig)")
    line("incomplete / dropped frames", f"{inc} / {drop}", "0 / 0")
    line("CPU per frame", f"{r['cpu_ms_per_frame']:.2f} ms", "-")
    line("throughput", f"{fps * 644 * 482 / 1e6:.1f} MB/s", "-")


def _ctx() -> NodeContext:
    return NodeContext(Bus(), RealClock(), WorkerPool(1))


async def part_c(ips: list[str]) -> None:
    print("C. stereo node, software trigger at 6.25 Hz (the fake answers on a 40 ms tick), 4 s")
    ctx = _ctx()
    s = CameraSettings(trigger_source="Software")
    left = GigECamera(ips[0], s, name="left", clock_ns=ctx.clock.now_ns)
    right = GigECamera(ips[-1], s, name="right", clock_ns=ctx.clock.now_ns)
    cfg = GigESection(  # the settings of the fake-camera tests (tests/gige)
        trigger_source="Software",
        trigger_rate_hz=6.25,
        max_latency_s=0.14,
        pair_wait_s=0.12,
        loss_timeout_s=0.5,
    )
    node = StereoCameraNode(ctx, left, right, cfg)
    sub = ctx.bus.subscribe(STEREO)
    await node.configure()
    task = asyncio.get_running_loop().create_task(node.run())
    await asyncio.wait_for(node.wait_ready(), 5.0)
    node.stats.latency_ns.clear()
    published, pairs = node.stats.published, node.pairer.stats.pairs
    await asyncio.sleep(4.0)
    published, pairs = node.stats.published - published, node.pairer.stats.pairs - pairs
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)
    await node.stop()
    sub.close()
    lat = np.array(node.stats.latency_ns, dtype=float) / MS
    line("stereo frames published (paired)", f"{published} ({pairs})", "25 (25)")
    line("receive-to-publish latency p50", f"{np.percentile(lat, 50):.2f} ms", "-")
    line("receive-to-publish latency p99", f"{np.percentile(lat, 99):.2f} ms", "-")
    print("     (pairs wait for the later camera; the fakes answer triggers 0-45 ms apart)")


async def part_d(fakes: list[FakeCamera]) -> None:
    print(f"D. loss detection, default window 100 ms, cameras free running at {RATE_HZ} Hz")
    ctx = _ctx()
    gige = GigESection(
        left_ip=fakes[0].ip,
        right_ip=fakes[-1].ip,
        trigger_source="Off",
        reconnect_backoff_s=0.05,
        reconnect_backoff_max_s=0.4,
    )
    node = make_stereo_camera_node(ctx, CameraSection(shutter_s=0.002), gige)
    events = ctx.bus.subscribe(EVENTS)
    lags: list[tuple[float, float]] = []  # (wall time, how late a 2 ms sleep woke)

    async def lag_probe() -> None:
        while True:
            t = time.perf_counter()
            await asyncio.sleep(0.002)
            lags.append((t, time.perf_counter() - t - 0.002))

    probe = asyncio.get_running_loop().create_task(lag_probe())
    await asyncio.sleep(1.0)  # baseline: the loop with nothing else to do, on this machine
    t_node = time.perf_counter()
    await node.configure()
    task = asyncio.get_running_loop().create_task(node.run())
    await asyncio.wait_for(node.wait_ready(), 5.0)
    published, pairs, t0 = node.stats.published, node.pairer.stats.pairs, time.perf_counter()
    await asyncio.sleep(2.0)
    dt = time.perf_counter() - t0
    rate, pair_rate = (
        (node.stats.published - published) / dt,
        (node.pairer.stats.pairs - pairs) / dt,
    )
    line("node: stereo frames/s (pairs/s), free running", f"{rate:.2f} ({pair_rate:.2f})", RATE_HZ)
    detect, restore, silence = [], [], []
    outages: list[tuple[float, float]] = []
    victim = fakes[0]
    spurious: list[str] = []

    async def left_event(name: str, timeout_s: float) -> Event:
        """The next ``name`` event of the left camera; anything else is counted as spurious."""
        while True:
            ev = await asyncio.wait_for(events.get(), timeout_s)
            if ev.name == name and ev.reason.startswith("left"):
                return ev
            spurious.append(f"{ev.name}: {ev.reason}")

    for _ in range(3):
        events.drain()
        last_frame = node.watch["left"]._t_ref_ns
        t_kill = time.perf_counter()
        await asyncio.to_thread(victim.kill)
        ev = await left_event("camera_lost", 5.0)
        detect.append((time.perf_counter() - t_kill) * 1e3)
        silence.append((ev.t_ns - max(last_frame, node.watch["left"]._t_ref_ns)) / MS)
        t_start = time.perf_counter()
        await asyncio.to_thread(victim.start)  # the helper polls the fake until it answers
        await left_event("camera_restored", 10.0)
        restore.append((time.perf_counter() - t_start) * 1e3)
        outages.append((t_kill, time.perf_counter()))
        await asyncio.sleep(0.5)
    probe.cancel()
    task.cancel()
    await asyncio.gather(probe, task, return_exceptions=True)
    await node.stop()
    line("last frame -> camera_lost event, worst", f"{max(silence):.1f} ms", "<= 100 ms + 1 ms")
    line(
        "kill -> camera_lost event, mean / worst",
        f"{np.mean(detect):.0f} / {max(detect):.0f} ms",
        "-",
    )
    line("restart -> camera_restored, worst", f"{max(restore):.0f} ms", "back-off bounded")
    n_spurious = sum(e.startswith("camera_lost") for e in spurious)
    line("spurious losses of the running camera", f"{n_spurious}", "0")
    for e in spurious:
        print(f"     {e}")
    during = np.array([lag for t, lag in lags if any(a <= t <= b for a, b in outages)]) * 1e3
    steady = np.array([lag for t, lag in lags if t_node <= t < outages[0][0]]) * 1e3
    idle = np.array([lag for t, lag in lags if t < t_node]) * 1e3
    for name, v in (("idle baseline", idle), ("streaming", steady), ("loss + reconnect", during)):
        line(
            f"event-loop lag p99 / max, {name}",
            f"{np.percentile(v, 99):.1f} / {v.max():.1f} ms",
            "<< 100 ms",
        )


def part_e() -> None:
    print("E. camera offset, section 5.1.1 (2 s triggers, 1 s window, median of 10), 1000 trials")
    rng = np.random.default_rng(0)
    errors = []
    for _ in range(1000):
        est = CameraOffsetCalibrator()
        offset = int(rng.integers(0, 10**18))
        t = int(rng.integers(0, 10**12))
        for k in range(14):
            t_trig = t + k * 2 * 10**9
            t_cam = t_trig - offset + int(rng.normal(0, 20_000))  # 20 us exposure-start jitter
            if rng.random() < 0.1:
                continue  # image lost
            est.add_trigger(t_trig, t_trig + int(rng.uniform(0.1, 3) * MS))
            est.add_frame(t_cam, t_trig + int(rng.uniform(5, 600) * MS))
        if est.result is not None:
            errors.append(abs(est.result.offset_ns - offset))
    err = np.array(errors) / MS
    line("trials with an estimate", f"{len(errors)} / 1000", "those with >= 10 matches")
    line(
        "offset error p50 / worst",
        f"{np.median(err) * 1e3:.1f} / {err.max() * 1e3:.1f} us",
        "<= 100 us",
    )


async def main() -> int:
    binary = shutil.which(FAKE_CAMERA)
    if binary is None:
        print(f"{FAKE_CAMERA} not found: apt-get install aravis-tools", file=sys.stderr)
        return 2
    second = second_loopback_ipv4()
    ips = ["127.0.0.1"] + ([second] if second else [])
    with tempfile.TemporaryDirectory() as tmp:
        fakes = [FakeCamera(binary, ip, f"BENCH{i}", Path(tmp)).start() for i, ip in enumerate(ips)]
        try:
            print(f"fake cameras at {', '.join(ips)}")
            await part_a(ips)
            await part_b(ips[0])
            await part_c(ips)
            await part_d(fakes)
        finally:
            for f in fakes:
                f.kill()
    part_e()
    return 0


if __name__ == "__main__":
    raise SystemExit(asyncio.run(main()))

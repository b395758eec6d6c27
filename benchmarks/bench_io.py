"""Operations benchmarks: telemetry latency over Zenoh, recording cost, replay speed.

Run: ``.venv/bin/python benchmarks/bench_io.py [--seconds S]``. Targets (issue 7):

1. pose at 50 Hz and state at 10 Hz to a second process on loopback: one-way latency
   p99 <= 2 ms, no loss (the vehicle side runs the real bridge: bus -> Zenoh bridge -> session;
   the topside subscribes in this process and stamps arrival in the Zenoh callback; latency =
   arrival - the source time in the attachment, both host clock on one host);
2. recording every sensor topic of a mission (IMU 125 Hz, stereo 2 x 644x482 mono at 20.83 Hz,
   depth 10 Hz, odometry 20 Hz) costs <= 5 % of one core (process CPU time with the recorder
   minus without, over the same synthetic streams on the real clock);
3. replay of that recording with the SLAM node re-run runs >= 1x real time (the daemon's
   ``slam`` node group, else ``SlamNode`` built from the sensors configuration; a stand-in IMU
   integrator only when the SLAM package is missing; the output says which).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from usm_autonomy.core import messages as m
from usm_autonomy.core import topics as T
from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import RealClock
from usm_autonomy.core.node import Node, NodeContext, Supervisor, WorkerPool
from usm_autonomy.io.keyspace import KeySpace, unpack_attachment
from usm_autonomy.io.recorder import RecorderNode
from usm_autonomy.io.settings import IoSection, RecordingSection, TelemetrySection, ZenohSection

log = logging.getLogger("bench_io")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# -- 1. telemetry latency ------------------------------------------------------------------
async def vehicle(port: int, seconds: float) -> None:
    """Vehicle side: bus + Zenoh bridge, odometry at 50 Hz, daemon status at 10 Hz."""
    from usm_autonomy.io.zenoh_bridge import ZenohBridge
    from usm_autonomy.mission.hsm import MissionStateMachine

    bus = Bus()
    clock = RealClock()
    ctx = NodeContext(bus, clock, WorkerPool(1), logging.getLogger("vehicle"))
    io = IoSection(
        zenoh=ZenohSection(enabled=True, listen=[f"tcp/127.0.0.1:{port}"]),
        telemetry=TelemetrySection(rates_hz={"slam/odometry": 50.0}, state_period_s=0.1),
    )
    bridge = ZenohBridge(ctx, io, "usm1", hsm=MissionStateMachine(), rescan_s=0.1)
    await bridge.configure()
    task = asyncio.create_task(bridge.run())
    print("READY", flush=True)
    sys.stdin.readline()  # the topside is subscribed
    loop = asyncio.get_running_loop()
    t_next = loop.time()
    t_end = t_next + seconds
    k = 0
    while loop.time() < t_end:
        k += 1
        bus.publish(
            T.ODOMETRY,
            m.Odometry(
                clock.now_ns(),
                "map",
                np.array([k * 0.01, 0.0, 5.0]),
                np.array([1.0, 0.0, 0.0, 0.0]),
                np.zeros(3),
            ),
        )
        t_next += 0.02
        await asyncio.sleep(max(0.0, t_next - loop.time()))
    await asyncio.sleep(0.3)
    print("SENT", k, bridge._tm["slam/odometry"].sent, flush=True)
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)
    await bridge.stop()


def bench_latency(seconds: float) -> dict[str, Any]:
    from usm_autonomy.io.monitor import client_config, open_client

    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, __file__, "--vehicle", str(port), "--seconds", str(seconds)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None and proc.stdin is not None
    if not proc.stdout.readline().startswith("READY"):
        raise RuntimeError("vehicle process did not start")
    ks = KeySpace("usm1")
    rx: dict[str, list[tuple[int, int]]] = {"pose": [], "state": []}
    lock = threading.Lock()

    def cb(kind: str) -> Any:
        def on(s: Any) -> None:
            t_rx = time.time_ns()
            seq, t_src, _ = (
                unpack_attachment(s.attachment.to_bytes()) if s.attachment else (0, 0, 0)
            )
            with lock:
                rx[kind].append((seq, t_rx - t_src))

        return on

    session = open_client(client_config([f"tcp/127.0.0.1:{port}"]))
    subs = [
        session.declare_subscriber(ks.telemetry("slam/odometry"), cb("pose")),
        session.declare_subscriber(ks.status, cb("state")),
    ]
    time.sleep(0.5)
    proc.stdin.write("go\n")
    proc.stdin.flush()
    out, _ = proc.communicate(timeout=seconds + 30)
    sent = int(next(ln for ln in out.splitlines() if ln.startswith("SENT")).split()[2])
    for s in subs:
        s.undeclare()
    session.close()
    res: dict[str, Any] = {}
    for kind, vals in rx.items():
        seqs = [s for s, _ in vals]
        lat = np.array([d for _, d in vals], dtype=np.float64) / 1e6
        gaps = sum(b - a - 1 for a, b in zip(seqs, seqs[1:], strict=False) if b > a + 1)
        res[kind] = {
            "received": len(vals),
            "lost_in_sequence": int(gaps),
            "p50_ms": float(np.percentile(lat, 50)) if len(lat) else float("nan"),
            "p99_ms": float(np.percentile(lat, 99)) if len(lat) else float("nan"),
            "max_ms": float(lat.max()) if len(lat) else float("nan"),
        }
    res["pose"]["sent"] = sent
    return res


# -- 2. recording cost ---------------------------------------------------------------------
def _frames(n: int, h: int = 482, w: int = 644) -> list[tuple[np.ndarray, np.ndarray]]:
    """Stereo pairs of a textured scene panning slowly: right = left shifted by 12 px
    (3 m at the default camera), plus sensor noise; distinct frames, so nothing repeats
    within a chunk and compression sees realistic data."""
    import cv2

    rng = np.random.default_rng(1)
    tex = cv2.GaussianBlur(rng.normal(128, 60, (h + 40, w + 4 * n + 40)), (0, 0), 1.5)
    tex = np.clip(tex, 0, 255)
    out = []
    for k in range(n):
        x = 4 * k
        left = tex[20 : 20 + h, x : x + w]
        right = tex[20 : 20 + h, x + 12 : x + 12 + w]  # a point at u in the left is at u - 12
        out.append(
            tuple(
                np.clip(im + rng.normal(0, 2, im.shape), 0, 255).astype(np.uint8)
                for im in (left, right)
            )
        )
    return out  # type: ignore[return-value]


async def _mission(
    seconds: float,
    record_dir: Path | None,
    frames: list[tuple[np.ndarray, np.ndarray]],
    warmup_s: float = 1.5,
    compression: str = "zstd",
) -> dict[str, Any]:
    bus = Bus()
    clock = RealClock()
    ctx = NodeContext(bus, clock, WorkerPool(1), logging.getLogger("bench"))
    sup = Supervisor(ctx)
    rec = None
    if record_dir is not None:
        rec = RecorderNode(
            ctx,
            RecordingSection(enabled=True, topics=["sensors/*", "slam/*"], compression=compression),
            directory=record_dir,
        )
        sup.add(rec)
        await rec.configure()
        sup.start(rec)
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    t_meas = t0 + warmup_s  # first use of each message type generates rosbags code: skip it
    cpu0 = None
    i = 0
    period = 1.0 / 125.0
    while True:
        t_next = t0 + i * period
        now = loop.time()
        if cpu0 is None and now >= t_meas:
            cpu0 = time.process_time()
        if now - t_meas >= seconds:
            break
        if t_next > now:
            await asyncio.sleep(t_next - now)
        t = clock.now_ns()
        w = np.array([0.01 * np.sin(i * 0.01), 0.002, 0.05])
        bus.publish(T.IMU, m.ImuSample(t, w, np.array([0.0, 0.0, 9.81]), counter=i))
        if i % 6 == 0:
            k = (i // 6) % len(frames)
            bus.publish(T.STEREO, m.StereoFrame(t, i // 6, *frames[k]))
        if i % 12 == 0:
            bus.publish(T.DEPTH, m.DepthSample(t, 20.0 + 0.01 * np.sin(i * 1e-3)))
        if i % 6 == 3:
            bus.publish(
                T.ODOMETRY,
                m.Odometry(
                    t, "map", np.array([i * 1e-3, 0, 20.0]), np.array([1.0, 0, 0, 0]), np.zeros(3)
                ),
            )
        i += 1
    wall = loop.time() - t_meas
    cpu = time.process_time() - (cpu0 if cpu0 is not None else 0.0)
    await sup.stop_all()
    res = {"wall_s": wall, "cpu_s": cpu, "imu": i}
    if rec is not None:
        st = rec.writer.stats
        res.update(
            files=[str(p) for p in st.files],
            messages=st.messages,
            dropped=st.dropped,
            chunks=st.chunks,
            raw_chunks=st.raw_chunks,
            mb=sum(Path(p).stat().st_size for p in st.files) / 1e6,
        )
    return res


def bench_recording(seconds: float, tmp: Path) -> dict[str, Any]:
    """Recording cost with zstd (the default) and without compression, against a baseline."""
    frames = _frames(64)
    base = asyncio.run(_mission(seconds, None, frames))
    rec = asyncio.run(_mission(seconds, tmp / "rec", frames))
    raw = asyncio.run(_mission(seconds, tmp / "raw", frames, compression="none"))
    base2 = asyncio.run(_mission(seconds, None, frames))
    base_cpu = min(base["cpu_s"] / base["wall_s"], base2["cpu_s"] / base2["wall_s"])
    rec["core_pct"] = 100.0 * (rec["cpu_s"] / rec["wall_s"] - base_cpu)
    rec["raw_core_pct"] = 100.0 * (raw["cpu_s"] / raw["wall_s"] - base_cpu)
    rec["raw_mb"] = raw["mb"]
    rec["baseline_core_pct"] = 100.0 * base_cpu
    return rec


def _mission_messages(
    seconds: float, frames: list[tuple[np.ndarray, np.ndarray]]
) -> list[tuple[Any, Any, int]]:
    """The sensor streams of ``seconds`` of a mission as (topic, message, log time)."""
    out: list[tuple[Any, Any, int]] = []
    for i in range(int(seconds * 125)):
        t = 1_000_000_000 + i * 8_000_000
        w = np.array([0.01 * np.sin(i * 0.01), 0.002, 0.05])
        out.append((T.IMU, m.ImuSample(t, w, np.array([0.0, 0.0, 9.81]), counter=i), t))
        if i % 6 == 0:
            k = (i // 6) % len(frames)
            f = m.StereoFrame(t, i // 6, *frames[k])
            out.append((T.STEREO, f, t))
        if i % 12 == 0:
            out.append((T.DEPTH, m.DepthSample(t, 20.0 + 0.01 * np.sin(i * 1e-3)), t))
        if i % 6 == 3:
            o = m.Odometry(
                t, "map", np.array([i * 1e-3, 0, 20.0]), np.array([1.0, 0, 0, 0]), np.zeros(3)
            )
            out.append((T.ODOMETRY, o, t))
    return out


def bench_pipeline(seconds: float, tmp: Path, compression: str) -> float:
    """Process CPU per second of recorded data [% of one core], fed as fast as possible.

    No pacing and no other streams: the figure is the recorder's own work (hand-over, encoding,
    chunking, CRC, compression, writing), robust against a busy machine.
    """
    from usm_autonomy.io.recorder import RecordingWriter

    frames = _frames(64)
    settings = RecordingSection(enabled=True, compression=compression, queue_max_mb=4096)
    warm = RecordingWriter(settings, tmp / f"warm_{compression}")
    warm.start()
    for topic, msg, t in _mission_messages(0.5, frames):
        warm.submit(topic, msg, t)
    warm.close()  # the first use of each type generates rosbags code: not part of the figure
    msgs = _mission_messages(seconds, frames)
    w = RecordingWriter(settings, tmp / f"pipe_{compression}")
    cpu0 = time.process_time()
    w.start()
    for topic, msg, t in msgs:
        w.submit(topic, msg, t)
    w.close()
    return 100.0 * (time.process_time() - cpu0) / seconds


# -- 3. replay speed -----------------------------------------------------------------------
class ImuIntegrator(Node):
    """Stand-in estimator: dead-reckons every IMU sample and publishes odometry."""

    name = "imu_integrator"

    def __init__(self, ctx: NodeContext) -> None:
        super().__init__(ctx)
        self._sub = ctx.bus.subscribe(T.IMU)
        self._stereo = ctx.bus.subscribe(T.STEREO)

    async def run(self) -> None:
        async def frames() -> None:
            async for f in self._stereo:  # touches every image like a front end would
                float(f.left[::8, ::8].mean())

        task = asyncio.get_running_loop().create_task(frames())
        v = np.zeros(3)
        p = np.zeros(3)
        last = None
        try:
            async for s in self._sub:
                dt = 0.0 if last is None else (s.t_ns - last) * 1e-9
                last = s.t_ns
                v = v + (s.accel_m_s2 - np.array([0, 0, 9.81])) * dt
                p = p + v * dt
                self.ctx.bus.publish(
                    T.ODOMETRY,
                    m.Odometry(s.t_ns, "map", p.copy(), np.array([1.0, 0, 0, 0]), v.copy()),
                )
        finally:
            task.cancel()


def _slam_factory() -> Any:
    """The SLAM node group: the daemon's ``slam`` factory, else the SlamNode built directly."""
    from usm_autonomy.io.replay import default_factories

    fac = default_factories()
    if "slam" in fac:
        return fac["slam"]
    try:
        from usm_autonomy.slam.node import SlamNode
        from usm_autonomy.slam.odometry import StereoCamera
    except ImportError:
        return None

    def factory(cfg: Any, ctx: NodeContext) -> list[Node]:
        c = cfg.sensors.camera
        cam = StereoCamera(
            c.fx_px, c.fy_px, c.cx_px, c.cy_px, c.baseline_m, c.width_px, c.height_px
        )
        return [SlamNode(ctx, cam)]

    return factory


def bench_replay(files: list[str], tmp: Path) -> dict[str, Any]:
    from usm_autonomy.config.loader import load_config
    from usm_autonomy.io.replay import ReplayOptions, replay
    from usm_autonomy.io.sources import open_source

    slam = _slam_factory()
    name = "slam" if slam is not None else "stand-in"
    factories = {name: slam if slam is not None else (lambda cfg, ctx: [ImuIntegrator(ctx)])}
    src = open_source(Path(files[0]))
    opts = ReplayOptions(nodes=[name], output_dir=tmp / "replay")
    s = asyncio.run(replay(src, opts, cfg=load_config(), factories=factories))
    from mcap.reader import make_reader

    outputs = 0
    for p in s.files:
        with p.open("rb") as f:
            summ = make_reader(f).get_summary()
        if summ is not None and summ.statistics is not None:
            ids = {c.id for c in summ.channels.values() if c.topic == "slam/odometry"}
            outputs += sum(
                n for cid, n in summ.statistics.channel_message_counts.items() if cid in ids
            )
    return {
        "node": name,
        "odometry_out": outputs,
        "messages": s.messages,
        "vehicle_s": s.sim_s,
        "wall_s": s.wall_s,
        "speed_x": s.speed,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--vehicle", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if a.vehicle:
        asyncio.run(vehicle(a.vehicle, a.seconds))
        return
    logging.basicConfig(level=logging.WARNING)
    load = os.getloadavg()[0]
    print(f"bench_io: {a.seconds:g} s per figure, load average {load:.2f}, {os.cpu_count()} cores")
    src = np.ones(64_000_000, np.uint8)
    dst = np.empty_like(src)
    rates = []
    for _ in range(2):  # first touch (page faults) and warm
        t0 = time.perf_counter()
        np.copyto(dst, src)
        rates.append(src.nbytes / (time.perf_counter() - t0) / 1e9)
    print(
        f"memory copy (context for the recording figures): first touch {rates[0]:.2f} GB/s, "
        f"warm {rates[1]:.2f} GB/s"
    )
    del src, dst
    lat = bench_latency(a.seconds)
    for kind, target in (("pose", "p99 <= 2 ms, no loss"), ("state", "p99 <= 2 ms, no loss")):
        r = lat[kind]
        extra = f", sent {r['sent']}" if "sent" in r else ""
        print(
            f"telemetry {kind:5s}: received {r['received']}{extra}, lost {r['lost_in_sequence']}"
            f"; one-way p50 {r['p50_ms']:.3f} ms, p99 {r['p99_ms']:.3f} ms, max "
            f"{r['max_ms']:.3f} ms   [target {target}]"
        )
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        rec = bench_recording(a.seconds, tmp)
        print(
            f"recording: {rec['messages']} messages, {rec['mb']:.1f} MB, {rec['chunks']} chunks "
            f"({rec['raw_chunks']} stored raw), dropped {rec['dropped']}; cost "
            f"{rec['core_pct']:.2f} % of one core (baseline streams "
            f"{rec['baseline_core_pct']:.1f} %)   [target <= 5 %]"
        )
        print(
            f"recording, compression = none: {rec['raw_mb']:.1f} MB, cost "
            f"{rec['raw_core_pct']:.2f} % of one core   [target <= 5 %]"
        )
        for comp in ("zstd", "none"):
            pct = bench_pipeline(a.seconds, tmp, comp)
            print(
                f"recording pipeline alone, compression = {comp}: {pct:.2f} % of one core per "
                "second of data   [target <= 5 %]"
            )
        rep = bench_replay(rec["files"], tmp)
        print(
            f"replay ({rep['node']} re-run, {rep['odometry_out']} odometry outputs): "
            f"{rep['messages']} messages, "
            f"{rep['vehicle_s']:.2f} s of vehicle time in {rep['wall_s']:.2f} s = "
            f"x{rep['speed_x']:.2f} real time   [target >= 1x]"
        )
    if a.json:
        print(json.dumps({"latency": lat, "recording": rec, "replay": rep}, default=str))


if __name__ == "__main__":
    main()

"""A minimal vehicle process for the Zenoh tests and the benchmark.

``python zenoh_vehicle.py PORT [--zenoh-config F] [--odom-hz HZ] [--state-hz HZ]``: boots the
mission state machine to IDLE, runs the mission node, the io nodes (Zenoh bridge with the
command queryable) and synthetic odometry/state publishers on the real clock, prints
``READY <zid>`` and runs until its stdin closes.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
import threading
from pathlib import Path

import numpy as np

from usm_autonomy.core import messages as m
from usm_autonomy.core import topics as T
from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import RealClock
from usm_autonomy.core.node import NodeContext, Supervisor, WorkerPool
from usm_autonomy.io import build_io_nodes
from usm_autonomy.io.settings import IoSection, TelemetrySection, ZenohSection
from usm_autonomy.mission.daemon import MissionNode
from usm_autonomy.mission.hsm import MissionStateMachine


async def main(a: argparse.Namespace) -> None:
    hsm = MissionStateMachine()
    for trig in ("hardware_ok", "sensors_ok", "slam_initialised", "boot_complete"):
        await hsm.fire(trig, source="test")
    bus = Bus()
    clock = RealClock()
    ctx = NodeContext(bus, clock, WorkerPool(1), logging.getLogger("vehicle"))
    rates = {
        "slam/odometry": 0.0,
        "mission/state": 0.0,
        "daemon/health": 0.0,
        "slam/state": 0.0,
        "sensors/depth": 10.0,
        "operator/command": 0.0,
        "sensors/stereo": 2.0,
    }
    io = IoSection(
        zenoh=ZenohSection(
            enabled=True,
            config_file=a.zenoh_config or "",
            listen=[f"{a.scheme}/127.0.0.1:{a.port}"],
            ros2_mirror_prefix=a.mirror,
        ),
        telemetry=TelemetrySection(rates_hz=rates, state_period_s=0.5),
    )
    sup = Supervisor(ctx)
    nodes = [
        MissionNode(ctx, hsm),
        *build_io_nodes(io, "usm1", ctx, hsm, config_doc={"test": True}),
    ]
    for n in nodes:
        sup.add(n)
        await n.configure()
        sup.start(n)
    bridge = nodes[1]
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    threading.Thread(
        target=lambda: (sys.stdin.read(), loop.call_soon_threadsafe(stop.set)), daemon=True
    ).start()
    bus.publish(
        T.MAP_POINTS, m.MapPoints(clock.now_ns(), "map", np.arange(3), np.arange(9.0).reshape(3, 3))
    )
    # the labelled map of section 16.2: what the map query answers before slam/map_points
    from usm_autonomy.perception.semantic_node import SEMANTIC_CLOUD

    bus.publish(SEMANTIC_CLOUD, m.MapPoints(
        clock.now_ns(), "map", np.arange(5), np.arange(15.0).reshape(5, 3),
        labels=np.array([0, 0, -1, 1, 2]), certainty=np.full(5, 0.8)))
    bus.publish(T.HEALTH, m.Health(clock.now_ns(), "slam", m.HealthLevel.OK, "tracking"))
    print("READY", bridge.zid, flush=True)

    async def odom() -> None:
        k = 0
        period = 1.0 / a.odom_hz
        t_next = loop.time()
        while True:
            k += 1
            bus.publish(
                T.ODOMETRY,
                m.Odometry(
                    clock.now_ns(),
                    "map",
                    np.array([k * 0.01, 0, 5]),
                    np.array([1.0, 0, 0, 0]),
                    np.zeros(3),
                ),
            )
            if k % max(1, round(a.odom_hz / a.state_hz)) == 0:
                bus.publish(T.SLAM_STATE, m.SlamState(clock.now_ns(), m.SlamStatus.TRACKING))
            if a.stereo and k % 10 == 0:
                img = np.full((48, 64), k % 256, np.uint8)
                bus.publish(T.STEREO, m.StereoFrame(clock.now_ns(), k, img, img))
            t_next += period
            await asyncio.sleep(max(0.0, t_next - loop.time()))

    task = asyncio.create_task(odom())
    await stop.wait()
    task.cancel()
    await sup.stop_all()
    print("STATE", hsm.state, flush=True)


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("port", type=int)
    p.add_argument("--zenoh-config")
    p.add_argument("--scheme", default="tcp")
    p.add_argument("--odom-hz", type=float, default=50.0)
    p.add_argument("--state-hz", type=float, default=10.0)
    p.add_argument("--mirror", default="", help="ros2_mirror_prefix")
    p.add_argument("--stereo", action="store_true", help="publish stereo frames at 5 Hz")
    logging.basicConfig(level=logging.INFO, stream=sys.stderr)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    asyncio.run(main(p.parse_args()))

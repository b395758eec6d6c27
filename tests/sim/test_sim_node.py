"""SimulatorNode on the bus and the sim clock; the daemon factory."""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path

import numpy as np
import pytest

from usm_autonomy.config.loader import load_config
from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import NS_PER_S, SimClock
from usm_autonomy.core.messages import VelocityCommand
from usm_autonomy.core.node import NodeContext, WorkerPool
from usm_autonomy.core.topics import CMD_VELOCITY, DEPTH, IMU, JOINTS, ODOMETRY, STEREO
from usm_autonomy.sim.node import SimulatorNode, sim_nodes
from usm_autonomy.sim.scenarios import load_scenario
from usm_autonomy.sim.topics import TRUTH_CLOUD, TRUTH_FRAME, TRUTH_LINKS, TRUTH_PIPES, TRUTH_STATE


def _ctx() -> NodeContext:
    return NodeContext(Bus(), SimClock(0), WorkerPool(2), logging.getLogger("test.sim"))


def _quarter(name: str, **node: object):
    scn, path = load_scenario(name)
    upd = {"camera": scn.camera.model_copy(update={"preset": "quarter"})}
    if node:
        upd["node"] = scn.node.model_copy(update=node)
    return scn.model_copy(update=upd), path


async def _run(
    ctx: NodeContext, node: SimulatorNode, seconds: float, rate: float = 2.0, topics=()
) -> dict[str, list]:
    """Run the node under the sim clock; returns every message of ``topics`` by name."""
    await node.configure()
    await asyncio.wait_for(node.frames_ready(), 120)
    got: dict[str, list] = {t.name: [] for t in topics}

    async def collect(topic) -> None:  # type: ignore[no-untyped-def]
        async for msg in ctx.bus.subscribe(topic):
            got[topic.name].append(msg)

    loop = asyncio.get_running_loop()
    collectors = [loop.create_task(collect(t)) for t in topics]
    await asyncio.sleep(0)
    task = loop.create_task(node.run())
    clock = ctx.clock
    assert isinstance(clock, SimClock)
    try:
        await asyncio.wait_for(clock.run(rate=rate, until_ns=int(seconds * NS_PER_S)), 30)
        # lockstep rendering may lag the clock: wait until the node has caught up
        want = int(seconds * 125) - 6
        for _ in range(2000):
            if node.samples_published >= want and (
                node._inflight is None or node._inflight.done()
            ):
                break
            await asyncio.sleep(0.01)
    finally:
        for t in (task, *collectors):
            t.cancel()
        await asyncio.gather(task, *collectors, return_exceptions=True)
        await node.stop()
        ctx.workers.shutdown()
    return got


async def test_rig_node_publishes_sensors_truth_and_oracle_on_the_sim_clock() -> None:
    ctx = _ctx()
    scn, path = _quarter("pool_lin1")
    node = SimulatorNode(ctx, scn, path, oracle=True)
    bus = ctx.bus
    got = await _run(ctx, node, 1.0, topics=(IMU, DEPTH, STEREO, ODOMETRY, TRUTH_STATE,
                                             TRUTH_FRAME, TRUTH_LINKS, TRUTH_CLOUD))
    imu = got[IMU.name]
    assert 120 <= len(imu) <= 126
    dt = np.diff([m.t_ns for m in imu])
    assert np.all(dt == 8_000_000)
    assert np.linalg.norm(imu[0].accel_m_s2) == pytest.approx(9.81, abs=0.05)
    assert len(got[DEPTH.name]) == len(imu)
    frames = got[STEREO.name]
    assert 19 <= len(frames) <= 21
    assert [f.seq for f in frames] == list(range(frames[0].seq, frames[0].seq + len(frames)))
    assert frames[0].left.shape == (120, 161, 3) and frames[0].right is not None
    truth = got[TRUTH_FRAME.name]
    assert [t.seq for t in truth] == [f.seq for f in frames]
    assert all(f.t_ns == t.t_ns for f, t in zip(frames, truth, strict=True))
    odo = got[ODOMETRY.name]
    assert odo and all(o.source == "oracle" for o in odo)
    st = got[TRUTH_STATE.name]
    assert odo[-1].p_m == pytest.approx(st[len(odo) - 1].p_ned)
    assert got[TRUTH_LINKS.name][0].T_w_links.shape == (1, 4, 4)
    cloud = got[TRUTH_CLOUD.name][-1]
    assert np.linalg.norm(cloud.p_ned - cloud.origin_ned, axis=1).max() <= 7.0
    assert bus.latest(TRUTH_PIPES) is not None
    assert node.frames_dropped == 0 and node.frames_skipped_warmup == 0


async def test_usm_node_obeys_velocity_commands_and_publishes_joints() -> None:
    ctx = _ctx()
    scn, path = _quarter("pipe_field", render=False)
    node = SimulatorNode(ctx, scn, path)

    async def controller() -> None:
        while True:
            ctx.bus.publish(CMD_VELOCITY, VelocityCommand(
                ctx.clock.now_ns(), np.array([0.5, 0, 0, 0, 0, 0]), np.zeros(9)))
            await ctx.clock.sleep(20_000_000)

    ctl = asyncio.get_running_loop().create_task(controller())
    try:
        got = await _run(ctx, node, 2.0, rate=4.0, topics=(JOINTS, TRUTH_STATE))
    finally:
        ctl.cancel()
        await asyncio.gather(ctl, return_exceptions=True)
    st = got[TRUTH_STATE.name]
    moved = st[-1].p_ned - st[0].p_ned
    # 0.5 m/s after a 0.1 s lag, plus the scenario's current of (0.05, 0.03) m/s
    assert moved[0] == pytest.approx(0.5 * 2.0 - 0.05 + 0.1, abs=0.15)
    j = got[JOINTS.name]
    assert j and j[-1].q_rad.shape == (9,)
    assert ctx.bus.latest(ODOMETRY) is None  # no oracle unless asked


async def test_sim_nodes_factory_follows_the_daemon_config(repo: Path) -> None:
    cfg = load_config(repo / "configs" / "daemon.toml")
    ctx = _ctx()
    try:
        nodes = sim_nodes(cfg, ctx)
        assert len(nodes) == 1 and nodes[0].name.startswith("sim")
        node = nodes[0]
        assert isinstance(node, SimulatorNode)
        assert node.scn.name == cfg.mission.scenario
        assert node.oracle == (cfg.mission.localisation == "oracle")
        hw = cfg.daemon.model_copy(update={
            "daemon": cfg.daemon.daemon.model_copy(update={"source": "hardware"})})
        assert sim_nodes(type(cfg)(cfg.path, hw, cfg.vehicle, cfg.sensors, cfg.mission), ctx) == []
    finally:
        ctx.workers.shutdown()


@pytest.fixture
def factories():
    from usm_autonomy.mission import daemon as daemon_mod

    saved = dict(daemon_mod.NODE_FACTORIES)
    daemon_mod.NODE_FACTORIES.clear()
    yield daemon_mod.NODE_FACTORIES
    daemon_mod.NODE_FACTORIES.clear()
    daemon_mod.NODE_FACTORIES.update(saved)


TINY = """
name = "tiny"
platform = "usm"
[world]
kind = "seabed"
extent_x_m = [-6.0, 6.0]
extent_y_m = [-6.0, 6.0]
[world.seabed]
depth_m = 10.0
resolution_m = 0.2
[camera]
preset = "quarter"
mount_pitch_deg = -30.0
[usm]
start_m = [0.0, 0.0, 8.0]
"""


async def test_daemon_runs_the_simulator_as_the_vehicle(
    repo: Path, tmp_path: Path, factories
) -> None:
    import shutil

    from usm_autonomy.mission.daemon import Daemon

    for sub in ("vehicle", "sensors", "missions"):
        shutil.copytree(repo / "configs" / sub, tmp_path / sub)
    shutil.copy(repo / "configs" / "daemon.toml", tmp_path / "daemon.toml")
    mission = tmp_path / "missions" / "pipe_following.toml"
    text = mission.read_text().replace('scenario = "pipe_field"', 'scenario = "tiny"')
    mission.write_text(text.replace('kind = "pipe_inspection"', 'kind = "idle"'))
    (tmp_path / "scenarios").mkdir()
    (tmp_path / "scenarios" / "tiny.toml").write_text(TINY)
    cfg = load_config(tmp_path / "daemon.toml")  # the daemon's built-in factories bring the sim
    assert cfg.mission.scenario == "tiny" and cfg.mission.kind == "idle"
    d = Daemon(cfg, clock=SimClock(0))
    summary = await asyncio.wait_for(d.run(duration_s=4.0), 120)
    assert summary.exit_code == 0 and summary.states[-1] == "IDLE"
    assert d.supervisor is not None
    sim = next(n for n in d.supervisor.nodes if n.name == "sim")
    assert isinstance(sim, SimulatorNode) and sim.scn.name == "tiny"
    assert sim.samples_published >= 125
    assert all(s["restarts"] == 0 for s in d.supervisor.summary().values())

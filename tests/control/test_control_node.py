"""The control node on a real bus and sim clock, closing the loop through the kinematics."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np

from usm_autonomy.config.loader import load_config
from usm_autonomy.control.kinematics import UsmState, integrate_kinematics
from usm_autonomy.control.node import control_nodes
from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import SimClock
from usm_autonomy.core.geometry import rot_to_quat
from usm_autonomy.core.messages import JointState, MissionState, Odometry
from usm_autonomy.core.messages import Path as PathMsg
from usm_autonomy.core.node import NodeContext, WorkerPool
from usm_autonomy.core.topics import CMD_VELOCITY, EVENTS, JOINTS, MISSION_STATE, ODOMETRY, PATH

REPO = Path(__file__).resolve().parents[2]


async def _closed_loop(waypoints: np.ndarray, t_end_s: float) -> tuple[list, UsmState, object]:
    cfg = load_config(REPO / "configs" / "daemon.toml")
    clock = SimClock(0)
    ctx = NodeContext(Bus(), clock, WorkerPool(1))
    (node,) = control_nodes(cfg, ctx)
    geometry = node.law.geometry
    state = UsmState(np.eye(3), np.array([0.0, 0.2, 2.0]), np.zeros(geometry.n_joints))
    events = ctx.bus.subscribe(EVENTS)
    cmd_sub = ctx.bus.subscribe(CMD_VELOCITY)

    async def plant() -> None:
        nonlocal state
        dt_ns = 5_000_000
        while True:
            t = clock.now_ns()
            ctx.bus.publish(
                ODOMETRY,
                Odometry(
                    t, "ned", state.p_w, rot_to_quat(state.R_wb), np.zeros(3), source="oracle"
                ),
            )
            ctx.bus.publish(JOINTS, JointState(t, state.q))
            cmd = cmd_sub.poll()
            if cmd is not None:
                state = integrate_kinematics(
                    geometry, state, cmd.twist_b, cmd.joint_rates_rad_s, dt_ns / 1e9
                )
            await clock.sleep(dt_ns)

    ctx.bus.publish(PATH, PathMsg(0, 1, waypoints))
    tasks = [asyncio.create_task(node.run()), asyncio.create_task(plant())]
    await asyncio.sleep(0)
    ctx.bus.publish(MISSION_STATE, MissionState(0, "MOVE", "DP", "path_valid"))
    await clock.run(rate=None, until_ns=int(t_end_s * 1e9))
    for t in tasks:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
    ctx.workers.shutdown()
    return events.drain(), state, node


async def test_follows_a_straight_path_and_reports_goal_reached() -> None:
    wps = np.array([[-4.0, 0.0, 2.0], [3.0, 0.0, 2.0], [10.0, 0.0, 2.0]])  # body starts on it
    events, state, node = await _closed_loop(wps, 50.0)
    names = [e.name for e in events]
    assert "goal_reached" in names, names
    assert abs(state.p_w[1]) < 0.05 and abs(state.p_w[2] - 2.0) < 0.05  # on the line
    assert state.p_w[0] > 9.0
    assert node.missed_deadlines == 0 and node.steps > 4000


async def test_infeasible_path_is_refused_as_objective_unattainable() -> None:
    t = np.linspace(0, np.pi, 20)
    tight = np.c_[0.5 * np.cos(t), 0.5 * np.sin(t), np.full_like(t, 2.0)]  # kappa = 2 1/m
    events, _, node = await _closed_loop(tight, 1.0)
    unatt = [e for e in events if e.name == "objective_unattainable"]
    assert unatt and "curvature" in unatt[0].reason
    assert node.law.mode.value == "dp_full_body"


async def test_stale_odometry_stops_then_fresh_odometry_resumes() -> None:
    from usm_autonomy.control.modes import ControlMode

    cfg = load_config(REPO / "configs" / "daemon.toml")
    clock = SimClock(0)
    ctx = NodeContext(Bus(), clock, WorkerPool(1))
    (node,) = control_nodes(cfg, ctx)
    n = node.law.geometry.n_joints
    task = asyncio.create_task(node.run())
    await asyncio.sleep(0)

    def pose(t_ns: int) -> None:
        ctx.bus.publish(
            ODOMETRY,
            Odometry(t_ns, "ned", np.array([0.0, 0.0, 2.0]), np.array([1.0, 0, 0, 0]), np.zeros(3)),
        )
        ctx.bus.publish(JOINTS, JointState(t_ns, np.zeros(n)))

    pose(0)
    await clock.run(rate=None, until_ns=1_000_000_000)  # no new pose for 1 s: stale
    assert node.law.mode is ControlMode.STOPPING
    pose(clock.now_ns())
    await clock.run(rate=None, until_ns=1_050_000_000)
    assert node.law.mode is ControlMode.DP_FULL_BODY
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)
    ctx.workers.shutdown()

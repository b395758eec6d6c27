"""Mission report: state durations, PNG + HTML written from a trace collected on a real bus."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np

from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import SimClock
from usm_autonomy.core.messages import (
    Event,
    MissionState,
    OccupancyUpdate,
    Odometry,
)
from usm_autonomy.core.messages import Path as PathMsg
from usm_autonomy.core.node import NodeContext, WorkerPool
from usm_autonomy.core.topics import EVENTS, MISSION_STATE, OCCUPANCY, ODOMETRY, PATH
from usm_autonomy.inspection.topics import PIPE_POINTS, PipePoints
from usm_autonomy.mission.report import MissionReportNode, state_durations

S = 1_000_000_000


async def test_no_report_when_the_mission_never_started(tmp_path: Path) -> None:
    bus, workers = Bus(), WorkerPool(1)
    node = MissionReportNode(NodeContext(bus, SimClock(), workers), "idle", tmp_path / "r")
    bus.publish(MISSION_STATE, MissionState(0, "IDLE"))
    await asyncio.sleep(0)
    await node.stop()
    workers.shutdown()
    assert node.written is None and not (tmp_path / "r").exists()


def test_state_durations_accumulate_repeated_states() -> None:
    states = [(0, "IDLE", ""), (2 * S, "DP", "start"), (3 * S, "MOVE", "path_valid"),
              (7 * S, "DP", "goal_reached"), (8 * S, "IDLE", "complete")]
    d = state_durations(states, 10 * S)
    assert d == {"IDLE": 4.0, "DP": 2.0, "MOVE": 4.0}


async def test_report_node_writes_png_and_html_with_the_run(tmp_path: Path) -> None:
    bus, workers = Bus(), WorkerPool(1)
    node = MissionReportNode(NodeContext(bus, SimClock(), workers), "test mission", tmp_path)
    task = asyncio.get_running_loop().create_task(node.run())
    bus.publish(MISSION_STATE, MissionState(0, "IDLE"))
    bus.publish(MISSION_STATE, MissionState(1 * S, "DP", "IDLE", "start_mission"))
    for k in range(20):  # odometry is a Latest topic: the node samples it as it goes
        bus.publish(ODOMETRY, Odometry(k * S, "ned", np.array([0.5 * k, 0.0, 10.0]),
                                       np.array([1.0, 0, 0, 0]), np.zeros(3)))
        await asyncio.sleep(0)
        node._take()
    bus.publish(PATH, PathMsg(S, 1, np.array([[0.0, 0, 10], [10.0, 0, 10]])))
    bus.publish(OCCUPANCY, OccupancyUpdate(S, 0.5, np.array([[1.0, 1.0, 12.0], [1.2, 1.1, 11.0],
                                                              [3.0, 0.0, 12.0]]),
                                           np.array([True, True, False])))
    bus.publish(PIPE_POINTS, PipePoints(S, np.array([[2.0, 0.5, 12.0]]), np.zeros(3), "test"))
    bus.publish(EVENTS, Event(5 * S, "inspection", "alert", "pipe <lost> & not found"))
    await asyncio.sleep(0.3)
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)
    await node.stop()
    workers.shutdown()
    assert node.written is not None
    png, page = node.written
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    text = page.read_text()
    assert "pipe &lt;lost&gt; &amp; not found" in text  # escaped, not raw HTML
    assert "distance travelled 9.5 m" in text
    assert node.trace.occupied_xy == {(2, 2): 11.0}  # two hits in one column, shallowest kept
    assert len(node.trace.paths_ned) == 1 and len(node.trace.pipe_ned) == 1

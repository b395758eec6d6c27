from __future__ import annotations

import dataclasses
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from usm_autonomy.config.loader import Config, load_config
from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import SimClock
from usm_autonomy.core.node import Node, NodeContext, WorkerPool
from usm_autonomy.inspection.config import PipeFollowParams
from usm_autonomy.inspection.mission import PipeFollowMission
from usm_autonomy.mission import daemon as daemon_mod
from usm_autonomy.mission.pipe_inspection import (
    follow_mission_nodes,
    mission_nodes,
    prior_from_scenario,
)
from usm_autonomy.sim.scenarios import load_scenario

ROOT = Path(__file__).resolve().parents[2]


def fast_configs(tmp: Path) -> Path:
    """configs/ with the clock as fast as possible and rendering off (truth-cloud mode)."""
    shutil.copytree(ROOT / "configs", tmp / "configs")
    d = tmp / "configs" / "daemon.toml"
    d.write_text(re.sub(r"(?m)^sim_rate = .*$", "sim_rate = 0.0", d.read_text()))
    s = tmp / "configs" / "scenarios" / "pipe_field.toml"
    s.write_text(s.read_text().replace("[node]\n", "[node]\nrender = false\n"))
    return d


async def test_the_default_mission_follows_the_pipe_and_the_prior_map_route_remains(
    tmp_path: Path,
) -> None:
    cfg = load_config(fast_configs(tmp_path))
    workers = WorkerPool(1)
    ctx = NodeContext(Bus(), SimClock(), workers)
    try:
        names = [n.name for n in mission_nodes(cfg, ctx)]
        prior_map = cfg.mission.model_copy(update={"pipe_mode": "prior_map"})
        routed = [n.name for n in mission_nodes(dataclasses.replace(cfg, mission=prior_map),
                                                 ctx)]
    finally:
        workers.shutdown()
    assert cfg.mission.pipe_mode == "follow"  # configs/daemon.toml -> missions/pipe_following
    assert names == ["pipe_follow_mission", "pipe_observer", "perfect_perception"]
    assert routed == ["mission_runner", "perfect_perception"]


@pytest.mark.slow
async def test_the_mission_follows_the_pipe_past_the_hidden_section(tmp_path: Path) -> None:
    made: list[PipeFollowMission] = []

    def factory(cfg: Config, ctx: NodeContext) -> list[Node]:
        scn, _ = load_scenario(cfg.path.parent / "scenarios" / "pipe_field.toml")
        nodes = follow_mission_nodes(cfg, ctx, PipeFollowParams(), prior_from_scenario(scn))
        made.extend(n for n in nodes if isinstance(n, PipeFollowMission))
        return nodes

    cfg = load_config(fast_configs(tmp_path))
    daemon_mod.NODE_FACTORIES["mission"] = factory
    try:
        summary = await daemon_mod.Daemon(cfg).run(1500.0)
    finally:
        daemon_mod.NODE_FACTORIES.pop("mission", None)
    s = made[0].summary
    assert summary.reason == "mission complete"
    assert s.success and s.end_phase == "END" and not s.alert
    assert s.dock_error_m < 3.0
    # the follow goals sit on the pipe; the vehicle's own cross-track also carries the planner's
    # random detours (per-seed means 0.11-4.42 m in benchmarks/bench_inspection.py), so it is
    # reported by the benchmark, not asserted here
    assert float(np.mean(s.goal_cross_track_m)) < 0.5
    assert math.isfinite(s.cross_track_mean_m)

"""The exploration mission's daemon factory: nodes for kind "exploration", a geofence outside
the configured map refused at start-up (real config files, real bus)."""

from __future__ import annotations

import dataclasses
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from usm_autonomy.config.loader import load_config
from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import SimClock
from usm_autonomy.core.node import NodeContext, WorkerPool
from usm_autonomy.exploration.geofence import GeofenceError
from usm_autonomy.mission.exploration_mission import ExplorationMission, exploration_nodes

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@pytest.fixture
async def ctx() -> AsyncIterator[NodeContext]:
    workers = WorkerPool(1)
    yield NodeContext(Bus(), SimClock(), workers)
    workers.shutdown()


async def test_exploration_config_contributes_explorer_and_runner(ctx: NodeContext) -> None:
    cfg = load_config(CONFIGS / "daemon_exploration.toml")
    nodes = exploration_nodes(cfg, ctx)
    names = [n.name for n in nodes]
    assert names == ["exploration", "exploration_mission", "perfect_perception"]
    runner = nodes[1]
    assert isinstance(runner, ExplorationMission)
    assert runner.geofence.volume_m3 > 375.0  # the 25 m x 15 m field, several metres deep
    assert runner.explorer.state == "IDLE"


async def test_other_mission_kinds_get_no_exploration_nodes(ctx: NodeContext) -> None:
    assert exploration_nodes(load_config(CONFIGS / "daemon.toml"), ctx) == []


async def test_geofence_outside_the_map_stops_start_up(ctx: NodeContext) -> None:
    cfg = load_config(CONFIGS / "daemon_exploration.toml")
    small = cfg.daemon.mapping.model_copy(update={"hi_m": [5.0, 5.0, 20.0]})
    daemon = cfg.daemon.model_copy(update={"mapping": small})
    with pytest.raises(GeofenceError):
        exploration_nodes(dataclasses.replace(cfg, daemon=daemon), ctx)

"""Fixtures of the planning tests: the configured USM and small synthetic worlds as maps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from usm_autonomy.config.loader import load_file
from usm_autonomy.config.schema import VehicleFile
from usm_autonomy.mapping import synthetic
from usm_autonomy.mapping.occupancy import GridSpec, OccupancyMap
from usm_autonomy.planning.ompl_planner import PlanningWorld, seed_ompl
from usm_autonomy.planning.smoothing import CurvatureLimits, usm_curvature_limits
from usm_autonomy.planning.validity import BodyModel

REPO = Path(__file__).resolve().parents[2]
seed_ompl(20240607)  # effective only before OMPL's first random number in this process


def known_map(world: synthetic.World, resolution_m: float = 0.5) -> OccupancyMap:
    """The world's surfaces occupied, every other cell observed free (a known map)."""
    occ = OccupancyMap(GridSpec.from_bounds(world.lo_m, world.hi_m, resolution_m))
    occ.set_occupied(world.points_m)
    occ.logodds[np.isnan(occ.logodds)] = occ.params.l_min
    return occ


@pytest.fixture(scope="session")
def vehicle() -> VehicleFile:
    return load_file(REPO / "configs" / "vehicle" / "usm_10link.toml", VehicleFile)


@pytest.fixture(scope="session")
def limits(vehicle: VehicleFile) -> CurvatureLimits:
    return usm_curvature_limits(vehicle)


@pytest.fixture(scope="session")
def body(vehicle: VehicleFile) -> BodyModel:
    return BodyModel.usm(vehicle)


@pytest.fixture(scope="session")
def boxes() -> synthetic.World:
    return synthetic.box_world()


@pytest.fixture(scope="session")
def boxes_world(boxes: synthetic.World, body: BodyModel) -> PlanningWorld:
    return PlanningWorld.from_map(known_map(boxes), body)


@pytest.fixture(scope="session")
def flat() -> synthetic.World:
    return synthetic.mountain_world(with_mountain=False)


@pytest.fixture(scope="session")
def mountain() -> synthetic.World:
    return synthetic.mountain_world(with_mountain=True)

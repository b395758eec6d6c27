"""The planner child process: a plan through shared memory, errors, and the loop keeps ticking."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from usm_autonomy.mapping import synthetic
from usm_autonomy.planning.ompl_planner import PlannerSettings, PlanningError, PlanningWorld
from usm_autonomy.planning.smoothing import CurvatureLimits
from usm_autonomy.planning.validity import BodyModel
from usm_autonomy.planning.worker import PlanJob, PlannerProcess


async def test_planner_process_plans_and_reports_errors(
    boxes: synthetic.World, boxes_world: PlanningWorld, body: BodyModel, limits: CurvatureLimits
) -> None:
    proc = PlannerProcess()
    ticks = 0
    stop = False

    async def ticker() -> None:
        nonlocal ticks
        while not stop:
            await asyncio.sleep(0.005)
            ticks += 1

    t = asyncio.create_task(ticker())
    try:
        job = PlanJob(tuple(boxes.start_m), tuple(boxes.goal_m),
                      PlannerSettings(space="r3", time_budget_s=0.5), limits, body,
                      boxes_world.n_observed)
        res = await proc.plan(boxes_world.field, job)
        assert res.ok and res.spline is None and res.knots_m.shape[0] >= 2
        assert boxes_world.exact.check_path(res.smooth_m).valid
        bad = PlanJob((np.nan, 0.0, 0.0), tuple(boxes.goal_m), job.settings, limits, body,
                      boxes_world.n_observed)
        with pytest.raises(PlanningError, match="not finite"):
            await proc.plan(boxes_world.field, bad)
        res2 = await proc.plan(boxes_world.field, job)  # the child survives errors
        assert res2.ok
    finally:
        stop = True
        await t
        proc.close()
    assert ticks > 50  # the event loop kept running while the child planned

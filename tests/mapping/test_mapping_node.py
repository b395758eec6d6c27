"""MappingNode on a real bus: clouds in, occupancy updates out."""

from __future__ import annotations

import asyncio

import numpy as np

from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import SimClock
from usm_autonomy.core.node import NodeContext, WorkerPool
from usm_autonomy.core.topics import OCCUPANCY
from usm_autonomy.mapping.config import MappingSection
from usm_autonomy.mapping.node import MappingNode
from usm_autonomy.mapping.topics import CLOUD, PointCloud


async def test_cloud_in_update_out() -> None:
    bus = Bus()
    pool = WorkerPool(1)
    ctx = NodeContext(bus, SimClock(0), pool)
    node = MappingNode(ctx, MappingSection(lo_m=[-10, -10, 0], hi_m=[10, 10, 10]))
    sub = bus.subscribe(OCCUPANCY)
    task = asyncio.create_task(node.run())
    try:
        pts = np.array([[3.0, 0.2, 5.2], [0.2, 3.0, 5.2]])
        bus.publish(CLOUD, PointCloud(7, "map", pts, np.array([0.2, 0.2, 5.2])))
        upd = await asyncio.wait_for(sub.get(), 10.0)
        assert upd.t_ns == 7 and upd.resolution_m == 0.5
        assert upd.occupied.sum() == 2 and (~upd.occupied).sum() >= 8
        assert np.all(np.isfinite(upd.centres_ned))
        bus.publish(CLOUD, PointCloud(8, "map", pts, np.array([np.nan, 0.0, 0.0])))
        await asyncio.sleep(0.2)
        assert node.rejected == 1 and node.inserted == 1
    finally:
        task.cancel()
        pool.shutdown()

"""MappingNode: point clouds in, occupancy updates out (a thin shell around OccupancyMap)."""

from __future__ import annotations

import numpy as np

from usm_autonomy.core.messages import HealthLevel, OccupancyUpdate
from usm_autonomy.core.node import Node, NodeContext
from usm_autonomy.core.topics import OCCUPANCY
from usm_autonomy.mapping.config import MappingSection
from usm_autonomy.mapping.occupancy import InsertResult, MapError, OccupancyMap
from usm_autonomy.mapping.topics import CLOUD, PointCloud

__all__ = ["MappingNode", "update_message"]


def update_message(occ: OccupancyMap, res: InsertResult, t_ns: int) -> OccupancyUpdate:
    """The OCCUPANCY message for one insertion: centres and new labels of changed cells."""
    idx = occ.spec.flat_to_index(res.changed_flat)
    occupied = occ.logodds.reshape(-1)[res.changed_flat] >= np.float32(occ.params.l_threshold)
    return OccupancyUpdate(
        t_ns=t_ns,
        resolution_m=occ.spec.resolution_m,
        centres_ned=occ.spec.centre_of(idx),
        occupied=np.asarray(occupied, dtype=bool),
    )


class MappingNode(Node):
    """Inserts every ``mapping/cloud`` message (ray casting in a worker thread) and publishes
    the cells whose label changed on ``mapping/occupancy``."""

    name = "mapping"
    boot_step = "ready"

    def __init__(
        self,
        ctx: NodeContext,
        params: MappingSection | None = None,
        occ: OccupancyMap | None = None,
    ) -> None:
        super().__init__(ctx)
        self.params = params if params is not None else MappingSection()
        self.map = (
            occ
            if occ is not None
            else OccupancyMap(
                self.params.grid(),
                self.params.log_odds(),
                self.params.max_range_m,
                self.params.discretize,
            )
        )
        self._clouds = ctx.bus.subscribe(CLOUD)
        self.inserted = 0
        self.rejected = 0

    async def run(self) -> None:
        async for cloud in self._clouds:
            await self.insert(cloud)

    async def insert(self, cloud: PointCloud) -> OccupancyUpdate | None:
        """Insert one cloud and publish its update (None when the cloud was rejected)."""
        try:
            res = await self.ctx.workers.run(self.map.insert_cloud, cloud.points_m, cloud.sensor_m)
        except MapError as exc:
            self.rejected += 1
            self.report(HealthLevel.DEGRADED, f"cloud from {cloud.source} rejected: {exc}")
            return None
        self.inserted += 1
        msg = update_message(self.map, res, cloud.t_ns)
        if msg.centres_ned.shape[0]:
            self.ctx.bus.publish(OCCUPANCY, msg)
        return msg

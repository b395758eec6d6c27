"""The named "perfect perception" mode: the simulator's ground-truth cloud as the map input.

The thesis's planning experiments used an idealised sonar-like map (points of the true world
within 7 m). This node forwards the simulator's ``sim/truth/cloud`` to ``mapping/cloud`` with
``source = "perfect_perception"`` so every downstream consumer and the run's log say which
input built the map. It exists only with ``daemon.source = "sim"`` and
``mission.perception = "perfect"``.
"""

from __future__ import annotations

from usm_autonomy.core.node import Node
from usm_autonomy.mapping.topics import CLOUD, PointCloud

__all__ = ["PerfectPerceptionNode"]


class PerfectPerceptionNode(Node):
    name = "perfect_perception"
    boot_step = "ready"

    async def run(self) -> None:
        from usm_autonomy.sim.topics import TRUTH_CLOUD

        self.log.warning("map input: simulator ground truth (perfect-perception mode)")
        async for c in self.ctx.bus.subscribe(TRUTH_CLOUD):
            self.ctx.bus.publish(
                CLOUD,
                PointCloud(c.t_ns, "ned", c.p_ned, c.origin_ned, source="perfect_perception"),
            )

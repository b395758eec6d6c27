"""The named "perfect perception" mode: the simulator's ground-truth cloud as the map input.

The thesis's planning experiments used an idealised sonar-like map (points of the true world
within 7 m). This node forwards the simulator's ``sim/truth/cloud`` to ``mapping/cloud`` with
``source = "perfect_perception"`` so every downstream consumer and the run's log say which
input built the map. It exists only with ``daemon.source = "sim"`` and
``mission.perception = "perfect"``.

A sonar that hears no echo in a direction reports the water as free up to its range. The truth
cloud only holds surface samples, so open water would stay unknown for ever (an explorer's
frontiers in the water column could never be cleared). :func:`no_echo_points` adds one point
just beyond the range for every beam direction with no surface sample within a small cone; the
occupancy map marks such rays free only (``mapping.max_range_m``).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from usm_autonomy.core.node import Node, NodeContext
from usm_autonomy.mapping.topics import CLOUD, PointCloud

__all__ = ["PerfectPerceptionNode", "beam_directions", "no_echo_points"]

FloatArray = npt.NDArray[np.float64]


def beam_directions(n: int) -> FloatArray:
    """``n`` near-uniform unit vectors (golden-angle spiral), the idealised sonar's beams."""
    if n < 1:
        raise ValueError(f"need at least one beam, got {n}")
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def no_echo_points(p_hits_ned: npt.ArrayLike, origin_ned: npt.ArrayLike, range_m: float,
                   beams: FloatArray, sample_spacing_m: float, k: int = 8) -> FloatArray:
    """End points at ``1.05 * range_m`` of the beams that meet no surface sample.

    A sample at distance ``r`` covers the directions within ``sample_spacing_m / r`` of its own
    (one spacing: more than the half-diagonal of the sample grid, so no beam slips between
    neighbouring samples of a surface); a beam inside none of these cones hears no echo."""
    if not (range_m > 0.0 and sample_spacing_m > 0.0):
        raise ValueError(
            f"need range_m > 0 and sample_spacing_m > 0 (got {range_m}, {sample_spacing_m})"
        )
    o = np.asarray(origin_ned, dtype=np.float64).reshape(3)
    d = np.asarray(p_hits_ned, dtype=np.float64).reshape(-1, 3) - o
    r = np.linalg.norm(d, axis=1)
    keep = r > 1e-6
    d, r = d[keep] / r[keep, None], r[keep]
    if d.shape[0] == 0:
        return o + beams * (1.05 * range_m)
    cone = np.minimum(sample_spacing_m / r, 1.0)  # angular radius of each sample [rad]
    chord = 2.0 * np.sin(0.5 * cone)
    dist, j = cKDTree(d).query(beams, k=min(k, d.shape[0]),
                               distance_upper_bound=float(chord.max()))
    dist, j = dist.reshape(beams.shape[0], -1), j.reshape(beams.shape[0], -1)
    found = np.isfinite(dist)
    covered = np.zeros(dist.shape, dtype=bool)
    covered[found] = dist[found] <= chord[j[found]]
    free = ~covered.any(axis=1)
    return o + beams[free] * (1.05 * range_m)


class PerfectPerceptionNode(Node):
    name = "perfect_perception"
    boot_step = "ready"

    def __init__(self, ctx: NodeContext, n_beams: int = 2000, sample_spacing_m: float = 0.2
                 ) -> None:
        super().__init__(ctx)
        self.beams = beam_directions(n_beams)
        self.sample_spacing_m = sample_spacing_m

    def with_no_echo(self, p_ned: FloatArray, origin_ned: FloatArray, range_m: float
                     ) -> FloatArray:
        extra = no_echo_points(p_ned, origin_ned, range_m, self.beams, self.sample_spacing_m)
        return np.vstack([np.asarray(p_ned, dtype=np.float64).reshape(-1, 3), extra])

    async def run(self) -> None:
        from usm_autonomy.sim.topics import TRUTH_CLOUD

        self.log.warning("map input: simulator ground truth (perfect-perception mode)")
        async for c in self.ctx.bus.subscribe(TRUTH_CLOUD):
            p = await self.ctx.workers.run(self.with_no_echo, c.p_ned, c.origin_ned, c.range_m)
            self.ctx.bus.publish(
                CLOUD, PointCloud(c.t_ns, "ned", p, c.origin_ned, source="perfect_perception")
            )

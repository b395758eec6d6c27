"""Mapping-side bus messages and topics (the occupancy output is ``core.topics.OCCUPANCY``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from usm_autonomy.core.bus import Fifo, Topic

__all__ = ["PointCloud", "CLOUD"]


@dataclass(frozen=True, slots=True)
class PointCloud:
    """A point cloud in the map frame (NED) and the sensor position it was measured from."""

    t_ns: int
    frame_id: str
    points_m: npt.NDArray[np.float64]  # (N, 3)
    sensor_m: npt.NDArray[np.float64]  # (3,)
    source: str = "perception"


CLOUD: Topic[PointCloud] = Topic("mapping/cloud", PointCloud, Fifo(8))

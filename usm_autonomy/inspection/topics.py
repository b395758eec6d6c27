"""Topics of the inspection package: pipe observations and the semantic map on the bus.

``inspection/pipe_points`` carries the pipe-labelled points (NED) of one observation, with
the name of what produced them (``truth_cloud`` / ``truth_frame`` are the simulator's named
perfect-perception modes, ``detector:<name>`` the onboard detector with stereo or truth
depth). ``inspection/semantic_map`` is the labelled map of section 16.2
(``core.messages.MapPoints``: labels index ``perception.detector.CLASS_NAMES``, -1 = none).
It is not ``slam/map_points``: that topic belongs to SLAM's own (sparse) map.
"""

from __future__ import annotations

from dataclasses import dataclass

from usm_autonomy.core.bus import Fifo, Latest, Topic
from usm_autonomy.core.messages import FloatArray, MapPoints

__all__ = ["PipePoints", "PIPE_POINTS", "SEMANTIC_MAP", "INSPECTION_TOPICS"]


@dataclass(frozen=True, slots=True)
class PipePoints:
    """Pipe-labelled points of one observation in NED, seen from ``origin_ned``."""

    t_ns: int
    p_ned: FloatArray  # (N, 3)
    origin_ned: FloatArray  # (3,) camera (or sensor) position
    source: str


PIPE_POINTS: Topic[PipePoints] = Topic("inspection/pipe_points", PipePoints, Fifo(64))
SEMANTIC_MAP: Topic[MapPoints] = Topic("inspection/semantic_map", MapPoints, Latest())

INSPECTION_TOPICS = (PIPE_POINTS, SEMANTIC_MAP)

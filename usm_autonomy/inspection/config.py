"""Parameters of pipe following and the lost-pipe search (section 16.1, figures 16.2-16.3).

The mission file declares the operator-facing keys (``MissionFile.pipe_mode``, ``follow_*``,
``search_*``, ``pipe_observer`` in ``usm_autonomy/config/schema.py``, with units and ranges);
:func:`follow_params_from_mission` maps them onto these parameters, whose remaining fields are
internal tuning with the defaults below.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

__all__ = ["PipeFollowParams", "follow_params_from_mission", "PIPE_MODES", "OBSERVER_SOURCES"]

#: how the mission finds the pipe: the prior-map route, or following it from perception
PIPE_MODES = ("prior_map", "follow")
#: what the pipe observer turns into pipe points (``"truth_cloud"`` and ``"truth_frame"`` are
#: the named perfect-perception modes; ``"detector"`` uses ``perception/detections``)
OBSERVER_SOURCES = ("truth_cloud", "truth_frame", "detector")


@dataclass(frozen=True, slots=True)
class PipeFollowParams:
    """Pipe following (goals ahead on the fitted axis) and the search when it is lost.

    Lengths in metres, angles in degrees, times in seconds.
    """

    step_m: float = 4.0  # goal distance ahead of the vehicle along the axis
    standoff_m: float = 2.5  # goal height above the pipe axis
    fit_window_m: float = 8.0  # pipe points within this of the head fit the local axis
    inlier_tol_m: float = 0.35  # RANSAC inlier distance to the axis line
    min_points: int = 15  # pipe points needed to fit an axis
    direction_smoothing: float = 0.5  # weight of the previous direction (0 = none)
    max_turn_deg: float = 25.0  # largest direction change between two goals
    bridge_m: float = 5.0  # distance searched ahead along the axis past the last pipe seen
    search_length_m: float = 8.0  # first search geofence: length along the expected direction
    search_width_m: float = 4.0  # first search geofence: width across it
    search_expansions: int = 3  # how many times the geofence is expanded before giving up
    expansion_factor: float = 1.6  # growth of length and width per expansion
    lane_spacing_m: float = 3.0  # lawnmower lane spacing inside a geofence
    acquire_radius_m: float = 8.0  # pipe points within this of the first structure start it
    end_radius_m: float = 4.0  # pipe head within this of the second structure ends following
    observer_source: str = "truth_cloud"
    observer_range_m: float = 7.0  # pipe points farther than this from the camera are ignored
    pipe_mode: str = "prior_map"

    def __post_init__(self) -> None:
        positive = ("step_m", "standoff_m", "fit_window_m", "inlier_tol_m", "bridge_m",
                    "search_length_m", "search_width_m", "lane_spacing_m", "acquire_radius_m",
                    "end_radius_m", "observer_range_m")
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.min_points < 3:
            raise ValueError(f"min_points must be >= 3, got {self.min_points}")
        if not 0.0 <= self.direction_smoothing < 1.0:
            raise ValueError(
                f"direction_smoothing must be in [0, 1), got {self.direction_smoothing}")
        if not 0.0 < self.max_turn_deg <= 180.0:
            raise ValueError(f"max_turn_deg must be in (0, 180], got {self.max_turn_deg}")
        if self.search_expansions < 0:
            raise ValueError(f"search_expansions must be >= 0, got {self.search_expansions}")
        if self.expansion_factor < 1.0:
            raise ValueError(f"expansion_factor must be >= 1, got {self.expansion_factor}")
        if self.observer_source not in OBSERVER_SOURCES:
            raise ValueError(f"observer_source must be one of {OBSERVER_SOURCES}, "
                             f"got {self.observer_source!r}")
        if self.pipe_mode not in PIPE_MODES:
            raise ValueError(f"pipe_mode must be one of {PIPE_MODES}, got {self.pipe_mode!r}")


#: mission-section key -> parameter (keys prefixed so they read well in a mission file)
_MISSION_KEYS: dict[str, str] = {
    "pipe_mode": "pipe_mode",
    "follow_step_m": "step_m",
    "follow_standoff_m": "standoff_m",
    "follow_fit_window_m": "fit_window_m",
    "follow_max_turn_deg": "max_turn_deg",
    "follow_bridge_m": "bridge_m",
    "search_length_m": "search_length_m",
    "search_width_m": "search_width_m",
    "search_expansions": "search_expansions",
    "search_expansion_factor": "expansion_factor",
    "search_lane_spacing_m": "lane_spacing_m",
    "pipe_observer": "observer_source",
}


def follow_params_from_mission(mission: Any, **overrides: Any) -> PipeFollowParams:
    """Parameters from a mission section (keys of ``_MISSION_KEYS`` where it has them), then
    ``overrides`` (parameter names); everything else keeps its default."""
    values: dict[str, Any] = {}
    for key, name in _MISSION_KEYS.items():
        v = getattr(mission, key, None)
        if v is not None:
            values[name] = v
    known = {f.name for f in fields(PipeFollowParams)}
    bad = sorted(set(overrides) - known)
    if bad:
        raise ValueError(f"unknown pipe-following parameter(s): {', '.join(bad)}")
    values.update(overrides)
    return replace(PipeFollowParams(), **values)

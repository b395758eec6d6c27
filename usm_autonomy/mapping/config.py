"""Configuration keys of the occupancy map (a section the lead can add to a config file)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from pydantic import model_validator

from usm_autonomy.config.params import Section, param

if TYPE_CHECKING:  # occupancy pulls in Numba: keep config parsing light
    from usm_autonomy.mapping.occupancy import GridSpec, LogOddsParams

__all__ = ["MappingSection"]


class MappingSection(Section):
    """Bounded voxel map in the map frame (NED) and its OctoMap-style sensor model."""

    lo_m: list[float] = param(
        [-50.0, -50.0, 0.0],
        unit="m",
        description="Minimum corner (north, east, down) of the mapped box.",
        min_length=3,
        max_length=3,
    )
    hi_m: list[float] = param(
        [50.0, 50.0, 30.0],
        unit="m",
        description="Maximum corner (north, east, down) of the mapped box.",
        min_length=3,
        max_length=3,
    )
    resolution_m: float = param(
        0.5, unit="m", description="Voxel edge length (the thesis' OctoMap used 0.5 m).", gt=0.0
    )
    max_range_m: float = param(
        7.0, unit="m", description="Rays are cut at this range and then only mark free.", gt=0.0
    )
    p_hit: float = param(0.7, unit="-", description="Hit probability.", gt=0.5, lt=1.0)
    p_miss: float = param(0.4, unit="-", description="Miss probability.", gt=0.0, lt=0.5)
    clamp_min: float = param(0.1192, unit="-", description="Lower occupancy clamp.", gt=0.0, lt=0.5)
    clamp_max: float = param(0.971, unit="-", description="Upper occupancy clamp.", gt=0.5, lt=1.0)
    occupancy_threshold: float = param(
        0.5, unit="-", description="Probability from which a cell is occupied.", gt=0.0, lt=1.0
    )
    discretize: bool = param(
        False,
        unit="-",
        description="Cast one ray per end-point cell, to its centre (OctoMap's discretize).",
    )
    distance_cap_m: float = param(
        5.0, unit="m", description="Cap of the Euclidean distance field.", gt=0.0, le=50.0
    )
    unknown_is_occupied: bool = param(
        False, unit="-", description="Treat never-observed cells as obstacles when planning."
    )

    @model_validator(mode="after")
    def _box(self) -> MappingSection:
        if any(h <= lo for lo, h in zip(self.lo_m, self.hi_m, strict=True)):
            raise ValueError(f"hi_m {self.hi_m} must exceed lo_m {self.lo_m} on every axis")
        return self

    def grid(self) -> GridSpec:
        from usm_autonomy.mapping.occupancy import GridSpec

        return GridSpec.from_bounds(self.lo_m, self.hi_m, self.resolution_m)

    def log_odds(self) -> LogOddsParams:
        from usm_autonomy.mapping.occupancy import LogOddsParams

        return LogOddsParams(
            self.p_hit, self.p_miss, self.clamp_min, self.clamp_max, self.occupancy_threshold
        )

"""Configuration keys of the exploration module (a section the lead can add to a config file)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

from usm_autonomy.config.params import Section, param

if TYPE_CHECKING:  # frontiers pull in Numba: keep config parsing light
    from usm_autonomy.exploration.frontiers import FrontierParams
    from usm_autonomy.exploration.selection import CostWeights

__all__ = ["ExplorationSection"]


class ExplorationSection(Section):
    """Frontier clustering, candidate filtering and the eq. (14.11) weights."""

    strategy: Literal["nearest", "information_gain", "combined"] = param(
        "combined", unit="enum", description="Goal selection strategy (section 14.5.3)."
    )
    w_l: float = param(0.6, unit="1/m", description="Eq. (14.11) distance weight.", ge=0.0)
    w_d: float = param(0.3, unit="1/m", description="Eq. (14.11) depth-change weight.", ge=0.0)
    w_theta: float = param(
        4.0, unit="1/rad", description="Eq. (14.11) yaw-change weight.", ge=0.0
    )
    w_i: float = param(3.5, unit="-", description="Eq. (14.11) information-gain weight.", ge=0.0)
    cluster_radius_cells: int = param(
        1, unit="-", description="Cells within this many cells are one cluster.", ge=1, le=5
    )
    min_cluster_cells: int = param(
        6, unit="-", description="Smaller frontier clusters are not visited.", ge=1
    )
    chunk_m: float = param(
        3.5, unit="m", description="Clusters are cut into blocks of this size (0 = no cut).",
        ge=0.0,
    )
    obstacle_clearance_m: float = param(
        1.0, unit="m", description="Candidates with an occupied cell this close are dropped.",
        ge=0.0,
    )
    info_box_half_m: float = param(
        2.5, unit="m", description="Half size of the information-gain box.", gt=0.0
    )
    goal_tolerance_m: float = param(
        0.75, unit="m", description="Distance at which a goal counts as reached.", gt=0.0
    )

    def frontier_params(self) -> FrontierParams:
        from usm_autonomy.exploration.frontiers import FrontierParams

        return FrontierParams(
            cluster_radius_cells=self.cluster_radius_cells,
            min_cluster_cells=self.min_cluster_cells,
            obstacle_clearance_m=self.obstacle_clearance_m,
            info_box_half_m=self.info_box_half_m,
            chunk_m=self.chunk_m,
        )

    def weights(self) -> CostWeights:
        from usm_autonomy.exploration.selection import CostWeights

        return CostWeights(w_l=self.w_l, w_d=self.w_d, w_theta=self.w_theta, w_i=self.w_i)

"""Configuration keys of the planner (a section the lead can add to a config file)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

from usm_autonomy.config.params import Section, param

if TYPE_CHECKING:  # the planner pulls in OMPL and SciPy: keep config parsing light
    from usm_autonomy.planning.ompl_planner import PlannerSettings

__all__ = ["PlanningSection"]


class PlanningSection(Section):
    """Sampling-based planner, smoothing, monitoring and where planning runs."""

    planner: Literal["bitstar", "informedrrtstar", "rrtstar"] = param(
        "bitstar", unit="enum", description="OMPL planner (section 14.2)."
    )
    space: Literal["r3", "dubins", "owen"] = param(
        "dubins",
        unit="enum",
        description="State space: R^3, the 3D Dubins space of eq. (14.9) or Owen's space.",
    )
    time_budget_s: float = param(
        1.0, unit="s", description="Wall-clock budget of one planning request.", gt=0.0, le=60.0
    )
    replan_budget_s: float = param(
        1.0, unit="s", description="Budget of a replan after a collision ahead.", gt=0.0, le=60.0
    )
    slice_s: float = param(
        0.01, unit="s", description="Length of one OMPL solve() slice.", gt=0.0, le=1.0
    )
    radius_factor: float = param(
        2.0,
        unit="-",
        description="Planning turning radius over the USM's minimum (eq. 12.3); leaves room "
        "for the spline's curvature overshoot.",
        ge=1.0,
        le=10.0,
    )
    radius_growth: float = param(
        1.5, unit="-", description="Turning-radius growth per infeasible replan.", gt=1.0, le=4.0
    )
    max_pitch_rad: float = param(
        0.35, unit="rad", description="Pitch limit of Owen's space.", gt=0.0, lt=1.5
    )
    w_clearance: float = param(
        1.0,
        unit="m",
        description="Clearance weight w_c / w_l of eq. (14.6) used when replanning.",
        ge=0.0,
    )
    clearance_cap_m: float = param(
        3.0, unit="m", description="Clearance cap of the clearance objective.", gt=0.05
    )
    body: Literal["cylinder", "capsule"] = param(
        "cylinder",
        unit="enum",
        description="Bounding volume around the head link, inflated by the safety margin.",
    )
    executor: Literal["process", "thread"] = param(
        "process",
        unit="enum",
        description="Run OMPL in a child process (keeps the event loop responsive) or a thread.",
    )
    lookahead_m: float = param(
        50.0, unit="m", description="How far ahead the path is re-checked on map updates.", gt=0.0
    )
    adjust_max_m: float = param(
        3.0,
        unit="m",
        description="Farthest a start or goal inside the safety margin is moved to the "
        "nearest valid position before planning.",
        ge=0.0,
    )
    waypoint_speed_m_s: float = param(
        0.5, unit="m/s", description="Speed put into published paths.", gt=0.0, le=5.0
    )

    def settings(self, objective: str = "length", replan: bool = False) -> PlannerSettings:
        from usm_autonomy.planning.ompl_planner import PlannerSettings

        return PlannerSettings(
            planner=self.planner,
            space=self.space,
            objective=objective,
            time_budget_s=self.replan_budget_s if replan else self.time_budget_s,
            slice_s=self.slice_s,
            radius_factor=self.radius_factor,
            radius_growth=self.radius_growth,
            max_pitch_rad=self.max_pitch_rad,
            w_clearance=self.w_clearance,
            clearance_cap_m=self.clearance_cap_m,
            adjust_max_m=self.adjust_max_m,
        )

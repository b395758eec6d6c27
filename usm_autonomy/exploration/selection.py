"""Goal selection among frontier candidates: the evaluation function of eq. (14.11).

    c_f = min over candidates of  w_l |p_c - p_r| + w_d |dd| + w_theta |alpha| - w_I I

with ``p_c`` the candidate, ``p_r`` the robot position, ``dd`` the depth difference, ``alpha``
the yaw change from the current heading to the bearing of the candidate (wrapped to
[-pi, pi]) and ``I`` the information gain (share of unknown cells in a box around the
candidate, in [0, 1]). Units: w_l and w_d per metre, w_theta per radian, w_I unitless.

Strategies (section 14.5.3): ``nearest`` (Yamauchi's nearest frontier: distance only),
``information_gain`` (information gain only; distance breaks ties) and ``combined`` (all four
terms with the thesis' ordering w_d < w_l < w_I ~ w_theta, slightly favouring w_theta).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from usm_autonomy.exploration.frontiers import Candidates

__all__ = [
    "STRATEGIES",
    "CostWeights",
    "SelectionError",
    "Selection",
    "weights_for",
    "wrap_angle",
    "candidate_costs",
    "select_goal",
]

FloatArray = npt.NDArray[np.float64]
STRATEGIES: tuple[str, ...] = ("nearest", "information_gain", "combined")


class SelectionError(ValueError):
    """Unknown strategy or bad weights / robot state."""


@dataclass(frozen=True)
class CostWeights:
    """User weights of eq. (14.11)."""

    w_l: float = 1.0  # 1/m, distance
    w_d: float = 0.0  # 1/m, depth change
    w_theta: float = 0.0  # 1/rad, yaw change
    w_i: float = 0.0  # -, information gain

    def __post_init__(self) -> None:
        for name in ("w_l", "w_d", "w_theta", "w_i"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise SelectionError(f"weight {name} must be finite and >= 0, got {v}")
        if self.w_l == self.w_d == self.w_theta == self.w_i == 0.0:
            raise SelectionError("at least one weight of eq. (14.11) must be > 0")


#: weights of the three strategies; the combined set was tuned in the 375 m^2 field
_PRESETS: dict[str, CostWeights] = {
    "nearest": CostWeights(w_l=1.0),
    "information_gain": CostWeights(w_l=0.2, w_i=10.0),
    "combined": CostWeights(w_l=0.6, w_d=0.3, w_theta=4.0, w_i=3.5),
}


def weights_for(strategy: str, custom: CostWeights | None = None) -> CostWeights:
    """Weights of a named strategy (``custom`` overrides the combined preset)."""
    if strategy not in _PRESETS:
        raise SelectionError(
            f"unknown strategy {strategy!r}; known: {', '.join(STRATEGIES)}"
        )
    if custom is not None and strategy == "combined":
        return custom
    return _PRESETS[strategy]


def wrap_angle(a: npt.ArrayLike) -> FloatArray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(a, dtype=np.float64) + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class Selection:
    """The chosen candidate and the terms of its cost."""

    index: int
    p_m: FloatArray
    cost: float
    distance_m: float
    depth_change_m: float
    yaw_change_rad: float
    info_gain: float


def candidate_costs(
    cand: Candidates, p_r: npt.ArrayLike, yaw_rad: float, weights: CostWeights
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Cost of every candidate and its distance, |depth change| and |yaw change| terms."""
    p = np.asarray(p_r, dtype=np.float64).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise SelectionError(f"robot position must be a finite 3-vector, got {p.tolist()}")
    diff = cand.p_m - p[None, :]
    dist = np.linalg.norm(diff, axis=1)
    ddepth = np.abs(diff[:, 2])
    if math.isfinite(yaw_rad):
        bearing = np.arctan2(diff[:, 1], diff[:, 0])
        horiz = np.hypot(diff[:, 0], diff[:, 1])
        dyaw = np.where(horiz > 1e-9, np.abs(wrap_angle(bearing - yaw_rad)), 0.0)
    else:
        dyaw = np.zeros_like(dist)
    w = weights
    cost = w.w_l * dist + w.w_d * ddepth + w.w_theta * dyaw - w.w_i * cand.info_gain
    return cost, dist, ddepth, dyaw


def select_goal(
    cand: Candidates, p_r: npt.ArrayLike, yaw_rad: float, weights: CostWeights
) -> Selection | None:
    """The candidate of least cost, eq. (14.11); None when there is no candidate."""
    if cand.size == 0:
        return None
    cost, dist, ddepth, dyaw = candidate_costs(cand, p_r, yaw_rad, weights)
    i = int(np.argmin(cost))
    return Selection(
        index=i,
        p_m=cand.p_m[i].copy(),
        cost=float(cost[i]),
        distance_m=float(dist[i]),
        depth_change_m=float(ddepth[i]),
        yaw_change_rad=float(dyaw[i]),
        info_gain=float(cand.info_gain[i]),
    )

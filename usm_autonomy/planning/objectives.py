"""Optimization objectives for OMPL: path length and the clearance-weighted cost of eq. (14.6).

Eq. (14.6) scores a path by ``w_l S(pi) + w_c / min clearance``; the minimum is not additive over
motions, so OMPL's planners cannot optimize it directly. The planner therefore minimizes the
additive (integral) form

    c(pi) = integral over pi of ( w_l + w_c / clip(c(x), c_floor, c_cap) ) ds,

with the clearance ``c(x)`` of the bounding volume taken from the distance field and capped at
``c_cap`` (the thesis caps clearance so paths do not seek unnecessary clearance in the mostly
unknown map). ``score_14_6`` evaluates the thesis' min form for reporting and replanning
decisions. Admissible heuristics use the Euclidean distance (the under-approximation of
section 14.2.1): every cost is at least ``(w_l + w_c / c_cap) * |s2 - s1|``.

In R^3 the objectives subclass ``PathLengthOptimizationObjective`` so BIT* keeps OMPL's direct
informed sampler (the prolate hyperspheroid); in the Dubins and Owen spaces OMPL has no direct
informed sampler, so they subclass ``OptimizationObjective`` and BIT* falls back to rejection
sampling with these heuristics.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from ompl import base as ob

from usm_autonomy.planning.spaces import PlanningSpace
from usm_autonomy.planning.validity import FieldChecker

__all__ = [
    "ClearanceWeights",
    "make_objective",
    "score_14_6",
    "LengthObjective3D",
    "ClearanceObjectiveR3",
    "ClearanceObjectiveCurved",
]


class ClearanceWeights:
    """Weights and clearance clipping of the additive form of eq. (14.6), normalised."""

    def __init__(
        self,
        w_length: float = 1.0,
        w_clearance: float = 1.0,
        cap_m: float = 3.0,
        floor_m: float = 0.05,
    ) -> None:
        if not (w_length > 0.0 and w_clearance >= 0.0 and cap_m > floor_m > 0.0):
            raise ValueError("need w_length > 0, w_clearance >= 0 and cap_m > floor_m > 0")
        # normalised to w_length = 1 (the optimum is scale-free): every motion then costs at
        # least its Euclidean length, so OMPL's length-based goal heuristic stays admissible
        self.w_length = 1.0
        self.w_clearance = float(w_clearance) / float(w_length)
        self.cap_m = float(cap_m)
        self.floor_m = float(floor_m)

    @property
    def min_rate(self) -> float:
        """Smallest cost per metre (at capped clearance): the heuristic's factor."""
        return self.w_length + self.w_clearance / self.cap_m


def _euclid(ps: PlanningSpace, s1: Any, s2: Any) -> float:
    a = ps.xyz(s1)
    b = ps.xyz(s2)
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)


class LengthObjective3D(ob.OptimizationObjective):
    """3D path length in a curved space; Euclidean heuristic (Dubins, Owen)."""

    def __init__(self, si: Any, ps: PlanningSpace) -> None:
        super().__init__(si)
        self._ps = ps

    def stateCost(self, s: Any) -> Any:  # noqa: N802 (OMPL's name)
        return ob.Cost(0.0)

    def motionCost(self, s1: Any, s2: Any) -> Any:  # noqa: N802
        return ob.Cost(self._ps.length_3d(s1, s2))

    def motionCostHeuristic(self, s1: Any, s2: Any) -> Any:  # noqa: N802
        return ob.Cost(_euclid(self._ps, s1, s2))


class ClearanceObjectiveR3(ob.PathLengthOptimizationObjective):
    """Additive eq. (14.6) on straight segments (keeps OMPL's informed sampler)."""

    def __init__(self, si: Any, ps: PlanningSpace, checker: FieldChecker, w: ClearanceWeights):
        super().__init__(si)
        self._ps = ps
        self._checker = checker
        self._w = w
        self._buf = np.zeros((2, 3))

    def motionCost(self, s1: Any, s2: Any) -> Any:  # noqa: N802
        b = self._buf
        b[0, 0], b[0, 1], b[0, 2] = s1[0], s1[1], s1[2]
        b[1, 0], b[1, 1], b[1, 2] = s2[0], s2[1], s2[2]
        inv, length = self._checker.inverse_clearance_integral(b, self._w.floor_m, self._w.cap_m)
        return ob.Cost(self._w.w_length * length + self._w.w_clearance * inv)

    def motionCostHeuristic(self, s1: Any, s2: Any) -> Any:  # noqa: N802
        return ob.Cost(self._w.min_rate * _euclid(self._ps, s1, s2))


class ClearanceObjectiveCurved(ob.OptimizationObjective):
    """Additive eq. (14.6) along the space's curves (interpolated every checker step)."""

    def __init__(self, si: Any, ps: PlanningSpace, checker: FieldChecker, w: ClearanceWeights):
        super().__init__(si)
        self._si = si
        self._ps = ps
        self._checker = checker
        self._w = w
        self._tmp = ps.space.allocState()

    def stateCost(self, s: Any) -> Any:  # noqa: N802
        return ob.Cost(0.0)

    def motionCost(self, s1: Any, s2: Any) -> Any:  # noqa: N802
        ps = self._ps
        length = ps.length_3d(s1, s2)
        n = max(1, int(math.ceil(length / max(self._checker.step_m * 2.0, 1e-3))))
        pts = np.empty((n + 1, 3))
        sp = ps.space
        for i in range(n + 1):
            sp.interpolate(s1, s2, i / n, self._tmp)
            pts[i] = ps.xyz(self._tmp)
        inv, poly_len = self._checker.inverse_clearance_integral(
            pts, self._w.floor_m, self._w.cap_m
        )
        return ob.Cost(self._w.w_length * max(length, poly_len) + self._w.w_clearance * inv)

    def motionCostHeuristic(self, s1: Any, s2: Any) -> Any:  # noqa: N802
        return ob.Cost(self._w.min_rate * _euclid(self._ps, s1, s2))


def make_objective(
    kind: str,
    si: Any,
    ps: PlanningSpace,
    checker: FieldChecker,
    weights: ClearanceWeights | None = None,
) -> Any:
    """``length`` or ``clearance`` objective for the space."""
    if kind == "length":
        if ps.kind == "r3":
            return ob.PathLengthOptimizationObjective(si)
        return LengthObjective3D(si, ps)
    if kind == "clearance":
        w = weights if weights is not None else ClearanceWeights()
        if ps.kind == "r3":
            return ClearanceObjectiveR3(si, ps, checker, w)
        return ClearanceObjectiveCurved(si, ps, checker, w)
    raise ValueError(f"unknown objective {kind!r} (known: length, clearance)")


def score_14_6(
    points: np.ndarray,
    checker: FieldChecker,
    w_length: float = 1.0,
    w_clearance: float = 1.0,
    cap_m: float = 3.0,
) -> tuple[float, float, float]:
    """Eq. (14.6) as written: (w_l S + w_c / min clearance, S, min clearance (capped))."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    length = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
    c_min, _ = checker.path_clearance(pts)
    c = min(max(c_min + 0.5 * checker.step_m, 1e-6), cap_m)
    return w_length * length + w_clearance / c, length, c

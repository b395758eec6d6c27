"""OMPL state spaces for the planner: R^3, the thesis' 3D Dubins space and Owen's space.

- ``r3``: ``RealVectorStateSpace(3)``, straight-line interpolation.
- ``dubins``: the 3D Dubins space X_D = R^3 x SO(2) of section 14.2.1 as
  ``CompoundStateSpace(DubinsStateSpace(rho), RealVectorStateSpace(1))``: a 2D Dubins curve in
  x-y with depth linear in the 2D arc length, ``z = z_i + s(x, y) / s(x_g, y_g) * dz``
  (eq. 14.9), because OMPL interpolates both subspaces with the same fraction. Its 3D length is
  ``sqrt(L_dubins^2 + dz^2)``; the Euclidean distance never exceeds it (the under-approximation
  the informed sampling relies on).
- ``owen``: OMPL's ``OwenStateSpace(rho, max_pitch)`` (Dubins airplane: bounded curvature and
  pitch).

``PlanningSpace`` converts between OMPL states and NumPy and samples paths densely.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from ompl import base as ob
from ompl import geometric as og

__all__ = ["SpaceKind", "PlanningSpace", "build_space", "SPACE_KINDS"]

SpaceKind = Literal["r3", "dubins", "owen"]
SPACE_KINDS: tuple[str, ...] = ("r3", "dubins", "owen")
FloatArray = npt.NDArray[np.float64]


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass
class PlanningSpace:
    """An OMPL state space plus conversions; ``lo``/``hi`` bound the positions."""

    kind: SpaceKind
    space: Any
    lo_m: FloatArray
    hi_m: FloatArray
    turning_radius_m: float = math.nan
    max_pitch_rad: float = math.nan

    @property
    def has_heading(self) -> bool:
        return self.kind != "r3"

    def make_state(self, p: npt.ArrayLike, yaw: float = 0.0) -> Any:
        """A new OMPL state at position ``p`` with heading ``yaw`` (ignored in R^3)."""
        x, y, z = (float(v) for v in np.asarray(p, dtype=np.float64).reshape(3))
        s = self.space.allocState()
        self.set_state(s, x, y, z, yaw)
        return s

    def set_state(self, s: Any, x: float, y: float, z: float, yaw: float = 0.0) -> None:
        if self.kind == "r3":
            s[0], s[1], s[2] = x, y, z
        elif self.kind == "dubins":
            s[0].setXY(x, y)
            s[0].setYaw(_wrap(yaw))
            s[1][0] = z
        else:
            s[0], s[1], s[2] = x, y, z
            s.setYaw(_wrap(yaw))

    def xyz(self, s: Any) -> tuple[float, float, float]:
        if self.kind == "dubins":
            return s[0].getX(), s[0].getY(), s[1][0]
        return s[0], s[1], s[2]

    def yaw(self, s: Any) -> float:
        if self.kind == "r3":
            return math.nan
        if self.kind == "dubins":
            return float(s[0].getYaw())
        return float(s.getYaw())

    def heading_vector(self, s: Any) -> tuple[float, float, float]:
        """Unit body axis at a state: horizontal along the yaw (zero for R^3)."""
        if self.kind == "r3":
            return 0.0, 0.0, 0.0
        y = self.yaw(s)
        return math.cos(y), math.sin(y), 0.0

    def states_to_array(self, states: list[Any]) -> FloatArray:
        """(N, 4) rows x, y, z, yaw (yaw NaN in R^3)."""
        out = np.empty((len(states), 4))
        for i, s in enumerate(states):
            x, y, z = self.xyz(s)
            out[i] = (x, y, z, self.yaw(s))
        return out

    def path_to_array(self, path: og.PathGeometric) -> FloatArray:
        return self.states_to_array(list(path.getStates()))

    def dense_points(self, path: og.PathGeometric, step_m: float) -> FloatArray:
        """Positions (M, 3) every ~``step_m`` along the path, following the space's curves."""
        if path.getStateCount() == 0:
            return np.empty((0, 3))
        p = og.PathGeometric(path)
        n = max(2, int(math.ceil(p.length() / max(step_m, 1e-3))) + 1)
        if self.kind == "r3":
            return self.path_to_array(p)[:, :3]
        p.interpolate(n)
        return self.path_to_array(p)[:, :3]

    def length_3d(self, s1: Any, s2: Any) -> float:
        """3D length of the space's curve between two states."""
        if self.kind == "r3":
            return float(self.space.distance(s1, s2))
        if self.kind == "dubins":
            dub = self.space.getSubspace(0)
            lxy = float(dub.distance(s1[0], s2[0]))
            dz = s2[1][0] - s1[1][0]
            return math.hypot(lxy, dz)
        return float(self.space.distance(s1, s2))


def build_space(
    kind: str,
    lo_m: npt.ArrayLike,
    hi_m: npt.ArrayLike,
    turning_radius_m: float = 3.5,
    max_pitch_rad: float = 0.35,
    z_weight: float = 1.0,
) -> PlanningSpace:
    """The OMPL space of ``kind`` bounded to the box [lo, hi]."""
    lo = np.asarray(lo_m, dtype=np.float64).reshape(3)
    hi = np.asarray(hi_m, dtype=np.float64).reshape(3)
    if not np.all(hi > lo):
        raise ValueError(f"space bounds need lo < hi, got {lo} / {hi}")
    if kind == "r3":
        sp = ob.RealVectorStateSpace(3)
        b = ob.RealVectorBounds(3)
        for i in range(3):
            b.setLow(i, float(lo[i]))
            b.setHigh(i, float(hi[i]))
        sp.setBounds(b)
        return PlanningSpace("r3", sp, lo, hi)
    if not (turning_radius_m > 0.0 and math.isfinite(turning_radius_m)):
        raise ValueError(f"turning radius must be > 0, got {turning_radius_m}")
    if kind == "dubins":
        dub = ob.DubinsStateSpace(float(turning_radius_m))
        b2 = ob.RealVectorBounds(2)
        for i in range(2):
            b2.setLow(i, float(lo[i]))
            b2.setHigh(i, float(hi[i]))
        dub.setBounds(b2)
        zs = ob.RealVectorStateSpace(1)
        b1 = ob.RealVectorBounds(1)
        b1.setLow(0, float(lo[2]))
        b1.setHigh(0, float(hi[2]))
        zs.setBounds(b1)
        cs = ob.CompoundStateSpace()
        cs.addSubspace(dub, 1.0)
        cs.addSubspace(zs, float(z_weight))
        cs.lock()
        return PlanningSpace("dubins", cs, lo, hi, float(turning_radius_m))
    if kind == "owen":
        if not 0.0 < max_pitch_rad < math.pi / 2:
            raise ValueError(f"max pitch must be in (0, pi/2), got {max_pitch_rad}")
        sp = ob.OwenStateSpace(float(turning_radius_m), float(max_pitch_rad))
        b = ob.RealVectorBounds(3)
        for i in range(3):
            b.setLow(i, float(lo[i]))
            b.setHigh(i, float(hi[i]))
        sp.setBounds(b)
        return PlanningSpace("owen", sp, lo, hi, float(turning_radius_m), float(max_pitch_rad))
    raise ValueError(f"unknown state space {kind!r} (known: {', '.join(SPACE_KINDS)})")

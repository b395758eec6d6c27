"""Guidance and kinematic control of the USM (thesis Part VI, chapter 15, appendix E).

Modules: ``path`` (arc-length C2 spline, frames), ``projection`` (Newton projection),
``guidance`` (base-link LOS / ILOS), ``kinematics`` (D-H link chain, Jacobians, eq. (15.28)),
``clik`` (end-effector tasks, damped CLIK), ``modes`` (figure 15.1 state machine, DP full body),
``law`` (``ControlLaw``), ``metrics``, ``scenarios`` (section 15.4 cases), ``cli`` (+ plots).
"""

from __future__ import annotations

__all__: list[str] = []

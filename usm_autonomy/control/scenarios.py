"""Simulation scenarios of section 15.4 and the kinematic closed loop that runs them.

The loop steps :class:`~usm_autonomy.control.law.ControlLaw` at ``dt_s`` (100 Hz by default) and
integrates eq. (15.28) with ``substeps`` Euler steps per period under a zero-order hold of the
commands; a constant ocean current adds an NED velocity to the base. Cases:

- ``line``: 10 m straight line, start 2 m to starboard of it, heading along it;
- ``hairpin05`` / ``hairpin033``: 5 m lead-in, half circle of curvature 0.5 / 0.33 1/m sampled by
  waypoints, 5 m lead-out, all through one natural cubic spline (so the curvature ripples,
  figure 15.11); start on the path;
- ``helix``: level lead-in into 1.25 turns of a climbing helix (radius 2.5 m, 0.8 m of climb per
  radian): pitch attitude, vertical bending at the transition, torsion;
- ``current``: 30 m straight line with a 0.2 m/s cross current (east), start on the path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from usm_autonomy.control.guidance import GuidanceParams
from usm_autonomy.control.kinematics import (
    UsmGeometry,
    UsmState,
    chain_kinematics,
    eelume_like_geometry,
    integrate_kinematics,
    rotation_zyx,
)
from usm_autonomy.control.law import ControlLaw, ControlOutput, ControlParams
from usm_autonomy.control.metrics import TrackingMetrics, TrackLog, compute_metrics
from usm_autonomy.control.modes import ControlMode
from usm_autonomy.control.path import SplinePath

__all__ = [
    "CASES",
    "Scenario",
    "SimulationResult",
    "hairpin",
    "helix",
    "make_scenario",
    "run_scenario",
    "simulate",
    "straight_line",
    "with_guidance",
]

FloatArray = NDArray[np.float64]
CASES = ("line", "hairpin05", "hairpin033", "helix", "current")


def straight_line(length_m: float = 10.0) -> SplinePath:
    """Straight line north from the origin."""
    return SplinePath([[0.0, 0.0, 0.0], [length_m, 0.0, 0.0]])


def hairpin(kappa: float, lead_m: float = 5.0, arc_points: int = 9) -> SplinePath:
    """Lead-in north, half circle of curvature ``kappa`` turning to starboard, lead-out south."""
    r = 1.0 / kappa
    pts = [[0.0, 0.0, 0.0], [0.5 * lead_m, 0.0, 0.0], [lead_m, 0.0, 0.0]]
    for a in np.linspace(0.0, math.pi, arc_points)[1:-1]:
        pts.append([lead_m + r * math.sin(a), r - r * math.cos(a), 0.0])
    pts += [[lead_m, 2.0 * r, 0.0], [0.5 * lead_m, 2.0 * r, 0.0], [0.0, 2.0 * r, 0.0]]
    return SplinePath(pts)


def helix(
    radius_m: float = 2.5, climb_m_per_rad: float = 0.8, turns: float = 1.25,
    points_per_turn: int = 12, lead_m: float = 3.0,
) -> SplinePath:
    """Level lead-in, then a helix climbing (NED z decreasing) while turning to starboard."""
    a = np.linspace(0.0, 2.0 * math.pi * turns, max(4, round(points_per_turn * turns)) + 1)
    pts = np.column_stack(
        [radius_m * np.sin(a), radius_m * (1.0 - np.cos(a)), -climb_m_per_rad * a]
    )
    lead = np.array([[-lead_m, 0.0, 0.0], [-0.5 * lead_m, 0.0, 0.0]])
    return SplinePath(np.vstack([lead, pts]))


@dataclass(frozen=True, eq=False)
class Scenario:
    """A closed-loop test case: path, start state, duration, disturbance, tuning."""

    name: str
    path: SplinePath
    initial_state: UsmState
    duration_s: float
    ss_start_s: float
    params: ControlParams = field(default_factory=ControlParams)
    current_ned_m_s: FloatArray | None = None


@dataclass(frozen=True, eq=False)
class SimulationResult:
    scenario: Scenario
    log: TrackLog
    metrics: TrackingMetrics
    final_mode: ControlMode
    outputs_finite: bool


def _start_on_path(geometry: UsmGeometry, path: SplinePath, s_m: float, offset_ned: ArrayLike
                   ) -> UsmState:
    pt = path.evaluate(s_m)
    t = pt.tangent
    psi = math.atan2(t[1], t[0])
    theta = -math.asin(max(-1.0, min(1.0, t[2])))
    return UsmState(
        rotation_zyx(0.0, theta, psi),
        pt.position + np.asarray(offset_ned, dtype=float),
        np.zeros(geometry.n_joints),
    )


def make_scenario(
    name: str, geometry: UsmGeometry | None = None, params: ControlParams | None = None
) -> Scenario:
    """One of :data:`CASES` with default tuning (``params`` overrides it)."""
    geo = geometry if geometry is not None else eelume_like_geometry()
    prm = params if params is not None else ControlParams()
    speed = prm.guidance.speed_m_s
    if name == "line":
        path = straight_line(10.0)
        return Scenario(name, path, _start_on_path(geo, path, 0.0, [0.0, 2.0, 0.0]),
                        path.length_m / speed + 2.0, 10.0, prm)
    if name in ("hairpin05", "hairpin033"):
        path = hairpin(0.5 if name == "hairpin05" else 1.0 / 3.0)
        return Scenario(name, path, _start_on_path(geo, path, 0.0, [0.0, 0.0, 0.0]),
                        path.length_m / speed + 2.0, 2.0, prm)
    if name == "helix":
        path = helix()
        return Scenario(name, path, _start_on_path(geo, path, 0.0, [0.0, 0.0, 0.0]),
                        path.length_m / speed + 2.0, 2.0, prm)
    if name == "current":
        path = straight_line(30.0)
        return Scenario(name, path, _start_on_path(geo, path, 0.0, [0.0, 0.0, 0.0]),
                        1.25 * path.length_m / speed, 40.0, prm, np.array([0.0, 0.2, 0.0]))
    raise ValueError(f"unknown control test case {name!r}; choose one of {CASES}")


def with_guidance(params: ControlParams, **changes: object) -> ControlParams:
    """Copy of ``params`` with some guidance fields replaced."""
    g: GuidanceParams = replace(params.guidance, **changes)  # type: ignore[arg-type]
    return replace(params, guidance=g)


def simulate(
    geometry: UsmGeometry,
    scenario: Scenario,
    *,
    dt_s: float = 0.01,
    substeps: int = 4,
) -> tuple[TrackLog, ControlMode, bool]:
    """Closed loop: ControlLaw + eq. (15.28); stops when the law leaves MOVE FULL BODY."""
    law = ControlLaw(geometry, scenario.params)
    law.set_path(scenario.path)
    st = scenario.initial_state
    n = int(math.ceil(scenario.duration_s / dt_s))
    nj = geometry.n_joints
    t_log = np.zeros(n)
    pb, ph, pt = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    yb, yh, yt, yr = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    qd_log, q_log = np.zeros((n, nj)), np.zeros((n, nj))
    jp = np.zeros((n, nj, 3))
    finite = True
    mode = law.mode
    k = 0
    h = dt_s / substeps
    for k in range(n):
        t = k * dt_s
        out: ControlOutput = law.step(t, st.R_wb, st.p_w, st.q)
        finite &= bool(np.all(np.isfinite(out.twist_b)) and np.all(np.isfinite(out.qdot)))
        ck = chain_kinematics(geometry, st.R_wb, st.p_w, st.q)
        t_log[k] = t
        pb[k], ph[k], pt[k] = st.p_w, ck.p_head_w, ck.p_tail_w
        fr = ck.link_frames_w
        yb[k] = math.atan2(st.R_wb[1, 0], st.R_wb[0, 0])
        yh[k] = math.atan2(fr[-1, 1, 0], fr[-1, 0, 0])
        yt[k] = math.atan2(fr[0, 1, 0], fr[0, 0, 0])
        yr[k] = out.twist_b[5]
        qd_log[k], q_log[k] = out.qdot, st.q
        jp[k] = ck.joint_positions_w
        mode = out.mode
        if mode is not ControlMode.MOVE_FULL_BODY:
            break
        for _ in range(substeps):
            st = integrate_kinematics(
                geometry, st, out.twist_b, out.qdot, h, scenario.current_ned_m_s
            )
    m = k + 1
    log = TrackLog(
        t_log[:m], pb[:m], ph[:m], pt[:m], yb[:m], yh[:m], yt[:m], yr[:m], qd_log[:m],
        jp[:m], q_log[:m],
    )
    return log, mode, finite


def run_scenario(
    name: str,
    params: ControlParams | None = None,
    geometry: UsmGeometry | None = None,
    *,
    dt_s: float = 0.01,
    substeps: int = 4,
) -> SimulationResult:
    """Build, simulate and measure one case."""
    geo = geometry if geometry is not None else eelume_like_geometry()
    sc = make_scenario(name, geo, params)
    log, mode, finite = simulate(geo, sc, dt_s=dt_s, substeps=substeps)
    return SimulationResult(sc, log, compute_metrics(sc.path, log, sc.ss_start_s), mode, finite)

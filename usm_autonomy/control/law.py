"""The control law: guidance + CLIK + station keeping behind the mode machine (figure 15.2).

``ControlLaw(geometry, params)`` is configured with a path (``set_path``) and stepped with the
base pose and joint angles; it returns the base twist and joint rates for the low-level
controllers (section 15.1). It never returns non-finite commands: invalid or stale input, or a
numerical fault, sends it to STOPPING (zero commands) with a reason; a path it cannot follow is
refused at ``set_path`` (:class:`PathError`), or, when the deviation bound Delta_pi is violated
while moving, ends in STOPPING with outcome "objective unattainable".

Move full body, per step: base guidance (eqs. (15.2)-(15.4), (15.13)); forward kinematics and tip
Jacobians; windowed Newton projection of each tip around the base parameter (appendix E,
figure 15.4); tip tasks and CLIK (eqs. (15.18), (15.19), (15.21)). An open path is complete when
the base parameter reaches its end: the law then holds the pose reached (DP full body).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from usm_autonomy.control.clik import (
    ClikParams,
    PostureModel,
    TipTask,
    clik_joint_rates,
    posture_reference,
    tip_task,
)
from usm_autonomy.control.guidance import (
    GuidanceOutput,
    GuidanceParams,
    GuidanceState,
    base_guidance,
)
from usm_autonomy.control.kinematics import UsmGeometry, chain_kinematics, curvature_limits
from usm_autonomy.control.modes import (
    ControlEvent,
    ControlMode,
    ControlStateMachine,
    HoldReference,
    Outcome,
    StationKeepingParams,
    station_keeping,
)
from usm_autonomy.control.path import PathError, SplinePath
from usm_autonomy.control.projection import _project_kernel, end_effector_window, project_global

__all__ = [
    "ControlDiagnostics",
    "ControlInputError",
    "ControlLaw",
    "ControlOutput",
    "ControlParams",
    "validate_path",
]

FloatArray = NDArray[np.float64]
_NAN3 = np.full(3, np.nan)
_EYE3 = np.eye(3)


def _is_rotation(R: FloatArray, tol: float = 1e-3) -> bool:
    """Orthonormal with determinant +1 (within ``tol``)."""
    if float(np.abs(R.T @ R - _EYE3).max()) > tol:
        return False
    (a, b, c), (d, e, f), (g, h, i) = R.tolist()
    return bool(a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g) > 0.0)


class ControlInputError(ValueError):
    """A malformed argument to the control law (wrong shape or type)."""


@dataclass(frozen=True)
class ControlParams:
    """All tuning of the control law (see the report for the config keys)."""

    guidance: GuidanceParams = field(default_factory=GuidanceParams)
    clik: ClikParams = field(default_factory=ClikParams)
    station: StationKeepingParams = field(default_factory=StationKeepingParams)
    max_deviation_m: float = 0.5
    deviation_grace_s: float = 2.0
    approach_timeout_s: float = 120.0
    max_odometry_age_s: float = 0.2
    max_dt_s: float = 0.1
    nominal_dt_s: float = 0.01
    curvature_margin: float = 1.0
    max_path_slope_rad: float = 1.2

    def __post_init__(self) -> None:
        for name in ("max_deviation_m", "deviation_grace_s", "approach_timeout_s",
                     "max_odometry_age_s", "max_dt_s", "nominal_dt_s", "curvature_margin"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val > 0.0):
                raise ValueError(f"{name} must be finite and positive, got {val}")
        if not 0.0 < self.max_path_slope_rad < 0.5 * math.pi:
            raise ValueError("max_path_slope_rad must lie in (0, pi/2)")

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> ControlParams:
        """Build from a nested mapping (e.g. a config table): top-level field names plus the
        sub-tables ``guidance``, ``clik`` and ``station``. Unknown keys raise ValueError."""
        subs = {"guidance": GuidanceParams, "clik": ClikParams, "station": StationKeepingParams}
        top = {f.name for f in fields(cls)}
        kwargs: dict[str, Any] = {}
        for key, val in data.items():
            if key not in top:
                raise ValueError(f"unknown control parameter {key!r}")
            if key in subs:
                if not isinstance(val, Mapping):
                    raise ValueError(f"control parameter {key!r} must be a table")
                known = {f.name for f in fields(subs[key])}
                bad = sorted(set(val) - known)
                if bad:
                    raise ValueError(f"unknown control parameter(s) {key}.{', '.join(bad)}")
                kwargs[key] = subs[key](**val)
            else:
                kwargs[key] = float(val)
        return cls(**kwargs)


@dataclass(frozen=True, eq=False)
class ControlDiagnostics:
    """What the law saw and decided in one step (errors NaN where not computed)."""

    t_s: float
    mode: ControlMode
    outcome: Outcome
    reason: str
    s_base_m: float = math.nan
    s_head_m: float = math.nan
    s_tail_m: float = math.nan
    base_error_m: FloatArray = field(default_factory=lambda: _NAN3.copy())
    head_error_m: FloatArray = field(default_factory=lambda: _NAN3.copy())
    tail_error_m: FloatArray = field(default_factory=lambda: _NAN3.copy())
    psi_err_rad: float = math.nan
    theta_err_rad: float = math.nan
    ilos_integral_m: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True, eq=False)
class ControlOutput:
    """Base twist [u, v, w, p, q, r] (F_b), joint rates (N,), mode and diagnostics."""

    twist_b: FloatArray
    qdot: FloatArray
    mode: ControlMode
    diagnostics: ControlDiagnostics


def validate_path(path: SplinePath, geometry: UsmGeometry, params: ControlParams) -> None:
    """Refuse paths the USM cannot follow: curvature beyond eq. (12.3), near-vertical slope."""
    k_yaw, k_pitch = curvature_limits(geometry)
    k_h, k_v = path.curvature_components()
    s, _ = path.sample()
    for name, comp, lim in (("horizontal (yaw)", k_h, k_yaw), ("vertical (pitch)", k_v, k_pitch)):
        i = int(np.argmax(np.abs(comp)))
        if abs(comp[i]) > params.curvature_margin * lim:
            raise PathError(
                f"path {name} curvature {abs(comp[i]):.3f} 1/m at s = {s[i]:.2f} m exceeds the "
                f"USM limit {params.curvature_margin * lim:.3f} 1/m (eq. 12.3)"
            )
    slope = path.max_slope_rad()
    if slope > params.max_path_slope_rad:
        raise PathError(
            f"path slope {math.degrees(slope):.1f} deg exceeds "
            f"{math.degrees(params.max_path_slope_rad):.1f} deg (Euler-angle singularity)"
        )


class ControlLaw:
    """Full-body path-following controller of a USM (thesis chapter 15)."""

    def __init__(self, geometry: UsmGeometry, params: ControlParams | None = None) -> None:
        self._geometry = geometry
        self._params = params if params is not None else ControlParams()
        self._machine = ControlStateMachine()
        self._path: SplinePath | None = None
        self._hold: HoldReference | None = None
        self._t_prev: float | None = None
        self._reset_move_state()
        self._buf = np.zeros((6, 3))
        self._zero_twist = np.zeros(6)
        self._zero_q = np.zeros(geometry.n_joints)
        self._posture = PostureModel.of(geometry)

    # ------------------------------------------------------------------ configuration
    @property
    def geometry(self) -> UsmGeometry:
        return self._geometry

    @property
    def params(self) -> ControlParams:
        return self._params

    @property
    def mode(self) -> ControlMode:
        return self._machine.mode

    @property
    def outcome(self) -> Outcome:
        return self._machine.outcome

    @property
    def reason(self) -> str:
        return self._machine.reason

    @property
    def path(self) -> SplinePath | None:
        return self._path

    @property
    def guidance_state(self) -> GuidanceState | None:
        return self._gstate

    def _reset_move_state(self) -> None:
        self._gstate: GuidanceState | None = None
        self._s_head: float | None = None
        self._s_tail: float | None = None
        self._t_move: float | None = None
        self._converged = False
        self._t_deviation: float | None = None

    def set_path(self, path: SplinePath | ArrayLike, *, closed: bool = False) -> SplinePath:
        """Validate and follow a new path (MOVE event). Raises :class:`PathError` if refused."""
        sp = path if isinstance(path, SplinePath) else SplinePath(path, closed=closed)
        validate_path(sp, self._geometry, self._params)
        self._path = sp
        self._reset_move_state()
        self._machine.fire(ControlEvent.MOVE, "new path")
        return sp

    def hold(self, reference: HoldReference | None = None) -> None:
        """Station keeping (HOLD event) at ``reference``, or at the next pose received."""
        self._hold = reference
        self._machine.fire(ControlEvent.HOLD, "hold requested")

    def stop(self, reason: str = "stop requested") -> None:
        """Zero commands until the next ``hold`` or ``set_path`` (STOP event)."""
        self._machine.fire(ControlEvent.STOP, reason, Outcome.STOP_REQUESTED)

    # ------------------------------------------------------------------ stepping
    def _stopped(self, t_s: float, outcome: Outcome | None, reason: str) -> ControlOutput:
        if outcome is not None and self._machine.mode is not ControlMode.STOPPING:
            self._machine.fire(ControlEvent.STOP, reason, outcome)
        m = self._machine
        return ControlOutput(
            self._zero_twist.copy(),
            self._zero_q.copy(),
            m.mode,
            ControlDiagnostics(t_s, m.mode, m.outcome, m.reason),
        )

    def step(
        self,
        t_s: float,
        R_wb: ArrayLike,
        p_w: ArrayLike,
        q: ArrayLike,
        *,
        pose_t_s: float | None = None,
    ) -> ControlOutput:
        """One control period at time ``t_s`` with the base pose and joints measured at
        ``pose_t_s`` (default ``t_s``). Raises :class:`ControlInputError` for wrong shapes only."""
        n = self._geometry.n_joints
        try:
            R = np.asarray(R_wb, dtype=float)
            p = np.asarray(p_w, dtype=float)
            qq = np.asarray(q, dtype=float)
            t = float(t_s)
            t_pose = t if pose_t_s is None else float(pose_t_s)
        except (TypeError, ValueError) as exc:
            raise ControlInputError(f"control inputs must be numeric: {exc}") from exc
        if R.shape != (3, 3) or p.shape != (3,) or qq.shape != (n,):
            raise ControlInputError(
                f"expected R_wb (3, 3), p_w (3,), q ({n},); got {R.shape}, {p.shape}, {qq.shape}"
            )
        if not (math.isfinite(t) and math.isfinite(t_pose)):
            return self._stopped(t, Outcome.INVALID_INPUT, "non-finite time stamp")
        if self._t_prev is not None and t < self._t_prev:
            return self._stopped(t, Outcome.INVALID_INPUT, "time stamp went backwards")
        dt = 0.0 if self._t_prev is None else min(t - self._t_prev, self._params.max_dt_s)
        self._t_prev = t
        if not math.isfinite(float(R.sum()) + float(p.sum()) + float(qq.sum())):
            return self._stopped(t, Outcome.INVALID_INPUT, "non-finite pose or joint angles")
        if not _is_rotation(R):
            return self._stopped(t, Outcome.INVALID_INPUT, "R_wb is not a rotation matrix")
        age = t - t_pose
        if age > self._params.max_odometry_age_s:
            return self._stopped(
                t, Outcome.STALE_ODOMETRY,
                f"odometry {age:.3f} s old (limit {self._params.max_odometry_age_s} s)",
            )
        mode = self._machine.mode
        if mode is ControlMode.STOPPING:
            return self._stopped(t, None, "")
        if mode is ControlMode.MOVE_FULL_BODY:
            out = self._move(t, dt, R, p, qq)
        else:
            out = self._station(t, R, p, qq)
        if not math.isfinite(float(out.twist_b.sum()) + float(out.qdot.sum())):
            return self._stopped(t, Outcome.NUMERICAL_FAULT, "non-finite command computed")
        return out

    def _station(
        self,
        t: float,
        R: FloatArray,
        p: FloatArray,
        q: FloatArray,
        extra: dict[str, Any] | None = None,
    ) -> ControlOutput:
        if self._hold is None:
            self._hold = HoldReference.from_pose(R, p, q)
        twist, qdot = station_keeping(
            self._geometry, self._params.station, self._hold, R, p, q
        )
        m = self._machine
        diag = ControlDiagnostics(t, m.mode, m.outcome, m.reason, **(extra or {}))
        return ControlOutput(twist, qdot, m.mode, diag)

    def _tip(
        self,
        path: SplinePath,
        s_prev: float | None,
        offset_m: float,
        s_base: float,
        p_tip: FloatArray,
        v_from_base: FloatArray,
    ) -> TipTask:
        lo, hi = end_effector_window(s_base, offset_m, self._params.clik.window_fraction)
        buf = self._buf
        if s_prev is None:
            s = project_global(path, p_tip, lo, hi, spacing_m=0.05, out=buf).s_m
        else:
            s, _, _, _ = _project_kernel(
                p_tip, s_prev, lo, hi, 1e-9, 30, 0.5, hi - lo, *path.kernel_args, buf
            )
        return tip_task(buf, s, p_tip, self._params.clik, v_from_base)

    def _move(
        self, t: float, dt: float, R: FloatArray, p: FloatArray, q: FloatArray
    ) -> ControlOutput:
        path = self._path
        assert path is not None
        params = self._params
        geo = self._geometry
        if self._gstate is None:
            self._gstate = GuidanceState(project_global(path, p).s_m)
            self._t_move = t
        g: GuidanceOutput = base_guidance(path, params.guidance, self._gstate, R, p, dt, self._buf)
        if not path.closed and g.s_m >= path.length_m:
            self._machine.fire(
                ControlEvent.PATH_COMPLETE, f"reached the end of the path at t = {t:.2f} s"
            )
            self._hold = HoldReference.from_pose(R, p, q)
            self._reset_move_state()
            return self._station(t, R, p, q, {"s_base_m": g.s_m, "base_error_m": g.error_path_m})
        chain = chain_kinematics(geo, R, p, q)
        twist = g.twist_b
        head = self._tip(
            path, self._s_head, geo.head_offset_m, g.s_m, chain.p_head_w,
            chain.J_head_base @ twist,
        )
        tail = self._tip(
            path, self._s_tail, -geo.tail_offset_m, g.s_m, chain.p_tail_w,
            chain.J_tail_base @ twist,
        )
        self._s_head, self._s_tail = head.s_m, tail.s_m
        dt_pred = dt if dt > 0.0 else params.nominal_dt_s
        q_ref = posture_reference(path, self._posture, geo, g.s_m)
        qdot = clik_joint_rates(geo, chain, q, head, tail, dt_pred, params.clik, q_ref)
        self._monitor(t, g, head, tail)
        m = self._machine
        gs = self._gstate
        diag = ControlDiagnostics(
            t, m.mode, m.outcome, m.reason,
            s_base_m=g.s_m, s_head_m=head.s_m, s_tail_m=tail.s_m,
            base_error_m=g.error_path_m, head_error_m=head.error_path_m,
            tail_error_m=tail.error_path_m, psi_err_rad=g.psi_err_rad,
            theta_err_rad=g.theta_err_rad, ilos_integral_m=(gs.y_int_m, gs.z_int_m),
        )
        if m.mode is ControlMode.STOPPING:
            return ControlOutput(self._zero_twist.copy(), self._zero_q.copy(), m.mode, diag)
        return ControlOutput(twist.copy(), qdot, m.mode, diag)

    def _monitor(self, t: float, g: GuidanceOutput, head: TipTask, tail: TipTask) -> None:
        """Fire UNATTAINABLE when a guided link stays outside Delta_pi (section 15.2.1).

        Deviations: the base link from its propagated path frame (so a vehicle that stops
        making progress counts too), each tip that has joints from its projection. Until all are
        inside Delta_pi once (the approach), only ``approach_timeout_s`` applies; afterwards a
        deviation lasting longer than ``deviation_grace_s`` ends the objective.
        """
        params = self._params
        geo = self._geometry
        bound = params.max_deviation_m
        e = g.error_path_m  # base: distance to its path-frame target (along-track included)
        devs = {"base link": math.sqrt(float(e @ e))}
        if geo.head_joints.stop > geo.head_joints.start:
            devs["head"] = math.sqrt(float(head.error_w @ head.error_w))
        if geo.tail_joints.stop > geo.tail_joints.start:
            devs["tail"] = math.sqrt(float(tail.error_w @ tail.error_w))
        worst = max(devs, key=lambda k: devs[k])
        outside = devs[worst] > bound
        assert self._t_move is not None
        if not self._converged:
            if not outside:
                self._converged = True
            elif t - self._t_move > params.approach_timeout_s:
                self._machine.fire(
                    ControlEvent.UNATTAINABLE,
                    f"{worst} still {devs[worst]:.2f} m from the path after "
                    f"{params.approach_timeout_s:.0f} s (bound {bound} m)",
                )
            return
        if not outside:
            self._t_deviation = None
            return
        if self._t_deviation is None:
            self._t_deviation = t
        elif t - self._t_deviation > params.deviation_grace_s:
            self._machine.fire(
                ControlEvent.UNATTAINABLE,
                f"{worst} {devs[worst]:.2f} m from the path for more than "
                f"{params.deviation_grace_s} s (bound {bound} m)",
            )

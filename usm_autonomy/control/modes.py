"""Control-system modes of figure 15.1 and the station-keeping (DP full body) law.

The control state machine has three states, *DP full body*, *move full body* and *stopping*
(camera tracking is out of scope, as in the thesis). It is a pure transition table over plain
enums so a supervisor may wrap it (e.g. in ``transitions``); :class:`ControlStateMachine` adds the
current state, the last outcome and its reason.

    DP_FULL_BODY   --MOVE-->            MOVE_FULL_BODY
    MOVE_FULL_BODY --HOLD-->            DP_FULL_BODY
    MOVE_FULL_BODY --PATH_COMPLETE-->   DP_FULL_BODY
    MOVE_FULL_BODY --MOVE-->            MOVE_FULL_BODY   (new path)
    MOVE_FULL_BODY --UNATTAINABLE-->    STOPPING         ("objective unattainable")
    any            --STOP-->            STOPPING         (stale or invalid input, request)
    STOPPING       --HOLD / MOVE-->     DP_FULL_BODY / MOVE_FULL_BODY
    DP_FULL_BODY   --HOLD-->            DP_FULL_BODY     (new hold reference)

Station keeping holds the base pose and the joint angles captured on entry: proportional
position and yaw/pitch control of the base (roll to zero, assumption 15.2.2) and proportional
joint control, each saturated.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from usm_autonomy.control.guidance import euler_rates_to_body, wrap_angle
from usm_autonomy.control.kinematics import UsmGeometry, euler_zyx

__all__ = [
    "ControlEvent",
    "ControlMode",
    "ControlStateMachine",
    "HoldReference",
    "InvalidTransition",
    "Outcome",
    "StationKeepingParams",
    "station_keeping",
    "transition",
]

FloatArray = NDArray[np.float64]


class ControlMode(enum.Enum):
    DP_FULL_BODY = "dp_full_body"
    MOVE_FULL_BODY = "move_full_body"
    STOPPING = "stopping"


class ControlEvent(enum.Enum):
    MOVE = "move"
    HOLD = "hold"
    PATH_COMPLETE = "path_complete"
    UNATTAINABLE = "objective_unattainable"
    STOP = "stop"


class Outcome(enum.Enum):
    """Why the controller is where it is (reported in the diagnostics)."""

    NONE = "none"
    PATH_COMPLETE = "path_complete"
    OBJECTIVE_UNATTAINABLE = "objective_unattainable"
    STALE_ODOMETRY = "stale_odometry"
    INVALID_INPUT = "invalid_input"
    STOP_REQUESTED = "stop_requested"
    NUMERICAL_FAULT = "numerical_fault"


class InvalidTransition(ValueError):
    """An event that the current control mode does not accept."""


_M, _E = ControlMode, ControlEvent
TRANSITIONS: dict[tuple[ControlMode, ControlEvent], ControlMode] = {
    (_M.DP_FULL_BODY, _E.MOVE): _M.MOVE_FULL_BODY,
    (_M.DP_FULL_BODY, _E.HOLD): _M.DP_FULL_BODY,
    (_M.MOVE_FULL_BODY, _E.MOVE): _M.MOVE_FULL_BODY,
    (_M.MOVE_FULL_BODY, _E.HOLD): _M.DP_FULL_BODY,
    (_M.MOVE_FULL_BODY, _E.PATH_COMPLETE): _M.DP_FULL_BODY,
    (_M.MOVE_FULL_BODY, _E.UNATTAINABLE): _M.STOPPING,
    (_M.STOPPING, _E.HOLD): _M.DP_FULL_BODY,
    (_M.STOPPING, _E.MOVE): _M.MOVE_FULL_BODY,
}
for _mode in ControlMode:
    TRANSITIONS[(_mode, _E.STOP)] = _M.STOPPING


def transition(mode: ControlMode, event: ControlEvent) -> ControlMode:
    """Next mode for ``event`` in ``mode``; raises :class:`InvalidTransition` if not allowed."""
    try:
        return TRANSITIONS[(mode, event)]
    except KeyError:
        raise InvalidTransition(
            f"event {event.value!r} is not valid in mode {mode.value!r}"
        ) from None


_EVENT_OUTCOME = {
    _E.PATH_COMPLETE: Outcome.PATH_COMPLETE,
    _E.UNATTAINABLE: Outcome.OBJECTIVE_UNATTAINABLE,
}


@dataclass
class ControlStateMachine:
    """Current mode plus the outcome and reason of the last transition."""

    mode: ControlMode = ControlMode.DP_FULL_BODY
    outcome: Outcome = Outcome.NONE
    reason: str = ""
    history: list[tuple[ControlMode, ControlEvent, ControlMode]] = field(default_factory=list)

    def fire(self, event: ControlEvent, reason: str = "", outcome: Outcome | None = None) -> None:
        """Apply ``event``; MOVE and HOLD clear the outcome, others record it with ``reason``."""
        new = transition(self.mode, event)
        self.history.append((self.mode, event, new))
        del self.history[:-32]
        self.mode = new
        if event in (_E.MOVE, _E.HOLD):
            self.outcome, self.reason = Outcome.NONE, reason
        else:
            self.outcome = outcome if outcome is not None else _EVENT_OUTCOME.get(
                event, Outcome.STOP_REQUESTED
            )
            self.reason = reason


@dataclass(frozen=True)
class StationKeepingParams:
    """Gains and saturations of the DP full-body law."""

    k_position: float = 0.5
    k_attitude: float = 1.0
    k_joint: float = 1.0
    max_speed_m_s: float = 0.3
    max_body_rate_rad_s: float = 0.5

    def __post_init__(self) -> None:
        for name in ("k_position", "k_attitude", "k_joint", "max_speed_m_s",
                     "max_body_rate_rad_s"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val > 0.0):
                raise ValueError(f"{name} must be finite and positive, got {val}")


@dataclass(frozen=True, eq=False)
class HoldReference:
    """Pose and joint angles to hold: position (NED), yaw and pitch of the base, joints."""

    p_w: FloatArray
    psi_rad: float
    theta_rad: float
    q: FloatArray

    @classmethod
    def from_pose(cls, R_wb: FloatArray, p_w: FloatArray, q: FloatArray) -> HoldReference:
        _, theta, psi = euler_zyx(R_wb)
        return cls(np.array(p_w, dtype=float), psi, theta, np.array(q, dtype=float))


def station_keeping(
    geometry: UsmGeometry,
    params: StationKeepingParams,
    ref: HoldReference,
    R_wb: FloatArray,
    p_w: FloatArray,
    q: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """(twist_b, qdot) that drive the base pose and joints to ``ref`` (DP full body)."""
    v_w = params.k_position * (ref.p_w - p_w)
    speed = float(np.linalg.norm(v_w))
    if speed > params.max_speed_m_s:
        v_w *= params.max_speed_m_s / speed
    v_b = R_wb.T @ v_w
    phi, theta, psi = euler_zyx(R_wb)
    k = params.k_attitude
    p_r, q_r, r_r = euler_rates_to_body(
        phi, theta, -k * phi, k * (ref.theta_rad - theta), k * wrap_angle(ref.psi_rad - psi)
    )
    rate = math.sqrt(p_r * p_r + q_r * q_r + r_r * r_r)
    if rate > params.max_body_rate_rad_s:
        s = params.max_body_rate_rad_s / rate
        p_r, q_r, r_r = p_r * s, q_r * s, r_r * s
    lim = geometry.joint_rate_limit_rad_s
    qdot = np.clip(params.k_joint * (ref.q - q), -lim, lim)
    return np.array([v_b[0], v_b[1], v_b[2], p_r, q_r, r_r]), qdot

"""Typed bus messages: frozen dataclasses, one per topic kind.

Conventions (docs/architecture.md): every message carries ``t_ns``, the vehicle-clock time of the
measurement or decision in integer nanoseconds; the inertial frame is NED, the body frame is
forward-right-down; SI units; quaternions are ``(w, x, y, z)`` Hamilton, ``q_wb`` rotating body
vectors into the world frame. NumPy arrays in messages are treated as read-only by convention:
a publisher must not mutate an array after publishing it.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

__all__ = [
    "FloatArray",
    "ImuSample",
    "DepthSample",
    "StereoFrame",
    "Odometry",
    "SlamStatus",
    "SlamState",
    "Keyframe",
    "MapPoints",
    "Detections",
    "OccupancyUpdate",
    "Goal",
    "Path",
    "VelocityCommand",
    "JointState",
    "MissionState",
    "HealthLevel",
    "Health",
    "LoopLag",
    "Event",
]

FloatArray = npt.NDArray[np.float64]


def _empty(*shape: int) -> FloatArray:
    return np.zeros(shape, dtype=np.float64)


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One inertial sample in the IMU frame (STIM300: 125 Hz in the thesis set-up, table 4.2)."""

    t_ns: int
    omega_rad_s: FloatArray  # (3,) angular rate
    accel_m_s2: FloatArray  # (3,) specific force
    counter: int = 0  # datagram/sync-pulse counter, for gap detection
    temperature_c: float = float("nan")
    status: int = 0  # raw STIM300 status byte, 0 = all good


@dataclass(frozen=True, slots=True)
class DepthSample:
    """Pressure-derived depth (section 4.3.3: D = 8.86 V - 14.29 by default), positive down."""

    t_ns: int
    depth_m: float
    voltage_v: float = float("nan")


@dataclass(frozen=True, slots=True)
class StereoFrame:
    """A hardware-triggered stereo pair; ``seq`` is the trigger sequence number."""

    t_ns: int
    seq: int
    left: npt.NDArray[np.uint8]
    right: npt.NDArray[np.uint8] | None  # None when the right image was dropped


@dataclass(frozen=True, slots=True)
class Odometry:
    """Estimated body pose and velocity in the named map frame plus the map-to-NED transform."""

    t_ns: int
    frame_id: str
    p_m: FloatArray  # (3,) position of the body in frame_id
    q_wb: FloatArray  # (4,) orientation, (w, x, y, z)
    v_m_s: FloatArray  # (3,) velocity in frame_id
    covariance: FloatArray = field(default_factory=lambda: _empty(6, 6))  # pose cov, [p, theta]
    gyro_bias_rad_s: FloatArray = field(default_factory=lambda: _empty(3))
    accel_bias_m_s2: FloatArray = field(default_factory=lambda: _empty(3))
    T_ned_map: FloatArray = field(default_factory=lambda: np.eye(4))  # (4,4)
    source: str = "slam"  # "slam", or "oracle" for the simulator's named ground-truth mode


class SlamStatus(enum.Enum):
    NOT_INITIALISED = "not_initialised"
    INITIALISING = "initialising"
    TRACKING = "tracking"
    LOST = "lost"
    RELOCALISED = "relocalised"


@dataclass(frozen=True, slots=True)
class SlamState:
    t_ns: int
    status: SlamStatus
    reason: str = ""


@dataclass(frozen=True, slots=True)
class Keyframe:
    t_ns: int
    kf_id: int
    T_map_cam: FloatArray  # (4,4) left-camera pose in the map frame
    point_ids: npt.NDArray[np.int64]  # map points observed by this keyframe
    image: npt.NDArray[np.uint8] | None = None  # left image, for perception


@dataclass(frozen=True, slots=True)
class MapPoints:
    """Map points in the map frame; ``labels`` index the semantic classes (-1 = no class)."""

    t_ns: int
    frame_id: str
    ids: npt.NDArray[np.int64]
    p_m: FloatArray  # (N, 3)
    labels: npt.NDArray[np.int64] | None = None
    certainty: FloatArray | None = None  # (N,) label certainty in [0, 1]


@dataclass(frozen=True, slots=True)
class Detections:
    """2D detections on one image; ``boxes_px`` rows are (x_min, y_min, x_max, y_max)."""

    t_ns: int
    frame_seq: int
    boxes_px: FloatArray  # (N, 4)
    class_ids: npt.NDArray[np.int64]  # (N,)
    scores: FloatArray  # (N,)
    detector: str = ""


@dataclass(frozen=True, slots=True)
class OccupancyUpdate:
    """Voxels whose occupancy label changed: centres (N, 3) in NED and new labels."""

    t_ns: int
    resolution_m: float
    centres_ned: FloatArray
    occupied: npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class Goal:
    t_ns: int
    p_ned: FloatArray  # (3,)
    yaw_rad: float = float("nan")  # nan = free heading
    kind: str = "waypoint"  # waypoint, frontier, inspect, home


@dataclass(frozen=True, slots=True)
class Path:
    """A planned path: waypoints in NED; ``path_id`` changes on every replan."""

    t_ns: int
    path_id: int
    waypoints_ned: FloatArray  # (N, 3)
    speed_m_s: float = 0.5


@dataclass(frozen=True, slots=True)
class VelocityCommand:
    """Output of the kinematic controller: base twist in the body frame and joint rates."""

    t_ns: int
    twist_b: FloatArray  # (6,) [u, v, w, p, q, r] in m/s and rad/s
    joint_rates_rad_s: FloatArray  # (N_joints,)
    mode: str = "dp"


@dataclass(frozen=True, slots=True)
class JointState:
    """Measured joint angles of the USM (magnetic encoders, section 3.1).

    Ordered as the kinematics numbers them (``usm_autonomy.control.kinematics``): joint k sits
    between link k and link k+1, link 0 being the tail.
    """

    t_ns: int
    q_rad: FloatArray  # (N_joints,)


@dataclass(frozen=True, slots=True)
class MissionState:
    t_ns: int
    state: str
    previous: str = ""
    trigger: str = ""


class HealthLevel(enum.IntEnum):
    """Per-node health, ordered by severity (DUNE's entity states)."""

    OK = 0
    DEGRADED = 1
    FAILED = 2


@dataclass(frozen=True, slots=True)
class Health:
    t_ns: int
    source: str
    level: HealthLevel
    message: str = ""
    restarts: int = 0


@dataclass(frozen=True, slots=True)
class LoopLag:
    """Event-loop lag statistics over one reporting window, in milliseconds of wall time."""

    t_ns: int
    p50_ms: float
    p99_ms: float
    max_ms: float
    samples: int


@dataclass(frozen=True, slots=True)
class Event:
    """A module-level event for the mission state machine (e.g. source "slam", name "lost")."""

    t_ns: int
    source: str
    name: str
    reason: str = ""

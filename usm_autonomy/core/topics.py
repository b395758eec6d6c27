"""The daemon's topic catalogue (names, types and queue policies in one place).

Names follow ``<area>/<thing>``; simulator ground truth lives under ``sim/truth/...`` and may be
read only by evaluation and the explicitly named oracle-localisation mode.
"""

from __future__ import annotations

from typing import Any

from usm_autonomy.core import messages as m
from usm_autonomy.core.bus import Fifo, Latest, Topic

__all__ = [
    "IMU",
    "DEPTH",
    "STEREO",
    "ODOMETRY",
    "SLAM_STATE",
    "KEYFRAME",
    "MAP_POINTS",
    "DETECTIONS",
    "OCCUPANCY",
    "GOAL",
    "PATH",
    "CMD_VELOCITY",
    "JOINTS",
    "MISSION_STATE",
    "HEALTH",
    "LOOP_LAG",
    "EVENTS",
    "ALL_TOPICS",
]

IMU: Topic[m.ImuSample] = Topic("sensors/imu", m.ImuSample, Fifo(512))
DEPTH: Topic[m.DepthSample] = Topic("sensors/depth", m.DepthSample, Fifo(256))
STEREO: Topic[m.StereoFrame] = Topic("sensors/stereo", m.StereoFrame, Fifo(4))
ODOMETRY: Topic[m.Odometry] = Topic("slam/odometry", m.Odometry, Latest())
SLAM_STATE: Topic[m.SlamState] = Topic("slam/state", m.SlamState, Fifo(32))
KEYFRAME: Topic[m.Keyframe] = Topic("slam/keyframe", m.Keyframe, Fifo(16))
MAP_POINTS: Topic[m.MapPoints] = Topic("slam/map_points", m.MapPoints, Fifo(16))
DETECTIONS: Topic[m.Detections] = Topic("perception/detections", m.Detections, Fifo(32))
OCCUPANCY: Topic[m.OccupancyUpdate] = Topic("mapping/occupancy", m.OccupancyUpdate, Fifo(16))
GOAL: Topic[m.Goal] = Topic("planning/goal", m.Goal, Latest())
PATH: Topic[m.Path] = Topic("planning/path", m.Path, Latest())
CMD_VELOCITY: Topic[m.VelocityCommand] = Topic("control/command", m.VelocityCommand, Latest())
JOINTS: Topic[m.JointState] = Topic("vehicle/joints", m.JointState, Latest())
MISSION_STATE: Topic[m.MissionState] = Topic("mission/state", m.MissionState, Fifo(64))
HEALTH: Topic[m.Health] = Topic("daemon/health", m.Health, Fifo(256))
LOOP_LAG: Topic[m.LoopLag] = Topic("daemon/loop_lag", m.LoopLag, Latest())
EVENTS: Topic[m.Event] = Topic("mission/events", m.Event, Fifo(256))

ALL_TOPICS: tuple[Topic[Any], ...] = (
    IMU,
    DEPTH,
    STEREO,
    ODOMETRY,
    SLAM_STATE,
    KEYFRAME,
    MAP_POINTS,
    DETECTIONS,
    OCCUPANCY,
    GOAL,
    PATH,
    CMD_VELOCITY,
    JOINTS,
    MISSION_STATE,
    HEALTH,
    LOOP_LAG,
    EVENTS,
)

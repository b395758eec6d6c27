"""Simulator ground-truth topics (``sim/truth/...``) and their message dataclasses.

Only evaluation and the explicitly named oracle-localisation mode may read these topics
(core/topics.py). Frames: NED world, FRD bodies, optical camera frames (x right, y down,
z forward); poses are 4 x 4 homogeneous transforms T_w_x (x to world). Times in ``t_ns``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from usm_autonomy.core.bus import Fifo, Latest, Topic
from usm_autonomy.core.messages import FloatArray

__all__ = [
    "TruthState",
    "LinkPoses",
    "FrameTruth",
    "PerfectCloud",
    "PipeTruth",
    "TRUTH_STATE",
    "TRUTH_LINKS",
    "TRUTH_FRAME",
    "TRUTH_CLOUD",
    "TRUTH_PIPES",
    "SIM_TOPICS",
]


@dataclass(frozen=True, slots=True)
class TruthState:
    """True state of the IMU/body frame at one IMU sample, with the IMU's true biases."""

    t_ns: int
    p_ned: FloatArray  # (3,)
    q_wb: FloatArray  # (4,) (w, x, y, z)
    v_ned: FloatArray  # (3,)
    omega_b: FloatArray  # (3,) rad/s in the body frame
    gyro_bias_rad_s: FloatArray  # (3,)
    accel_bias_m_s2: FloatArray  # (3,)
    depth_m: float  # true depth of the IMU


@dataclass(frozen=True, slots=True)
class LinkPoses:
    """World poses of every link (tail first; one entry for the rig) and both cameras."""

    t_ns: int
    T_w_links: FloatArray  # (N, 4, 4)
    T_w_base: FloatArray  # (4, 4) floating-base frame F_b
    T_w_cam0: FloatArray  # (4, 4)
    T_w_cam1: FloatArray  # (4, 4)
    joint_angles_rad: FloatArray  # (N - 1,) (empty for the rig)


@dataclass(frozen=True, slots=True)
class FrameTruth:
    """Per-frame labels of the left image (``seq`` matches the StereoFrame)."""

    t_ns: int
    seq: int
    depth_m: npt.NDArray[np.float32]  # (H, W) z-depth, inf where nothing is hit
    instance: npt.NDArray[np.int32]  # (H, W) instance id, 0 = background
    boxes_px: FloatArray  # (N, 4) x_min, y_min, x_max, y_max
    class_ids: npt.NDArray[np.int64]  # (N,) 0 pipe segment, 1 junction/bend, 2 dock entrance
    instance_ids: npt.NDArray[np.int64]  # (N,)
    T_w_cam0: FloatArray  # (4, 4)


@dataclass(frozen=True, slots=True)
class PerfectCloud:
    """Idealised perception: world surface samples within range of the sensor (NED)."""

    t_ns: int
    origin_ned: FloatArray  # (3,)
    range_m: float
    p_ned: FloatArray  # (N, 3)
    class_ids: npt.NDArray[np.int64]  # (N,) -1 seabed/walls, 0 pipe, ... (world.CLASS_NAMES)


@dataclass(frozen=True, slots=True)
class PipeTruth:
    """Centre lines of all pipes (published once; latched)."""

    t_ns: int
    names: tuple[str, ...]
    axes_ned: tuple[FloatArray, ...]  # each (M, 3)
    radii_m: FloatArray  # (P,)
    hidden_m: tuple[tuple[tuple[float, float], ...], ...]  # covered sections per pipe


TRUTH_STATE: Topic[TruthState] = Topic("sim/truth/state", TruthState, Fifo(512))
TRUTH_LINKS: Topic[LinkPoses] = Topic("sim/truth/links", LinkPoses, Fifo(64))
TRUTH_FRAME: Topic[FrameTruth] = Topic("sim/truth/frame", FrameTruth, Fifo(8))
TRUTH_CLOUD: Topic[PerfectCloud] = Topic("sim/truth/cloud", PerfectCloud, Latest())
TRUTH_PIPES: Topic[PipeTruth] = Topic("sim/truth/pipes", PipeTruth, Latest())

SIM_TOPICS = (TRUTH_STATE, TRUTH_LINKS, TRUTH_FRAME, TRUTH_CLOUD, TRUTH_PIPES)

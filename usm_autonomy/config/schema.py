"""The typed configuration schema: one file kind per model, every key declared with ``param``.

File kinds (``configs/``):

- daemon (``configs/daemon.toml``): process-wide settings plus the paths of the other files;
- vehicle (``configs/vehicle/*.toml``): USM geometry and limits;
- sensors (``configs/sensors/*.toml``): IMU, pressure, cameras, sync board and calibration;
- mission (``configs/missions/*.toml``): the mission profile the daemon runs.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from usm_autonomy.config.params import Section, param
from usm_autonomy.drivers.gige.config import GigESection
from usm_autonomy.drivers.syncboard.settings import SyncBoardClientSection
from usm_autonomy.exploration.config import ExplorationSection
from usm_autonomy.io.settings import IoSection
from usm_autonomy.mapping.config import MappingSection
from usm_autonomy.planning.config import PlanningSection

__all__ = [
    "DaemonSection",
    "ClockSection",
    "LoopLagSection",
    "SupervisorSection",
    "BootSection",
    "ControlSection",
    "FilesSection",
    "DaemonFile",
    "VehicleFile",
    "ImuSection",
    "DepthSection",
    "CameraSection",
    "SyncBoardSection",
    "SensorsFile",
    "MissionFile",
    "FILE_KINDS",
]

PosFloat = Annotated[float, Field(gt=0.0)]


class DaemonSection(Section):
    vehicle_name: str = param(
        "usm1",
        unit="-",
        description="Vehicle identifier used in logs, Zenoh keys and recordings.",
        min_length=1,
        max_length=64,
    )
    source: Literal["sim", "hardware", "replay"] = param(
        "sim",
        unit="enum",
        description="Where sensor data comes from: the built-in simulator, the real drivers "
        "or a recording.",
    )
    log_level: Literal["debug", "info", "warning", "error"] = param(
        "info", unit="enum", description="Minimum level of log records."
    )
    log_format: Literal["auto", "console", "json"] = param(
        "auto",
        unit="enum",
        description="Log form: json lines with journald priorities, readable console, or auto "
        "(json under systemd).",
    )
    workers: int = param(2, unit="-", description="Threads in the CPU worker pool.", ge=1, le=32)


class ClockSection(Section):
    kind: Literal["sim", "real"] = param(
        "sim",
        unit="enum",
        description="Vehicle clock: simulated (stepped) or real host time.",
    )
    sim_rate: float = param(
        1.0,
        unit="x",
        description="Real-time factor of the simulated clock; 0 runs as fast as possible.",
        ge=0.0,
        le=1000.0,
    )


class LoopLagSection(Section):
    period_ms: float = param(
        10.0, unit="ms", description="Wake-up period of the loop-lag probe.", gt=0.0, le=1000.0
    )
    report_s: float = param(
        1.0, unit="s", description="Window over which lag statistics are reported.", gt=0.0
    )
    warn_p99_ms: float = param(
        20.0,
        unit="ms",
        description="p99 loop lag above which the daemon reports DEGRADED health.",
        gt=0.0,
    )


class SupervisorSection(Section):
    max_restarts: int = param(
        3,
        unit="-",
        description="Restarts of a failing node before it is escalated to the mission state "
        "machine.",
        ge=0,
        le=100,
    )
    backoff_s: float = param(
        0.5, unit="s", description="First restart back-off; doubles per restart.", ge=0.0, le=60.0
    )


class BootSection(Section):
    step_timeout_s: float = param(
        10.0,
        unit="s",
        description="Longest a boot step (hardware, sensors, SLAM initialisation) may take.",
        gt=0.0,
        le=600.0,
    )


class ControlSection(Section):
    rate_hz: float = param(
        100.0, unit="Hz", description="Control loop rate (guidance + CLIK).", gt=0.0, le=1000.0
    )
    law: Literal["los", "ilos"] = param(
        "ilos",
        unit="enum",
        description="Base-link guidance: proportional LOS, or integral LOS that removes the "
        "steady offset of a constant current.",
    )
    lookahead_m: float = param(
        0.5, unit="m", description="Guidance look-ahead distance Delta (eq. 15.2).", gt=0.0
    )
    max_deviation_m: float = param(
        0.5,
        unit="m",
        description="Allowed deviation from the path before the objective is unattainable.",
        gt=0.0,
    )
    max_odometry_age_s: float = param(
        0.2,
        unit="s",
        description="Odometry older than this stops the controller (stale input).",
        gt=0.0,
    )


class FilesSection(Section):
    vehicle: str = param(
        "vehicle/usm_10link.toml",
        unit="path",
        description="Vehicle geometry file, relative to this file's directory.",
    )
    sensors: str = param(
        "sensors/stereo_rig.toml",
        unit="path",
        description="Sensor and calibration file, relative to this file's directory.",
    )
    mission: str = param(
        "missions/pipe_inspection.toml",
        unit="path",
        description="Mission profile file, relative to this file's directory.",
    )


class DaemonFile(Section):
    daemon: DaemonSection = DaemonSection()
    clock: ClockSection = ClockSection()
    loop_lag: LoopLagSection = LoopLagSection()
    supervisor: SupervisorSection = SupervisorSection()
    boot: BootSection = BootSection()
    control: ControlSection = ControlSection()
    mapping: MappingSection = MappingSection()
    planning: PlanningSection = PlanningSection()
    exploration: ExplorationSection = ExplorationSection()
    io: IoSection = IoSection()
    files: FilesSection = FilesSection()


class VehicleFile(Section):
    """USM geometry: a base link followed by links joined by revolute yaw/pitch joints."""

    name: str = param("usm_10link", unit="-", description="Vehicle model name.", min_length=1)
    link_lengths_m: list[PosFloat] = param(
        [0.33] * 5 + [0.5] + [0.33] * 4,
        unit="m",
        description="Length of every link from the base (head) link to the tail.",
        min_length=2,
        max_length=40,
    )
    joint_axes: list[Literal["yaw", "pitch"]] = param(
        ["yaw", "pitch"] * 4 + ["yaw"],
        unit="enum",
        description="Axis of each joint between consecutive links (len = links - 1).",
        min_length=1,
    )
    base_link: int = param(
        5,
        unit="-",
        description="Index (counted from the head, 0-based) of the base link that carries the "
        "body frame (remark 15.2.1).",
        ge=0,
    )
    joint_limit_rad: float = param(
        0.52, unit="rad", description="Symmetric joint-angle limit |q_i| <= q_max.", gt=0.0, le=1.6
    )
    joint_rate_limit_rad_s: float = param(
        1.5, unit="rad/s", description="Joint-rate limit |qdot_i|.", gt=0.0, le=10.0
    )
    radius_m: float = param(
        0.1, unit="m", description="Link radius (capsule model for collision checks).", gt=0.0
    )
    safety_margin_m: float = param(
        0.3,
        unit="m",
        description="Extra clearance around the bounding volume (figure 14.8).",
        ge=0.0,
        le=5.0,
    )
    max_speed_m_s: float = param(
        1.0, unit="m/s", description="Largest commanded surge speed.", gt=0.0, le=5.0
    )

    @model_validator(mode="after")
    def _joints_match_links(self) -> VehicleFile:
        n = len(self.link_lengths_m)
        if len(self.joint_axes) != n - 1:
            raise ValueError(
                f"joint_axes has {len(self.joint_axes)} entries but {n} links need {n - 1}"
            )
        if self.base_link >= n:
            raise ValueError(f"base_link {self.base_link} is not one of the {n} links")
        return self


class ImuSection(Section):
    via: Literal["syncboard", "serial"] = param(
        "syncboard",
        unit="enum",
        description="How the STIM300 stream reaches the host: through the sync board, which "
        "stamps each datagram at its sync pulse (section 5.1.1), or directly on a serial port.",
    )
    port: str = param(
        "/dev/ttyUSB0",
        unit="path",
        description="Serial device of the STIM300 (the simulator serves a pty instead).",
    )
    baudrate: int = param(921600, unit="baud", description="Serial line rate of the STIM300.", gt=0)
    rate_hz: float = param(
        125.0, unit="Hz", description="IMU sample rate (datagram rate).", gt=0.0, le=2000.0
    )


class DepthSection(Section):
    slope_m_per_v: float = param(
        8.86,
        unit="m/V",
        description="Depth calibration slope: D = slope * V + offset (section 4.3.3).",
    )
    offset_m: float = param(
        -14.29, unit="m", description="Depth calibration offset (section 4.3.3)."
    )


class CameraSection(Section):
    width_px: int = param(644, unit="px", description="Image width.", gt=0, le=8192)
    height_px: int = param(482, unit="px", description="Image height.", gt=0, le=8192)
    fx_px: float = param(300.0, unit="px", description="Focal length x (pinhole).", gt=0.0)
    fy_px: float = param(300.0, unit="px", description="Focal length y (pinhole).", gt=0.0)
    cx_px: float = param(322.0, unit="px", description="Principal point x.")
    cy_px: float = param(241.0, unit="px", description="Principal point y.")
    distortion: list[float] = param(
        [0.0, 0.0, 0.0, 0.0],
        unit="-",
        description="Radial-tangential distortion k1, k2, p1, p2.",
        min_length=4,
        max_length=4,
    )
    baseline_m: float = param(
        0.12, unit="m", description="Stereo baseline (right camera along +x of the left).", gt=0.0
    )
    shutter_s: float = param(0.005, unit="s", description="Exposure time.", gt=0.0, le=0.1)


class SyncBoardSection(Section):
    host: str = param("127.0.0.1", unit="-", description="Sync-board IP address.", min_length=1)
    port: int = param(5700, unit="-", description="Sync-board UDP port.", gt=0, le=65535)
    trigger_ratio: int = param(
        6,
        unit="-",
        description="Cameras are triggered on every n-th IMU sample (20.83 Hz at 125 Hz).",
        ge=1,
        le=1000,
    )
    client: SyncBoardClientSection = SyncBoardClientSection()


class SensorsFile(Section):
    imu: ImuSection = ImuSection()
    depth: DepthSection = DepthSection()
    camera: CameraSection = CameraSection()
    syncboard: SyncBoardSection = SyncBoardSection()
    gige: GigESection = GigESection()


class MissionFile(Section):
    name: str = param(
        "pipe_inspection", unit="-", description="Mission profile name.", min_length=1
    )
    kind: Literal["idle", "pipe_inspection", "exploration"] = param(
        "pipe_inspection", unit="enum", description="What the mission does once IDLE."
    )
    scenario: str = param(
        "pipe_field",
        unit="-",
        description="Simulator scenario (configs/scenarios/<name>.toml) when source = 'sim'.",
        min_length=1,
    )
    speed_m_s: float = param(
        0.5, unit="m/s", description="Desired path-following speed U.", gt=0.0, le=5.0
    )
    localisation: Literal["slam", "oracle"] = param(
        "oracle",
        unit="enum",
        description="Pose source: SLAM, or the simulator's named ground-truth oracle mode.",
    )
    autostart: bool = param(
        False, unit="-", description="Start the mission as soon as the daemon is IDLE."
    )
    exit_when_done: bool = param(
        False,
        unit="-",
        description="Stop the daemon once the mission is complete (for batch runs).",
    )
    perception: Literal["perfect", "detector"] = param(
        "perfect",
        unit="enum",
        description="Map input in simulation: the simulator's ground-truth cloud (the "
        "thesis's idealised 7 m sonar map), or the onboard perception.",
    )
    transit_altitude_m: float = param(
        4.0, unit="m", description="Altitude above the seabed between objects.", gt=0.5, le=50.0
    )
    pipe_mode: Literal["prior_map", "follow"] = param(
        "prior_map",
        unit="enum",
        description="Pipe inspection: route from the prior map, or follow the pipe from "
        "perception (section 16.1.1 without prior pipe knowledge).",
    )
    pipe_observer: Literal["truth_cloud", "truth_frame", "detector"] = param(
        "truth_cloud",
        unit="enum",
        description="Source of pipe observations in follow mode (the truth ones are named "
        "perfect-perception modes; 'detector' uses perception/detections).",
    )
    follow_step_m: float = param(
        4.0, unit="m", description="Goal distance ahead along the fitted pipe axis.",
        gt=0.0, le=20.0,
    )
    follow_standoff_m: float = param(
        2.5, unit="m", description="Goal height above the pipe axis.", gt=0.5, le=20.0
    )
    follow_fit_window_m: float = param(
        8.0, unit="m", description="Length of the axis-fit window at the head of the pipe seen.",
        gt=1.0, le=50.0,
    )
    follow_max_turn_deg: float = param(
        25.0, unit="deg", description="Largest direction change between two follow goals.",
        gt=0.0, le=180.0,
    )
    follow_bridge_m: float = param(
        5.0, unit="m", description="Distance searched ahead along the axis past the last pipe "
        "seen (covered sections).", gt=0.0, le=50.0,
    )
    search_length_m: float = param(
        8.0, unit="m", description="First lost-pipe search geofence: length along the "
        "expected direction (figure 16.2).", gt=0.0, le=200.0,
    )
    search_width_m: float = param(
        4.0, unit="m", description="First lost-pipe search geofence: width across it.",
        gt=0.0, le=200.0,
    )
    search_expansions: int = param(
        3, unit="-", description="Geofence expansions before returning to the dock with an "
        "alert (figure 16.3).", ge=0, le=10,
    )
    search_expansion_factor: float = param(
        1.6, unit="-", description="Growth of the search geofence per expansion.", ge=1.0, le=4.0
    )
    search_lane_spacing_m: float = param(
        3.0, unit="m", description="Lawnmower lane spacing inside a search geofence.",
        gt=0.0, le=50.0,
    )
    report_dir: str = param(
        "reports",
        unit="path",
        description="Where a mission run writes its PNG/HTML report when recording is off "
        "(with recording on: next to the recording); empty = no report.",
    )
    exploration_time_limit_s: float = param(
        900.0,
        unit="s",
        description="Exploration missions: return home when the field is not explored by then.",
        gt=0.0,
        le=86400.0,
    )
    pipe_altitude_m: float = param(
        2.0,
        unit="m",
        description="Stand-off above the seabed while following the pipe.",
        gt=0.5,
        le=20.0,
    )


FILE_KINDS: dict[str, type[Section]] = {
    "daemon": DaemonFile,
    "vehicle": VehicleFile,
    "sensors": SensorsFile,
    "mission": MissionFile,
}

"""Configuration of the operations layer: Zenoh link, telemetry, commands, recording, systemd.

One ``IoSection`` with five sub-sections; the daemon file carries it as ``[io]`` (tables
``[io.zenoh]``, ``[io.telemetry]``, ``[io.commands]``, ``[io.recording]``, ``[io.systemd]``).
Every key is declared with ``param`` so ``usm-autonomy config show`` documents it.
"""

from __future__ import annotations

from typing import Literal

from pydantic import field_validator

from usm_autonomy.config.params import Section, param

__all__ = [
    "ZenohSection",
    "TelemetrySection",
    "CommandsSection",
    "RecordingSection",
    "SystemdSection",
    "IoSection",
    "DEFAULT_TELEMETRY_RATES_HZ",
]

#: Per-topic telemetry rate limits [Hz]; a topic missing here is not sent; 0 = every message.
DEFAULT_TELEMETRY_RATES_HZ: dict[str, float] = {
    "slam/odometry": 50.0,
    "slam/state": 0.0,
    "slam/map_points": 0.2,
    "sensors/imu": 25.0,
    "sensors/depth": 10.0,
    "sensors/stereo": 1.0,
    "perception/detections": 5.0,
    "planning/path": 1.0,
    "planning/goal": 0.0,
    "mission/state": 0.0,
    "mission/events": 0.0,
    "daemon/health": 0.0,
    "daemon/loop_lag": 1.0,
}


class ZenohSection(Section):
    enabled: bool = param(
        False, unit="-", description="Open a Zenoh session for telemetry, queries and commands."
    )
    config_file: str = param(
        "",
        unit="path",
        description="Zenoh JSON5 config (auth, ACL, TLS); relative to the daemon file; '' = "
        "built-in loopback peer config.",
    )
    mode: Literal["peer", "client", "router"] = param(
        "peer", unit="enum", description="Zenoh session mode."
    )
    listen: list[str] = param(
        [],
        unit="-",
        description="Endpoints to listen on; overrides the config file when not empty (empty "
        "and no config file: tcp/127.0.0.1:7447).",
    )
    connect: list[str] = param(
        [], unit="-", description="Endpoints to connect to (overrides the config file if set)."
    )
    multicast_scouting: bool = param(
        False,
        unit="-",
        description="Multicast and gossip scouting; off so the vehicle links only to named "
        "endpoints.",
    )
    key_prefix: str = param(
        "usm/@v1",
        unit="-",
        description="Versioned root of the key space; keys are <key_prefix>/<vehicle>/...",
        min_length=1,
    )
    ros2_mirror_prefix: str = param(
        "",
        unit="-",
        description="If set, CDR telemetry is also put on <prefix>/<topic> (ROS-valid names "
        "for zenoh-bridge-ros2dds); '' = off.",
    )

    @field_validator("key_prefix", "ros2_mirror_prefix")
    @classmethod
    def _key_chunks(cls, v: str) -> str:
        if v and (v.startswith("/") or v.endswith("/") or "//" in v or any(c in v for c in "*$?#")):
            raise ValueError(f"not a plain Zenoh key prefix: {v!r}")
        return v


class TelemetrySection(Section):
    rates_hz: dict[str, float] = param(
        dict(DEFAULT_TELEMETRY_RATES_HZ),
        unit="Hz",
        description="Rate limit per bus topic; topics not listed are not sent; 0 = no limit.",
    )
    image_format: Literal["jpeg", "raw"] = param(
        "jpeg",
        unit="enum",
        description="Stereo telemetry as sensor_msgs/CompressedImage (jpeg) or Image (raw).",
    )
    jpeg_quality: int = param(
        70, unit="-", description="JPEG quality of image telemetry.", ge=10, le=100
    )
    state_period_s: float = param(
        1.0,
        unit="s",
        description="Period of the daemon status summary (JSON on <root>/tm/daemon/status).",
        gt=0.0,
        le=60.0,
    )

    @field_validator("rates_hz")
    @classmethod
    def _non_negative(cls, v: dict[str, float]) -> dict[str, float]:
        bad = {k: r for k, r in v.items() if not (r >= 0.0)}
        if bad:
            raise ValueError(f"rates must be >= 0 Hz, got {bad}")
        return v


class CommandsSection(Section):
    enabled: bool = param(
        True, unit="-", description="Serve the command queryable (needs zenoh.enabled)."
    )
    rate_hz: float = param(
        5.0, unit="Hz", description="Sustained command rate admitted (token bucket).", gt=0.0
    )
    burst: int = param(
        10, unit="-", description="Commands admitted in a burst above the rate.", ge=1, le=1000
    )
    max_bytes: int = param(
        4096, unit="B", description="Largest command payload accepted.", ge=64, le=1_048_576
    )
    max_pending: int = param(
        32,
        unit="-",
        description="Commands waiting for the event loop before new ones are refused.",
        ge=1,
        le=10_000,
    )


class RecordingSection(Section):
    enabled: bool = param(False, unit="-", description="Record bus topics to MCAP files.")
    directory: str = param(
        "recordings",
        unit="path",
        description="Directory of the recording files (relative paths: to the working dir).",
        min_length=1,
    )
    topics: list[str] = param(
        ["*"],
        unit="-",
        description="Bus topics to record as fnmatch patterns ('*' = every topic).",
        min_length=1,
    )
    exclude: list[str] = param(
        ["sim/truth/frame"],
        unit="-",
        description="Topics not recorded although they match 'topics' (the simulator's "
        "per-pixel truth is tens of MB/s).",
    )
    chunk_s: float = param(
        1.0,
        unit="s",
        description="A chunk is closed (compressed, written, flushed) after this much time; "
        "a crash loses at most one chunk.",
        gt=0.0,
        le=60.0,
    )
    chunk_max_mb: float = param(
        32.0, unit="MB", description="A chunk is also closed at this size.", gt=0.0, le=1024.0
    )
    compression: Literal["zstd", "none"] = param(
        "zstd", unit="enum", description="Chunk compression."
    )
    compression_level: int = param(
        1, unit="-", description="zstd level (1 = fastest useful).", ge=-7, le=19
    )
    min_compression_ratio: float = param(
        1.05,
        unit="-",
        description="Chunks compressing worse than this are stored raw (noisy images), and "
        "compression is re-tried every 10 chunks.",
        ge=1.0,
        le=10.0,
    )
    rotate_mb: float = param(
        1024.0, unit="MB", description="Start a new file after this size.", gt=0.0
    )
    rotate_s: float = param(
        600.0, unit="s", description="Start a new file after this duration.", gt=0.0
    )
    fsync_on_state_change: bool = param(
        True,
        unit="-",
        description="Close the chunk and fsync the file on every mission-state change.",
    )
    min_free_mb: float = param(
        64.0,
        unit="MB",
        description="Stop recording (health FAILED, daemon keeps running) below this much "
        "free space.",
        ge=0.0,
    )
    queue_max_mb: float = param(
        256.0,
        unit="MB",
        description="Bytes waiting for the writer thread before messages are dropped.",
        gt=0.0,
    )


class SystemdSection(Section):
    notify: bool = param(
        True, unit="-", description="Talk sd_notify when $NOTIFY_SOCKET is set (Type=notify)."
    )
    control_timeout_s: float = param(
        0.5,
        unit="s",
        description="In DP and MOVE the watchdog is pinged only while the newest control "
        "command is younger than this.",
        gt=0.0,
        le=60.0,
    )
    max_loop_lag_ms: float = param(
        100.0,
        unit="ms",
        description="The watchdog is pinged only while event-loop lag p99 is below this.",
        gt=0.0,
    )


class IoSection(Section):
    zenoh: ZenohSection = ZenohSection()
    telemetry: TelemetrySection = TelemetrySection()
    commands: CommandsSection = CommandsSection()
    recording: RecordingSection = RecordingSection()
    systemd: SystemdSection = SystemdSection()

"""Configuration keys of the sync-board host side beyond ``SyncBoardSection`` (proposed
``[syncboard.client]`` section of the sensors file).

``SyncBoardSection`` (host, port, trigger_ratio) names the board; this section holds what only
the UDP client and its node need: the local socket, the time-sync schedule (thesis section
5.1.1: NTP-style exchanges, offset and drift fitted with outlier rejection), the silence
timeout (issue 4: degraded within 100 ms) and the IMU timestamp correction.
"""

from __future__ import annotations

from usm_autonomy.config.params import Section, param

__all__ = ["SyncBoardClientSection"]


class SyncBoardClientSection(Section):
    local_host: str = param(
        "0.0.0.0",
        unit="-",
        description="Host address the client's UDP socket binds to (0.0.0.0: any).",
        min_length=1,
    )
    local_port: int = param(
        5701,
        unit="-",
        description="Host UDP port the board sends to (0: any free port, for tests).",
        ge=0,
        le=65535,
    )
    sync_rate_hz: float = param(
        50.0,
        unit="Hz",
        description="Time-sync request rate once the clock model is valid.",
        gt=0.0,
        le=1000.0,
    )
    sync_burst: int = param(
        128,
        unit="-",
        description="Requests sent at sync_burst_rate_hz after start-up and every reboot.",
        ge=0,
        le=1000,
    )
    sync_burst_rate_hz: float = param(
        250.0,
        unit="Hz",
        description="Time-sync request rate of the start-up burst.",
        gt=0.0,
        le=2000.0,
    )
    sync_window: int = param(
        1024,
        unit="-",
        description="Exchanges kept by the clock-sync estimator (20 s at 50 Hz).",
        ge=8,
        le=4096,
    )
    sync_segment: int = param(
        64,
        unit="-",
        description=(
            "Exchanges per segment of the drift fit (each segment's tightest bounds give one "
            "point of the offset line)."
        ),
        ge=2,
        le=4096,
    )
    min_sync_exchanges: int = param(
        64,
        unit="-",
        description="Exchanges needed before the clock model counts as valid.",
        ge=1,
        le=4096,
    )
    sync_request_timeout_s: float = param(
        1.0,
        unit="s",
        description="A time-sync request without a reply after this long is forgotten.",
        gt=0.0,
        le=60.0,
    )
    silence_timeout_s: float = param(
        0.09,  # detection lands at timeout + one loop wake-up: 90 ms keeps it within 100 ms
        unit="s",
        description="No valid frame for this long: health DEGRADED and syncboard_lost.",
        gt=0.0,
        le=60.0,
    )
    command_timeout_s: float = param(
        0.2,
        unit="s",
        description="Wait for a command's ACK before sending it again.",
        gt=0.0,
        le=10.0,
    )
    command_retries: int = param(
        3,
        unit="-",
        description="Resends of an unacknowledged command before it fails.",
        ge=0,
        le=100,
    )
    status_period_s: float = param(
        1.0,
        unit="s",
        description="Period of drivers/syncboard_status publications.",
        gt=0.0,
        le=60.0,
    )
    reboot_grace_s: float = param(
        0.5,
        unit="s",
        description="After a reboot, frames of the previous boot still in flight are dropped.",
        gt=0.0,
        le=10.0,
    )
    imu_delay_s: float = param(
        0.0,
        unit="s",
        description=(
            "Subtracted from the TOV time to get the sample time (STIM300 group delay + "
            "0.5 ms, reference sec. 3.2; 0: stamp at the sync pulse)."
        ),
        ge=0.0,
        le=0.1,
    )
    publish_imu: bool = param(
        True,
        unit="-",
        description="Publish the forwarded STIM300 samples on sensors/imu and sensors/depth.",
    )

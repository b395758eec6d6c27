"""Configuration keys of the GigE stereo camera node (proposed ``[camera.gige]`` section).

Image size and exposure come from the sensors file's ``[camera]`` section (``width_px``,
``height_px``, ``shutter_s``); this section holds what only the GigE transport and the stereo
node need: addresses, trigger mode, packet size, fault-handling times.
"""

from __future__ import annotations

from typing import Literal

from usm_autonomy.config.params import Section, param

__all__ = ["GigESection"]


class GigESection(Section):
    left_ip: str = param(
        "192.168.10.11", unit="-", description="IPv4 address of the left camera.", min_length=7
    )
    right_ip: str = param(
        "192.168.10.12", unit="-", description="IPv4 address of the right camera.", min_length=7
    )
    local_ip: str = param(
        "0.0.0.0",
        unit="-",
        description="Host address to bind the control and stream sockets to (0.0.0.0: any).",
        min_length=7,
    )
    pixel_format: Literal["Mono8", "BayerRG8", "BayerGB8", "BayerGR8", "BayerBG8"] = param(
        "Mono8", unit="enum", description="Camera pixel format (8-bit formats only)."
    )
    trigger_source: Literal["Line0", "Software", "Off"] = param(
        "Line0",
        unit="enum",
        description=(
            "Line0: hardware trigger from the sync board (section 5.1.1); Software: the node "
            "triggers both cameras at trigger_rate_hz; Off: free running."
        ),
    )
    trigger_rate_hz: float = param(
        20.83,
        unit="Hz",
        description="Trigger rate (125 Hz IMU / 6); the software-trigger and free-run rate.",
        gt=0.0,
        le=200.0,
    )
    packet_size_bytes: int = param(
        1400,
        unit="B",
        description="GVSP packet size incl. IP/UDP headers; at most the link MTU (9000: jumbo).",
        ge=576,
        le=9000,
    )
    rcvbuf_bytes: int = param(
        8 << 20,
        unit="B",
        description="Stream socket receive buffer (must hold a frame burst; see rmem_max).",
        ge=1 << 16,
    )
    loss_timeout_s: float = param(
        0.09,  # the event lands one loop wake-up after the timeout: 90 ms keeps it <= 100 ms
        unit="s",
        description="A camera silent for longer is lost: health DEGRADED, event camera_lost.",
        gt=0.0,
        le=10.0,
    )
    first_frame_timeout_s: float = param(
        2.0,
        unit="s",
        description="Wait for the first frame after a (re)start before declaring loss.",
        gt=0.0,
        le=60.0,
    )
    max_latency_s: float = param(
        0.04,
        unit="s",
        description="Longest trigger-to-frame-arrival time (must stay below one trigger period).",
        gt=0.0,
        le=1.0,
    )
    pair_wait_s: float = param(
        0.03,
        unit="s",
        description=(
            "Longest wait for a frame's stereo partner before publishing it alone "
            "(free running: at least one frame period)."
        ),
        gt=0.0,
        le=1.0,
    )
    resume_wait_s: float = param(
        0.5,
        unit="s",
        description=(
            "After a silence, wait this long for frames to resume on the same session before "
            "reconnecting (a stalled, not a lost, camera); 0: reconnect at once."
        ),
        ge=0.0,
        le=10.0,
    )
    reconnect_backoff_s: float = param(
        0.1, unit="s", description="First reconnect delay; doubles per failed try.", gt=0.0
    )
    reconnect_backoff_max_s: float = param(
        2.0, unit="s", description="Longest delay between reconnect tries.", gt=0.0
    )
    start_timeout_s: float = param(
        3.0, unit="s", description="Longest time one camera (re)start may take.", gt=0.0
    )
    gvcp_timeout_s: float = param(
        0.2, unit="s", description="GVCP acknowledge time-out per try.", gt=0.0, le=5.0
    )
    gvcp_retries: int = param(2, unit="-", description="GVCP retries after a time-out.", ge=0)
    deliver_incomplete: bool = param(
        False,
        unit="-",
        description="Publish frames with missing packets (else drop them and count).",
    )
    offset_matches: int = param(
        10,
        unit="-",
        description="Trigger/image matches whose median is the camera offset (section 5.1.1).",
        ge=1,
    )
    offset_window_s: float = param(
        1.0,
        unit="s",
        description="Trigger message and image arriving this close belong together (5.1.1).",
        gt=0.0,
    )
    check_period_s: float = param(
        0.01, unit="s", description="Watchdog and pairing-expiry tick.", gt=0.0, le=0.1
    )

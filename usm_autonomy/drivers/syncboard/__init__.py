"""Host side of the Teensy sync board (thesis section 5.1.1): pure, no sockets.

- ``protocol``: encode/decode of every wire message (docs/syncboard-protocol.md) and a
  resynchronising decoder for byte streams of frames;
- ``clock_sync``: board -> host clock offset and drift from NTP-style exchanges;
- ``link_monitor``: sequence loss/reorder/duplication and board-reboot detection;
- ``camera_offset``: camera-clock offset from trigger times (median of 10 matches).

The firmware and its UDP emulator live in ``firmware/syncboard``.
"""

from __future__ import annotations

from usm_autonomy.drivers.syncboard.camera_offset import (
    CameraOffsetError,
    CameraOffsetEstimate,
    estimate_camera_offset,
    match_by_arrival,
)
from usm_autonomy.drivers.syncboard.clock_sync import (
    ClockModel,
    ClockSyncError,
    ClockSyncEstimator,
    SyncExchange,
    fit_clock_model,
)
from usm_autonomy.drivers.syncboard.link_monitor import (
    LinkMonitorError,
    RebootDetector,
    SeqEvent,
    SequenceCounters,
    SequenceTracker,
)
from usm_autonomy.drivers.syncboard.protocol import (
    Frame,
    FrameStreamDecoder,
    ProtocolError,
    StreamCounters,
    decode,
    encode,
)

__all__ = [
    "CameraOffsetError",
    "CameraOffsetEstimate",
    "estimate_camera_offset",
    "match_by_arrival",
    "ClockModel",
    "ClockSyncError",
    "ClockSyncEstimator",
    "SyncExchange",
    "fit_clock_model",
    "FrameStreamDecoder",
    "StreamCounters",
    "LinkMonitorError",
    "RebootDetector",
    "SeqEvent",
    "SequenceCounters",
    "SequenceTracker",
    "Frame",
    "ProtocolError",
    "decode",
    "encode",
]

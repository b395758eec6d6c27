"""GigE Vision cameras (thesis sections 4.4.2 and 5.1.1): a pure-Python GVCP/GVSP client.

- ``gvcp_codec``/``gvcp``: control protocol (discovery, registers, memory, privilege), asyncio;
- ``genicam``/``genicam_formula``: feature access by name from the camera's GenICam XML;
- ``gvsp``/``stream``: stream packets to frames, in a receiver thread per camera;
- ``camera``: ``GigECamera`` and the ``CameraSource`` protocol a simulated camera can satisfy;
- ``frame_sequence``, ``stereo_pairing``, ``link_watch``: pure cores (block ids and trigger
  numbers, pairing, loss and back-off); the camera-offset routine of section 5.1.1 is
  ``usm_autonomy.drivers.syncboard.camera_offset``, shared with the sync-board host side;
- ``node``: ``StereoCameraNode`` publishing ``StereoFrame`` on ``sensors/stereo``.
"""

from __future__ import annotations

from usm_autonomy.drivers.gige.camera import (
    CameraConfigError,
    CameraFrame,
    CameraLost,
    CameraSettings,
    CameraSource,
    GigECamera,
)
from usm_autonomy.drivers.gige.config import GigESection
from usm_autonomy.drivers.gige.frame_sequence import (
    BlockIdTracker,
    SequenceAssigner,
    TriggerGrid,
    TriggerLog,
)
from usm_autonomy.drivers.gige.gvcp import GvcpClient, discover
from usm_autonomy.drivers.gige.gvcp_codec import DeviceInfo, GigEError
from usm_autonomy.drivers.gige.node import StereoCameraNode, make_stereo_camera_node
from usm_autonomy.drivers.gige.stereo_pairing import PairResult, StereoPairer

__all__ = [
    "BlockIdTracker",
    "CameraConfigError",
    "CameraFrame",
    "CameraLost",
    "CameraSettings",
    "CameraSource",
    "DeviceInfo",
    "GigECamera",
    "GigEError",
    "GigESection",
    "GvcpClient",
    "PairResult",
    "SequenceAssigner",
    "StereoCameraNode",
    "StereoPairer",
    "TriggerGrid",
    "TriggerLog",
    "discover",
    "make_stereo_camera_node",
]

"""Bus topics of the sync-board node and their messages (thesis section 5.1.1, fig. 5.4).

- ``drivers/camera_trigger``: every camera trigger the board reports, on the host clock, for
  the stereo pairing by trigger sequence and the camera-offset routine;
- ``drivers/syncboard_status``: clock-sync model and link counters for the monitor.

IMU samples go on the catalogue's ``sensors/imu`` (``core.topics.IMU``), depth from the STIM300
AUX input on ``sensors/depth``, and events (leak, board lost, reboot) on ``mission/events``.
"""

from __future__ import annotations

from dataclasses import dataclass

from usm_autonomy.core.bus import Fifo, Latest, Topic

__all__ = [
    "CameraTrigger",
    "SyncBoardStatus",
    "CAMERA_TRIGGER",
    "SYNCBOARD_STATUS",
]


@dataclass(frozen=True, slots=True)
class CameraTrigger:
    """One trigger edge that exposed both cameras.

    ``t_ns``: the edge on the host clock (board time through the clock model); when the clock
    was not yet synchronised (``synced`` False) it is the host arrival time instead, and only
    ``seq`` is reliable. ``seq`` is the board's trigger sequence (0, 1, ... since its boot, a
    gap is a lost report, not a missed trigger); ``source`` is "imu" (every n-th IMU sample)
    or "offset_calibration" (the start-up routine of section 5.1.1).
    """

    t_ns: int
    seq: int
    pulse_count: int = 0
    source: str = "imu"
    trigger_ratio: int = 0
    t_board_us: int = 0
    t_arrival_ns: int = 0
    boot_id: int = 0
    synced: bool = True


@dataclass(frozen=True, slots=True)
class SyncBoardStatus:
    """Clock model and link health of the sync board, published about once a second.

    Clock: ``offset_ns`` is host minus board time at ``t_ns`` (what the model adds to
    1000 x board_us), ``drift_ppm`` the board clock's rate error (positive: board fast),
    ``rtt_*`` the network round trips of the time-sync exchanges, ``sync_residual_rms_ns`` the
    spread of the exchange offsets about the model. Link: sequence counters of the board's
    frames since the node started (``SequenceTracker``), datagrams that were not valid frames,
    reboots, silence. Board: the latest STATUS counters.
    """

    t_ns: int
    synced: bool
    boot_id: int
    link_up: bool
    offset_ns: int = 0
    drift_ppm: float = 0.0
    drift_fitted: bool = False
    rtt_last_ns: int = 0
    rtt_min_ns: int = 0
    sync_residual_rms_ns: float = 0.0
    sync_exchanges: int = 0  # exchanges in the estimator window
    sync_requests: int = 0
    sync_replies: int = 0
    sync_rejected: int = 0  # replies not matching a request, or with inconsistent times
    frames: int = 0
    lost: int = 0
    late: int = 0
    duplicates: int = 0
    stale: int = 0
    corrupted: int = 0  # datagrams that were not a valid frame (counted and skipped)
    stale_after_reboot: int = 0  # frames of the previous boot that arrived after a reboot
    reboots: int = 0
    silences: int = 0
    silence_ns: int = 0  # time since the last frame
    imu_published: int = 0
    imu_unsynced: int = 0  # IMU datagrams dropped because the clock was not yet synchronised
    imu_undecodable: int = 0  # raw bytes the STIM300 codec found no datagram in
    triggers: int = 0
    trigger_ratio: int = 0
    leak_mask: int = 0
    board_events_dropped: int = 0
    board_datagrams_flagged: int = 0
    board_host_frames_rejected: int = 0
    board_imu_alive: bool = False
    board_calibrating: bool = False


CAMERA_TRIGGER: Topic[CameraTrigger] = Topic("drivers/camera_trigger", CameraTrigger, Fifo(256))
SYNCBOARD_STATUS: Topic[SyncBoardStatus] = Topic(
    "drivers/syncboard_status", SyncBoardStatus, Latest()
)

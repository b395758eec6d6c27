"""The versioned Zenoh key space of a vehicle, and how telemetry is encoded on it.

All keys live under ``<prefix>/<vehicle>`` with the default prefix ``usm/@v1``. ``@v1`` is a
verbatim chunk: wildcards do not match it (``usm/*/...`` never sees it), so a future ``@v2``
can run beside it without either side receiving the other's payloads.

=================================  ============================================================
key                                what
=================================  ============================================================
``<root>/tm/<bus topic>``          telemetry, one key per bus topic (``tm/slam/odometry``,
                                   ``tm/sensors/stereo/left``, ``tm/mission/state`` ...):
                                   ROS 2 CDR for standard types, JSON for the rest
``<root>/tm/daemon/status``        JSON status summary, every ``telemetry.state_period_s``
``<root>/alive/daemon``            liveliness token while the daemon runs
``<root>/alive/node/<name>``       liveliness token per subsystem while its health is not FAILED
``<root>/q/state``                 queryable: current state (JSON)
``<root>/q/config``                queryable: the active configuration (JSON, read-only)
``<root>/q/map``                   queryable: map snapshot (``sensor_msgs/PointCloud2``)
``<root>/cmd``                     queryable: operator commands (JSON request and reply)
=================================  ============================================================

Every telemetry sample carries the 33-byte attachment of rmw_zenoh: int64 sequence number,
int64 source time stamp [ns since the Unix epoch, host clock], a length byte (16) and a 16-byte
publisher id; the encoding is ``application/cdr`` or ``application/json`` with the ROS type (or
the bus message type) as schema.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass

__all__ = [
    "KeySpace",
    "KeySpaceError",
    "ATTACHMENT",
    "pack_attachment",
    "unpack_attachment",
    "DEFAULT_PREFIX",
]

DEFAULT_PREFIX = "usm/@v1"

ATTACHMENT = struct.Struct("<qqB16s")  # sequence, source time [ns], gid length, gid

_CHUNK = re.compile(r"^[A-Za-z0-9_@.\-]+$")


class KeySpaceError(ValueError):
    """A vehicle name, prefix or topic that does not form a valid key."""


def _check_chunks(what: str, value: str, allow_at: bool = False) -> str:
    if not value or value.startswith("/") or value.endswith("/") or "//" in value:
        raise KeySpaceError(f"{what} {value!r}: empty, or leading/trailing/double '/'")
    for chunk in value.split("/"):
        if not _CHUNK.match(chunk) or (chunk.startswith("@") and not allow_at):
            raise KeySpaceError(f"{what} {value!r}: chunk {chunk!r} is not a plain key chunk")
    return value


@dataclass(frozen=True, slots=True)
class KeySpace:
    """Keys of one vehicle; see the module docstring for the layout."""

    vehicle: str = "usm1"
    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        _check_chunks("key prefix", self.prefix, allow_at=True)
        _check_chunks("vehicle name", self.vehicle)
        if "/" in self.vehicle:
            raise KeySpaceError(f"vehicle name {self.vehicle!r} must be one key chunk")

    @property
    def root(self) -> str:
        return f"{self.prefix}/{self.vehicle}"

    def telemetry(self, topic: str) -> str:
        return f"{self.root}/tm/{_check_chunks('topic', topic)}"

    @property
    def telemetry_all(self) -> str:
        return f"{self.root}/tm/**"

    def topic_of(self, key: str) -> str:
        """Bus topic of a telemetry key (inverse of ``telemetry``)."""
        head = f"{self.root}/tm/"
        if not key.startswith(head):
            raise KeySpaceError(f"{key!r} is not a telemetry key of {self.root}")
        return key[len(head) :]

    @property
    def status(self) -> str:
        return self.telemetry("daemon/status")

    @property
    def alive_daemon(self) -> str:
        return f"{self.root}/alive/daemon"

    def alive_node(self, name: str) -> str:
        return f"{self.root}/alive/node/{_check_chunks('node name', name)}"

    @property
    def alive_all(self) -> str:
        return f"{self.root}/alive/**"

    @property
    def query_state(self) -> str:
        return f"{self.root}/q/state"

    @property
    def query_config(self) -> str:
        return f"{self.root}/q/config"

    @property
    def query_map(self) -> str:
        return f"{self.root}/q/map"

    @property
    def command(self) -> str:
        return f"{self.root}/cmd"

    def ros2_mirror(self, mirror_prefix: str, topic: str) -> str:
        """ROS-valid key for zenoh-bridge-ros2dds users (no ``@`` chunk)."""
        return f"{_check_chunks('mirror prefix', mirror_prefix)}/{_check_chunks('topic', topic)}"


def pack_attachment(seq: int, t_ns: int, gid: bytes) -> bytes:
    """The rmw_zenoh-style attachment (33 bytes)."""
    if len(gid) != 16:
        raise ValueError(f"publisher id must be 16 bytes, got {len(gid)}")
    return ATTACHMENT.pack(seq, t_ns, 16, gid)


def unpack_attachment(b: bytes) -> tuple[int, int, bytes]:
    """(sequence, source time [ns], publisher id) of an attachment."""
    if len(b) != ATTACHMENT.size:
        raise ValueError(f"attachment must be {ATTACHMENT.size} bytes, got {len(b)}")
    seq, t_ns, n, gid = ATTACHMENT.unpack(b)
    if n != 16:
        raise ValueError(f"bad publisher id length {n}")
    return seq, t_ns, gid

"""Recording layout: how one bus message becomes MCAP channels, and back.

Every bus topic has one or more *data* channels from which replay rebuilds the exact bus
message, and optionally *view* channels that only serve viewers (Foxglove/Lichtblick):

=====================  ==========================================  ==========================
bus message            data channels (replayed)                    view channels
=====================  ==========================================  ==========================
ImuSample              ``<topic>`` sensor_msgs/Imu (CDR; MCAP      -
                       sequence = counter) + ``<topic>/aux`` JSON
                       (temperature, status) written on change
StereoFrame            ``<topic>/left``, ``<topic>/right``          -
                       sensor_msgs/Image (CDR; sequence = seq)
Odometry               ``<topic>`` JSON (lossless)                  ``<topic>/ros`` Odometry,
                                                                   ``/tf`` TFMessage
Path                   ``<topic>`` JSON                             ``<topic>/ros`` nav Path
MapPoints              ``<topic>`` JSON                             ``<topic>/ros`` PointCloud2
anything else          ``<topic>`` JSON (state, health, events)     -
=====================  ==========================================  ==========================

Channel metadata names the bus topic, the message type (``module:QualName``), where the
``Topic`` object is defined (``module:ATTR``, so replay publishes on the very object the nodes
subscribe to), its queue policy and the channel's role. Log time is the vehicle clock when the
recorder received the message; publish time is the message's own ``t_ns``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from dataclasses import dataclass
from typing import Any

from usm_autonomy.core import messages as m
from usm_autonomy.core.bus import Fifo, Latest, Policy, Topic
from usm_autonomy.io import cdr
from usm_autonomy.io.jsoncodec import (
    JsonCodecError,
    decode_message,
    encode_message,
    json_schema,
    resolve_type,
    type_ref,
)

__all__ = [
    "ChannelDef",
    "Record",
    "LayoutError",
    "RecordingLayout",
    "LayoutDecoder",
    "find_topic_ref",
    "policy_str",
    "parse_policy",
    "FORMAT_VERSION",
    "METADATA_NAME",
]

#: Version of this layout; replay refuses files written by a newer one.
FORMAT_VERSION = 1
#: Name of the MCAP metadata record describing a recording.
METADATA_NAME = "usm_recording"

_U32 = 1 << 32


class LayoutError(ValueError):
    """A message the layout cannot encode, or a channel it cannot decode."""


@dataclass(frozen=True, slots=True)
class ChannelDef:
    """One MCAP channel with its schema."""

    name: str
    message_encoding: str  # "cdr" | "json"
    schema_name: str
    schema_encoding: str  # "ros2msg" | "jsonschema"
    schema_data: bytes
    metadata: tuple[tuple[str, str], ...]

    @property
    def meta(self) -> dict[str, str]:
        return dict(self.metadata)


@dataclass(frozen=True, slots=True)
class Record:
    """One message for a channel (``sequence`` is MCAP's per-message u32)."""

    channel: ChannelDef
    data: bytes | memoryview | tuple[bytes | memoryview, ...]  # a tuple: parts, concatenated
    publish_time_ns: int
    sequence: int = 0


def policy_str(p: Policy) -> str:
    return f"fifo:{p.maxlen}" if isinstance(p, Fifo) else "latest"


def parse_policy(s: str) -> Policy:
    if s == "latest":
        return Latest()
    if s.startswith("fifo:"):
        try:
            return Fifo(int(s[5:]))
        except ValueError:
            pass
    raise LayoutError(f"unknown queue policy {s!r}")


_TOPIC_REFS: dict[int, str] = {}


def find_topic_ref(topic: Topic[Any]) -> str:
    """``module:ATTR`` of the module-level variable holding ``topic`` ('' if none is found)."""
    ref = _TOPIC_REFS.get(id(topic))
    if ref is not None:
        return ref
    found = ""
    for mod_name, mod in list(sys.modules.items()):
        if not mod_name.startswith("usm_autonomy") or mod is None:
            continue
        for attr, val in list(vars(mod).items()):
            if val is topic:
                found = f"{mod_name}:{attr}"
                break
        if found:
            break
    _TOPIC_REFS[id(topic)] = found
    return found


def _ros_channel(name: str, ros_type: str, meta: dict[str, str]) -> ChannelDef:
    return ChannelDef(
        name=name,
        message_encoding="cdr",
        schema_name=ros_type,
        schema_encoding="ros2msg",
        schema_data=cdr.msgdef(ros_type).encode(),
        metadata=tuple(sorted(meta.items())),
    )


def _json_channel(name: str, cls: type, meta: dict[str, str]) -> ChannelDef:
    schema = json_schema(cls) if dataclasses.is_dataclass(cls) else {"type": "object"}
    return ChannelDef(
        name=name,
        message_encoding="json",
        schema_name=type_ref(cls),
        schema_encoding="jsonschema",
        schema_data=json.dumps(schema).encode(),
        metadata=tuple(sorted(meta.items())),
    )


@dataclass(frozen=True, slots=True)
class ImuAux:
    """The ImuSample fields that ``sensor_msgs/Imu`` cannot carry (``<topic>/aux``)."""

    temperature_c: float
    status: int
    counter_high: int = 0  # counter // 2**32 (MCAP's sequence holds the low 32 bits)


class _TopicLayout:
    """Encoder state of one bus topic."""

    def __init__(self, topic: Topic[Any]) -> None:
        self.topic = topic
        base = {
            "bus_topic": topic.name,
            "msg_type": type_ref(topic.msg_type),
            "topic_ref": find_topic_ref(topic),
            "policy": policy_str(topic.policy),
        }
        t = topic.msg_type
        n = topic.name
        self.kind = "json"
        self.channels: dict[str, ChannelDef] = {}
        if issubclass(t, m.ImuSample):
            self.kind = "imu"
            self.channels["data"] = _ros_channel(n, cdr.IMU_TYPE, {**base, "role": "imu"})
            self.channels["aux"] = _json_channel(f"{n}/aux", ImuAux, {**base, "role": "imu_aux"})
        elif issubclass(t, m.StereoFrame):
            self.kind = "stereo"
            self.channels["left"] = _ros_channel(
                f"{n}/left", cdr.IMAGE_TYPE, {**base, "role": "stereo_left"}
            )
            self.channels["right"] = _ros_channel(
                f"{n}/right", cdr.IMAGE_TYPE, {**base, "role": "stereo_right"}
            )
        else:
            self.channels["data"] = _json_channel(n, t, {**base, "role": "json"})
            view = {**base, "role": "view"}
            if issubclass(t, m.Odometry):
                self.kind = "odometry"
                self.channels["ros"] = _ros_channel(f"{n}/ros", cdr.ODOMETRY_TYPE, view)
                self.channels["tf"] = _ros_channel("/tf", cdr.TF_TYPE, view)
            elif issubclass(t, m.Path):
                self.kind = "path"
                self.channels["ros"] = _ros_channel(f"{n}/ros", cdr.PATH_TYPE, view)
            elif issubclass(t, m.MapPoints):
                self.kind = "map_points"
                self.channels["ros"] = _ros_channel(f"{n}/ros", cdr.POINTCLOUD2_TYPE, view)
        self._last_aux: ImuAux | None = None

    def _imu(self, s: m.ImuSample) -> list[Record]:
        out: list[Record] = []
        counter = int(s.counter)
        if counter < 0:
            raise LayoutError(f"{self.topic.name}: IMU counter must be >= 0, got {counter}")
        aux = ImuAux(float(s.temperature_c), int(s.status), counter // _U32)
        last = self._last_aux
        if last is None or not _same_aux(last, aux):
            self._last_aux = aux
            out.append(Record(self.channels["aux"], encode_message(aux), s.t_ns))
        out.append(
            Record(self.channels["data"], cdr.imu_to_cdr(s), s.t_ns, sequence=counter % _U32)
        )
        return out

    def _stereo(self, f: m.StereoFrame) -> list[Record]:
        seq = int(f.seq)
        if not 0 <= seq < _U32:
            raise LayoutError(f"{self.topic.name}: stereo seq must fit in 32 bits, got {seq}")
        out = [
            Record(
                self.channels["left"],
                cdr.image_cdr_parts(f.left, f.t_ns, "cam_left"),
                f.t_ns,
                seq,
            )
        ]
        if f.right is not None:
            out.append(
                Record(
                    self.channels["right"],
                    cdr.image_cdr_parts(f.right, f.t_ns, "cam_right"),
                    f.t_ns,
                    seq,
                )
            )
        return out

    def encode(self, msg: Any, views: bool) -> list[Record]:
        try:
            if self.kind == "imu":
                return self._imu(msg)
            if self.kind == "stereo":
                return self._stereo(msg)
            t_ns = int(getattr(msg, "t_ns", 0))
            out = [Record(self.channels["data"], encode_message(msg), t_ns)]
            if views:
                if self.kind == "odometry":
                    out.append(Record(self.channels["ros"], cdr.odometry_to_cdr(msg), t_ns))
                    out.append(Record(self.channels["tf"], cdr.odometry_tf_to_cdr(msg), t_ns))
                elif self.kind == "path":
                    out.append(Record(self.channels["ros"], cdr.path_to_cdr(msg), t_ns))
                elif self.kind == "map_points":
                    out.append(Record(self.channels["ros"], cdr.map_points_to_cdr(msg), t_ns))
            return out
        except (cdr.CdrError, JsonCodecError) as exc:
            raise LayoutError(f"{self.topic.name}: {exc}") from None


def _same_aux(a: ImuAux, b: ImuAux) -> bool:
    same_t = a.temperature_c == b.temperature_c or (
        math.isnan(a.temperature_c) and math.isnan(b.temperature_c)
    )
    return same_t and a.status == b.status and a.counter_high == b.counter_high


class RecordingLayout:
    """Encoder: bus messages to MCAP records (``views`` adds the viewer-only channels)."""

    def __init__(self, views: bool = True) -> None:
        self.views = views
        self._topics: dict[int, _TopicLayout] = {}

    def channels_for(self, topic: Topic[Any]) -> list[ChannelDef]:
        return list(self._layout(topic).channels.values())

    def _layout(self, topic: Topic[Any]) -> _TopicLayout:
        lay = self._topics.get(id(topic))
        if lay is None or lay.topic is not topic:
            lay = _TopicLayout(topic)
            self._topics[id(topic)] = lay
        return lay

    def encode(self, topic: Topic[Any], msg: Any) -> list[Record]:
        """Records for one message (raises LayoutError naming the topic on bad content)."""
        return self._layout(topic).encode(msg, self.views)

    def reset(self) -> None:
        """Forget change-only state (a new file must repeat the IMU aux record)."""
        for lay in self._topics.values():
            lay._last_aux = None


@dataclass(slots=True)
class _PendingLeft:
    bus_topic: str
    meta: dict[str, str]
    t_ns: int
    seq: int
    left: Any


class LayoutDecoder:
    """Decoder: MCAP records back to ``(channel metadata, bus message)`` in file order."""

    def __init__(self) -> None:
        self._aux: dict[str, ImuAux] = {}
        self._pending: _PendingLeft | None = None
        self._types: dict[str, type] = {}
        self.skipped_views = 0
        self.orphans = 0

    def _type(self, ref: str) -> type:
        t = self._types.get(ref)
        if t is None:
            t = resolve_type(ref)
            self._types[ref] = t
        return t

    def _flush_pending(self) -> list[tuple[dict[str, str], Any]]:
        p = self._pending
        if p is None:
            return []
        self._pending = None
        cls = self._type(p.meta["msg_type"])
        return [(p.meta, cls(t_ns=p.t_ns, seq=p.seq, left=p.left, right=None))]

    def feed(
        self, meta: dict[str, str], encoding: str, data: bytes, sequence: int
    ) -> list[tuple[dict[str, str], Any]]:
        """Messages completed by this record (none, one, or a held stereo frame and more)."""
        role = meta.get("role")
        if role is None or "bus_topic" not in meta or "msg_type" not in meta:
            raise LayoutError("channel has no usm layout metadata (not a usm-autonomy recording?)")
        p = self._pending
        if role == "stereo_right" and p is not None and p.bus_topic == meta["bus_topic"]:
            t_ns, _, right = cdr.cdr_to_image(data)
            if t_ns == p.t_ns and sequence == p.seq:
                self._pending = None
                cls = self._type(p.meta["msg_type"])
                return [(p.meta, cls(t_ns=p.t_ns, seq=p.seq, left=p.left, right=right))]
        out = self._flush_pending()
        topic = meta["bus_topic"]
        if role == "view":
            self.skipped_views += 1
        elif role == "imu_aux":
            self._aux[topic] = decode_message(ImuAux, json.loads(data))
        elif role == "imu":
            aux = self._aux.get(topic, ImuAux(float("nan"), 0, 0))
            counter = aux.counter_high * _U32 + sequence
            s = cdr.cdr_to_imu(data, counter, aux.temperature_c, aux.status)
            cls = self._type(meta["msg_type"])
            out.append((meta, s if cls is m.ImuSample else cls(**_fields(s))))
        elif role == "stereo_left":
            t_ns, _, left = cdr.cdr_to_image(data)
            self._pending = _PendingLeft(topic, meta, t_ns, sequence, left)
        elif role == "stereo_right":
            self.orphans += 1  # a right image whose left was not recorded
        elif role == "json":
            if encoding != "json":
                raise LayoutError(f"{topic}: role json with message encoding {encoding!r}")
            try:
                doc = json.loads(data)
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise LayoutError(f"{topic}: bad JSON: {exc}") from None
            out.append((meta, decode_message(self._type(meta["msg_type"]), doc)))
        else:
            raise LayoutError(f"{topic}: unknown channel role {role!r}")
        return out

    def finish(self) -> list[tuple[dict[str, str], Any]]:
        """Messages still held at the end of the input."""
        return self._flush_pending()


def _fields(obj: Any) -> dict[str, Any]:
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}

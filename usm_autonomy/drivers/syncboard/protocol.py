"""Sync-board wire protocol, version 1: pure encode/decode of every message (no I/O).

The Teensy sync board (thesis section 5.1.1, fig. 5.4) timestamps each STIM300 datagram at its
sync pulse, triggers the cameras every n-th IMU sample and keeps its clock synchronised with the
host; this module is the host half of the byte format the firmware core speaks
(``firmware/syncboard/core/protocol.hpp``; specification in ``docs/syncboard-protocol.md``).

Frame, all integers little-endian, one frame per UDP datagram::

    magic "SB" | version u8 | type u8 | length u16 | sequence u32 | payload | crc32 u32

The CRC is CRC-32/ISO-HDLC (``zlib.crc32``) over magic..payload. ``decode`` raises a
:class:`ProtocolError` subclass naming the problem; ``encode`` raises :class:`FieldRangeError`
for a value that does not fit its wire field.

A byte stream (a log file, a serial bridge) needs the frames found again after garbage:
:class:`FrameStreamDecoder` treats every magic ``SB`` as a candidate; a candidate whose declared
length is impossible or whose CRC fails costs exactly one byte, so a valid frame after garbage or
after a truncated frame is never lost. CRC-valid frames it cannot use (another version, unknown
type, short payload) are skipped whole and counted. Its byte counters always add up::

    bytes_in == bytes_in_frames + bytes_in_skipped_frames + bytes_discarded + pending
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import ClassVar, TypeAlias

__all__ = [
    "MAGIC",
    "VERSION",
    "HEADER_SIZE",
    "CRC_SIZE",
    "FRAME_OVERHEAD",
    "MAX_PAYLOAD",
    "MsgType",
    "AckResult",
    "TriggerSource",
    "ResetCause",
    "ImuFlags",
    "StateFlags",
    "ProtocolError",
    "ShortFrameError",
    "BadMagicError",
    "LengthError",
    "CrcError",
    "VersionError",
    "UnknownTypeError",
    "PayloadError",
    "FieldRangeError",
    "TimeSyncRequest",
    "SetTriggerRatio",
    "SetLight",
    "StartOffsetCalibration",
    "StopOffsetCalibration",
    "GetStatus",
    "Boot",
    "ImuDatagram",
    "Trigger",
    "TimeSyncReply",
    "LeakAlarm",
    "Status",
    "Ack",
    "Message",
    "HostCommand",
    "BoardMessage",
    "Frame",
    "encode",
    "decode",
    "decode_payload",
    "frame_length",
    "MESSAGE_CLASSES",
    "StreamCounters",
    "FrameStreamDecoder",
]

MAGIC = b"SB"
VERSION = 1
HEADER_SIZE = 10
CRC_SIZE = 4
FRAME_OVERHEAD = HEADER_SIZE + CRC_SIZE
MAX_PAYLOAD = 512

_HEADER = struct.Struct("<2sBBHI")
_CRC = struct.Struct("<I")


class MsgType(IntEnum):
    """Message type byte: 0x01-0x3F host -> board, 0x80-0xBF board -> host."""

    TIME_SYNC_REQUEST = 0x01
    SET_TRIGGER_RATIO = 0x02
    SET_LIGHT = 0x03
    START_OFFSET_CALIBRATION = 0x04
    STOP_OFFSET_CALIBRATION = 0x05
    GET_STATUS = 0x06
    BOOT = 0x80
    IMU_DATAGRAM = 0x81
    TRIGGER = 0x82
    TIME_SYNC_REPLY = 0x83
    LEAK_ALARM = 0x84
    STATUS = 0x85
    ACK = 0x86


class AckResult(IntEnum):
    OK = 0
    BAD_VALUE = 1
    BAD_LENGTH = 2
    UNKNOWN_TYPE = 3
    BAD_VERSION = 4


class TriggerSource(IntEnum):
    IMU = 0  # every n-th TOV pulse
    OFFSET_CALIBRATION = 1  # the start-up camera-offset routine, section 5.1.1


class ResetCause(IntEnum):
    UNKNOWN = 0
    POWER_ON = 1
    RESET_PIN = 2
    WATCHDOG = 3
    SOFTWARE = 4
    LOCKUP = 5
    EMULATOR = 6


class ImuFlags(IntFlag):
    TRIGGERED = 1 << 0  # cameras triggered on this pulse
    RISE_MISSING = 1 << 1  # closed by timeout or by the next pulse: no TOV rising edge
    OVERFLOW = 1 << 2  # more bytes than the board buffer; raw is truncated
    EMPTY = 1 << 3  # no byte arrived during the pulse
    STIM_VALID = 1 << 4  # raw is one STIM300 datagram whose CRC the board checked
    EVENTS_LOST = 1 << 5  # the board's edge queue overflowed since the previous datagram


class StateFlags(IntFlag):
    CALIBRATING = 1 << 0
    IMU_ALIVE = 1 << 1
    LEAK = 1 << 2
    TRIGGER_ENABLED = 1 << 3


class ProtocolError(ValueError):
    """A frame or field that is not valid sync-board protocol."""


class ShortFrameError(ProtocolError):
    """Fewer bytes than the header or its declared length needs."""


class BadMagicError(ProtocolError):
    """The frame does not start with the magic ``SB``."""


class LengthError(ProtocolError):
    """Declared length above MAX_PAYLOAD, or bytes after the end of the frame."""


class CrcError(ProtocolError):
    """The CRC-32 does not match the frame."""


class VersionError(ProtocolError):
    """A protocol version this decoder does not speak."""


class UnknownTypeError(ProtocolError):
    """A message type byte this decoder does not know."""


class PayloadError(ProtocolError):
    """A payload shorter than its message type needs."""


class FieldRangeError(ProtocolError):
    """A field value that does not fit its wire type (raised by encode)."""


def _pack(st: struct.Struct, name: str, *values: int) -> bytes:
    try:
        return st.pack(*values)
    except struct.error as exc:
        raise FieldRangeError(f"{name}: a field does not fit its wire type ({exc})") from None


def _need(payload: bytes, st: struct.Struct, name: str) -> tuple[int, ...]:
    if len(payload) < st.size:
        raise PayloadError(f"{name} payload is {len(payload)} bytes, needs {st.size}")
    return st.unpack_from(payload)


# --- host -> board ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TimeSyncRequest:
    """NTP-style request: the host's send time t1 (host clock, ns), echoed in the reply."""

    TYPE: ClassVar[MsgType] = MsgType.TIME_SYNC_REQUEST
    _ST: ClassVar[struct.Struct] = struct.Struct("<Iq")
    request_id: int
    t1_host_ns: int

    def pack_payload(self) -> bytes:
        return _pack(self._ST, "TimeSyncRequest", self.request_id, self.t1_host_ns)

    @classmethod
    def unpack_payload(cls, p: bytes) -> TimeSyncRequest:
        return cls(*_need(p, cls._ST, "TimeSyncRequest"))


@dataclass(frozen=True, slots=True)
class SetTriggerRatio:
    """Trigger both cameras on every ``ratio``-th TOV pulse (0 = off; the board accepts <= 1000)."""

    TYPE: ClassVar[MsgType] = MsgType.SET_TRIGGER_RATIO
    _ST: ClassVar[struct.Struct] = struct.Struct("<H")
    ratio: int

    def pack_payload(self) -> bytes:
        return _pack(self._ST, "SetTriggerRatio", self.ratio)

    @classmethod
    def unpack_payload(cls, p: bytes) -> SetTriggerRatio:
        return cls(*_need(p, cls._ST, "SetTriggerRatio"))


@dataclass(frozen=True, slots=True)
class SetLight:
    """Light channel 0..1 to ``level_permille`` (0..1000) of full brightness."""

    TYPE: ClassVar[MsgType] = MsgType.SET_LIGHT
    _ST: ClassVar[struct.Struct] = struct.Struct("<BxH")
    channel: int
    level_permille: int

    def pack_payload(self) -> bytes:
        return _pack(self._ST, "SetLight", self.channel, self.level_permille)

    @classmethod
    def unpack_payload(cls, p: bytes) -> SetLight:
        return cls(*_need(p, cls._ST, "SetLight"))


@dataclass(frozen=True, slots=True)
class StartOffsetCalibration:
    """Start the camera-offset routine: ``count`` triggers every ``period_ms`` (thesis: 2 s)."""

    TYPE: ClassVar[MsgType] = MsgType.START_OFFSET_CALIBRATION
    _ST: ClassVar[struct.Struct] = struct.Struct("<IHxx")
    period_ms: int = 2000
    count: int = 15

    def pack_payload(self) -> bytes:
        return _pack(self._ST, "StartOffsetCalibration", self.period_ms, self.count)

    @classmethod
    def unpack_payload(cls, p: bytes) -> StartOffsetCalibration:
        return cls(*_need(p, cls._ST, "StartOffsetCalibration"))


@dataclass(frozen=True, slots=True)
class StopOffsetCalibration:
    """End the camera-offset routine early; IMU-synchronous triggering resumes."""

    TYPE: ClassVar[MsgType] = MsgType.STOP_OFFSET_CALIBRATION

    def pack_payload(self) -> bytes:
        return b""

    @classmethod
    def unpack_payload(cls, p: bytes) -> StopOffsetCalibration:
        return cls()


@dataclass(frozen=True, slots=True)
class GetStatus:
    """Ask for a STATUS message now."""

    TYPE: ClassVar[MsgType] = MsgType.GET_STATUS

    def pack_payload(self) -> bytes:
        return b""

    @classmethod
    def unpack_payload(cls, p: bytes) -> GetStatus:
        return cls()


# --- board -> host ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Boot:
    """First frame after every board start (sequence 0); a new boot_id means a reboot."""

    TYPE: ClassVar[MsgType] = MsgType.BOOT
    _ST: ClassVar[struct.Struct] = struct.Struct("<IBBBBQHH")
    boot_id: int
    firmware_major: int
    firmware_minor: int
    protocol_minor: int
    reset_cause: int
    t_board_us: int
    trigger_ratio: int
    imu_rate_hz: int

    def pack_payload(self) -> bytes:
        return _pack(
            self._ST,
            "Boot",
            self.boot_id,
            self.firmware_major,
            self.firmware_minor,
            self.protocol_minor,
            self.reset_cause,
            self.t_board_us,
            self.trigger_ratio,
            self.imu_rate_hz,
        )

    @classmethod
    def unpack_payload(cls, p: bytes) -> Boot:
        return cls(*_need(p, cls._ST, "Boot"))


@dataclass(frozen=True, slots=True)
class ImuDatagram:
    """One STIM300 datagram stamped at its TOV falling edge (the sample tick), board clock."""

    TYPE: ClassVar[MsgType] = MsgType.IMU_DATAGRAM
    _ST: ClassVar[struct.Struct] = struct.Struct("<QIHH")
    t_board_us: int
    pulse_count: int
    tov_low_us: int
    flags: int
    raw: bytes

    def pack_payload(self) -> bytes:
        head = _pack(
            self._ST, "ImuDatagram", self.t_board_us, self.pulse_count, self.tov_low_us, self.flags
        )
        return head + bytes(self.raw)

    @classmethod
    def unpack_payload(cls, p: bytes) -> ImuDatagram:
        t, pulse, low, flags = _need(p, cls._ST, "ImuDatagram")
        return cls(t, pulse, low, flags, bytes(p[cls._ST.size :]))


@dataclass(frozen=True, slots=True)
class Trigger:
    """A camera trigger edge: both cameras exposed at t_board_us."""

    TYPE: ClassVar[MsgType] = MsgType.TRIGGER
    _ST: ClassVar[struct.Struct] = struct.Struct("<IQIHBx")
    trigger_seq: int
    t_board_us: int
    pulse_count: int
    trigger_ratio: int
    source: int

    def pack_payload(self) -> bytes:
        return _pack(
            self._ST,
            "Trigger",
            self.trigger_seq,
            self.t_board_us,
            self.pulse_count,
            self.trigger_ratio,
            self.source,
        )

    @classmethod
    def unpack_payload(cls, p: bytes) -> Trigger:
        return cls(*_need(p, cls._ST, "Trigger"))


@dataclass(frozen=True, slots=True)
class TimeSyncReply:
    """NTP-style reply: t1 echoed, t2 board receive time, t3 board transmit time (us)."""

    TYPE: ClassVar[MsgType] = MsgType.TIME_SYNC_REPLY
    _ST: ClassVar[struct.Struct] = struct.Struct("<IqQQ")
    request_id: int
    t1_host_ns: int
    t2_board_us: int
    t3_board_us: int

    def pack_payload(self) -> bytes:
        return _pack(
            self._ST,
            "TimeSyncReply",
            self.request_id,
            self.t1_host_ns,
            self.t2_board_us,
            self.t3_board_us,
        )

    @classmethod
    def unpack_payload(cls, p: bytes) -> TimeSyncReply:
        return cls(*_need(p, cls._ST, "TimeSyncReply"))


@dataclass(frozen=True, slots=True)
class LeakAlarm:
    """Debounced leak-sensor state: sent on every change and every second while wet."""

    TYPE: ClassVar[MsgType] = MsgType.LEAK_ALARM
    _ST: ClassVar[struct.Struct] = struct.Struct("<QBBxx")
    t_board_us: int
    leak_mask: int
    active: int

    def pack_payload(self) -> bytes:
        return _pack(self._ST, "LeakAlarm", self.t_board_us, self.leak_mask, self.active)

    @classmethod
    def unpack_payload(cls, p: bytes) -> LeakAlarm:
        return cls(*_need(p, cls._ST, "LeakAlarm"))


@dataclass(frozen=True, slots=True)
class Status:
    """1 Hz heartbeat (and the reply to GetStatus): counters and state of the board."""

    TYPE: ClassVar[MsgType] = MsgType.STATUS
    _ST: ClassVar[struct.Struct] = struct.Struct("<QIIIIIIIIHHHBB")
    t_board_us: int
    boot_id: int
    pulse_count: int
    triggers_fired: int
    datagrams_forwarded: int
    datagrams_flagged: int
    host_frames_rejected: int
    uart_bytes_discarded: int
    events_dropped: int
    trigger_ratio: int
    light_level_permille: tuple[int, int]
    leak_mask: int
    state_flags: int

    def pack_payload(self) -> bytes:
        if len(self.light_level_permille) != 2:
            raise FieldRangeError("Status: light_level_permille needs exactly 2 channels")
        return _pack(
            self._ST,
            "Status",
            self.t_board_us,
            self.boot_id,
            self.pulse_count,
            self.triggers_fired,
            self.datagrams_forwarded,
            self.datagrams_flagged,
            self.host_frames_rejected,
            self.uart_bytes_discarded,
            self.events_dropped,
            self.trigger_ratio,
            self.light_level_permille[0],
            self.light_level_permille[1],
            self.leak_mask,
            self.state_flags,
        )

    @classmethod
    def unpack_payload(cls, p: bytes) -> Status:
        v = _need(p, cls._ST, "Status")
        return cls(
            t_board_us=v[0],
            boot_id=v[1],
            pulse_count=v[2],
            triggers_fired=v[3],
            datagrams_forwarded=v[4],
            datagrams_flagged=v[5],
            host_frames_rejected=v[6],
            uart_bytes_discarded=v[7],
            events_dropped=v[8],
            trigger_ratio=v[9],
            light_level_permille=(v[10], v[11]),
            leak_mask=v[12],
            state_flags=v[13],
        )


@dataclass(frozen=True, slots=True)
class Ack:
    """The board's answer to a command frame (all but TimeSyncRequest and GetStatus)."""

    TYPE: ClassVar[MsgType] = MsgType.ACK
    _ST: ClassVar[struct.Struct] = struct.Struct("<IBBxx")
    acked_seq: int
    acked_type: int
    result: int

    def pack_payload(self) -> bytes:
        return _pack(self._ST, "Ack", self.acked_seq, self.acked_type, self.result)

    @classmethod
    def unpack_payload(cls, p: bytes) -> Ack:
        return cls(*_need(p, cls._ST, "Ack"))


HostCommand: TypeAlias = (
    TimeSyncRequest
    | SetTriggerRatio
    | SetLight
    | StartOffsetCalibration
    | StopOffsetCalibration
    | GetStatus
)
BoardMessage: TypeAlias = Boot | ImuDatagram | Trigger | TimeSyncReply | LeakAlarm | Status | Ack
Message: TypeAlias = HostCommand | BoardMessage

MESSAGE_CLASSES: tuple[type[Message], ...] = (
    TimeSyncRequest,
    SetTriggerRatio,
    SetLight,
    StartOffsetCalibration,
    StopOffsetCalibration,
    GetStatus,
    Boot,
    ImuDatagram,
    Trigger,
    TimeSyncReply,
    LeakAlarm,
    Status,
    Ack,
)
_BY_TYPE: dict[int, type[Message]] = {int(c.TYPE): c for c in MESSAGE_CLASSES}


@dataclass(frozen=True, slots=True)
class Frame:
    """A decoded frame: the sender's sequence number and the message."""

    seq: int
    message: Message


def encode(message: Message, seq: int) -> bytes:
    """One complete frame (header, payload, CRC) for ``message`` with sequence ``seq``."""
    payload = message.pack_payload()
    if len(payload) > MAX_PAYLOAD:
        raise FieldRangeError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    if not 0 <= seq <= 0xFFFFFFFF:
        raise FieldRangeError(f"sequence {seq} does not fit u32")
    body = _HEADER.pack(MAGIC, VERSION, int(message.TYPE), len(payload), seq) + payload
    return body + _CRC.pack(zlib.crc32(body))


def decode_payload(msg_type: int, payload: bytes) -> Message:
    """The message of type ``msg_type`` from its payload bytes (fields appended by later minor
    versions are ignored)."""
    cls = _BY_TYPE.get(msg_type)
    if cls is None:
        raise UnknownTypeError(f"unknown message type 0x{msg_type:02x}")
    return cls.unpack_payload(payload)


def frame_length(header: bytes | bytearray | memoryview) -> int:
    """Total frame size declared by a header (>= HEADER_SIZE bytes starting at the magic)."""
    if len(header) < HEADER_SIZE:
        raise ShortFrameError(f"short frame: {len(header)} bytes, the header needs {HEADER_SIZE}")
    length = header[4] | (header[5] << 8)
    return FRAME_OVERHEAD + length


def decode(data: bytes | bytearray | memoryview) -> Frame:
    """Decodes exactly one frame. Checks, in order: magic, length, CRC, version, type, payload."""
    n = len(data)
    if n < 2:
        raise ShortFrameError(f"short frame: {n} bytes, the header needs {HEADER_SIZE}")
    if data[0] != MAGIC[0] or data[1] != MAGIC[1]:
        raise BadMagicError(f"bad magic 0x{bytes(data[:2]).hex()}, expected 0x{MAGIC.hex()}")
    if n < FRAME_OVERHEAD:
        raise ShortFrameError(f"short frame: {n} bytes, a frame has at least {FRAME_OVERHEAD}")
    _, version, msg_type, length, seq = _HEADER.unpack_from(data)
    if length > MAX_PAYLOAD:
        raise LengthError(f"declared payload length {length} exceeds {MAX_PAYLOAD}")
    total = FRAME_OVERHEAD + length
    if n < total:
        raise ShortFrameError(f"short frame: {n} bytes, its header declares {total}")
    if n > total:
        raise LengthError(f"{n - total} bytes after the end of a {total}-byte frame")
    end = HEADER_SIZE + length
    (crc,) = _CRC.unpack_from(data, end)
    view = memoryview(data)
    computed = zlib.crc32(view[:end])
    if computed != crc:
        raise CrcError(f"CRC mismatch: frame carries 0x{crc:08x}, computed 0x{computed:08x}")
    if version != VERSION:
        raise VersionError(f"wrong version {version}: this decoder speaks version {VERSION}")
    return Frame(seq, decode_payload(msg_type, bytes(view[HEADER_SIZE:end])))


# --- byte streams ----------------------------------------------------------------------------


@dataclass(slots=True)
class StreamCounters:
    """What the decoder did with every byte it was fed."""

    bytes_in: int = 0
    frames: int = 0
    bytes_in_frames: int = 0
    bytes_discarded: int = 0
    bytes_in_skipped_frames: int = 0
    bad_length_candidates: int = 0
    crc_errors: int = 0
    version_errors: int = 0
    unknown_types: int = 0
    payload_errors: int = 0


class FrameStreamDecoder:
    """Feed bytes in any chunking; get back every valid frame in order."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.counters = StreamCounters()

    @property
    def pending(self) -> int:
        """Bytes held back: a possible frame start that is not complete yet."""
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        """Appends ``data`` and returns the frames completed by it."""
        self._buf += data
        self.counters.bytes_in += len(data)
        return self._scan(final=False)

    def finish(self) -> list[Frame]:
        """End of stream: resolves the held-back bytes (frames inside them are still found)."""
        return self._scan(final=True)

    def _scan(self, final: bool) -> list[Frame]:
        buf = self._buf
        c = self.counters
        out: list[Frame] = []
        pos = 0
        n = len(buf)
        view = memoryview(buf)
        try:
            while pos < n:
                i = buf.find(MAGIC, pos)
                if i < 0:
                    # a trailing first magic byte may be completed by the next chunk
                    keep = 1 if (not final and buf[n - 1] == MAGIC[0]) else 0
                    c.bytes_discarded += n - pos - keep
                    pos = n - keep
                    break
                c.bytes_discarded += i - pos
                pos = i
                if n - pos < FRAME_OVERHEAD:
                    if not final:
                        break
                    c.bytes_discarded += 1
                    pos += 1
                    continue
                length = buf[pos + 4] | (buf[pos + 5] << 8)
                if length > MAX_PAYLOAD:
                    c.bad_length_candidates += 1
                    c.bytes_discarded += 1
                    pos += 1
                    continue
                total = FRAME_OVERHEAD + length
                if n - pos < total:
                    if not final:
                        break
                    c.bytes_discarded += 1
                    pos += 1
                    continue
                end = pos + HEADER_SIZE + length
                crc = buf[end] | (buf[end + 1] << 8) | (buf[end + 2] << 16) | (buf[end + 3] << 24)
                if zlib.crc32(view[pos:end]) != crc:
                    c.crc_errors += 1
                    c.bytes_discarded += 1
                    pos += 1
                    continue
                version = buf[pos + 2]
                if version != VERSION:
                    c.version_errors += 1
                    c.bytes_in_skipped_frames += total
                    pos += total
                    continue
                seq = int.from_bytes(view[pos + 6 : pos + 10], "little")
                try:
                    msg = decode_payload(buf[pos + 3], bytes(view[pos + HEADER_SIZE : end]))
                except UnknownTypeError:
                    c.unknown_types += 1
                    c.bytes_in_skipped_frames += total
                    pos += total
                    continue
                except PayloadError:
                    c.payload_errors += 1
                    c.bytes_in_skipped_frames += total
                    pos += total
                    continue
                out.append(Frame(seq, msg))
                c.frames += 1
                c.bytes_in_frames += total
                pos += total
        finally:
            view.release()
        del buf[:pos]
        return out

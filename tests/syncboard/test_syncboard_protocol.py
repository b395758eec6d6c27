"""Round trips of every sync-board message and the decoder's rejections."""

from __future__ import annotations

import struct
import zlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usm_autonomy.drivers.syncboard import protocol as p

U8 = st.integers(0, 0xFF)
U16 = st.integers(0, 0xFFFF)
U32 = st.integers(0, 0xFFFFFFFF)
U64 = st.integers(0, 2**64 - 1)
I64 = st.integers(-(2**63), 2**63 - 1)

EXAMPLES: list[p.Message] = [
    p.TimeSyncRequest(request_id=7, t1_host_ns=1_700_000_000_123_456_789),
    p.TimeSyncRequest(request_id=0, t1_host_ns=-5),
    p.SetTriggerRatio(ratio=6),
    p.SetLight(channel=1, level_permille=750),
    p.StartOffsetCalibration(period_ms=2000, count=15),
    p.StopOffsetCalibration(),
    p.GetStatus(),
    p.Boot(0xDEADBEEF, 1, 0, 0, int(p.ResetCause.POWER_ON), 123_456, 6, 125),
    p.ImuDatagram(10_000, 1, 430, int(p.ImuFlags.STIM_VALID | p.ImuFlags.TRIGGERED), b"\x93" * 38),
    p.ImuDatagram(10_000, 2, 0, int(p.ImuFlags.EMPTY | p.ImuFlags.RISE_MISSING), b""),
    p.Trigger(5, 99_000, 36, 6, int(p.TriggerSource.IMU)),
    p.TimeSyncReply(3, 1_700_000_000_000_000_000, 10, 12),
    p.LeakAlarm(77, 3, 1),
    p.Status(5, 6, 7, 8, 9, 10, 11, 12, 13, 6, (0, 1000), 2, int(p.StateFlags.IMU_ALIVE)),
    p.Ack(99, int(p.MsgType.SET_LIGHT), int(p.AckResult.BAD_VALUE)),
]


def _reseal(frame: bytes) -> bytes:
    body = frame[:-4]
    return body + struct.pack("<I", zlib.crc32(body))


def test_every_message_type_has_an_example() -> None:
    assert {type(m) for m in EXAMPLES} == set(p.MESSAGE_CLASSES)
    assert {int(c.TYPE) for c in p.MESSAGE_CLASSES} == {int(t) for t in p.MsgType}


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip(msg: p.Message) -> None:
    frame = p.encode(msg, seq=0xA1B2C3D4)
    assert len(frame) == p.frame_length(frame)
    out = p.decode(frame)
    assert out.seq == 0xA1B2C3D4
    assert out.message == msg
    assert type(out.message) is type(msg)
    # a bytearray and a memoryview decode the same
    assert p.decode(bytearray(frame)) == out
    assert p.decode(memoryview(frame)) == out


def test_golden_bytes_match_the_documented_example() -> None:
    frame = p.encode(p.SetTriggerRatio(6), 0x01020304)
    assert frame.hex(" ") == "53 42 01 02 02 00 04 03 02 01 06 00 84 97 a5 1c"


def test_payload_sizes_are_as_documented() -> None:
    sizes = {
        p.TimeSyncRequest: 12,
        p.SetTriggerRatio: 2,
        p.SetLight: 4,
        p.StartOffsetCalibration: 8,
        p.StopOffsetCalibration: 0,
        p.GetStatus: 0,
        p.Boot: 20,
        p.Trigger: 20,
        p.TimeSyncReply: 28,
        p.LeakAlarm: 12,
        p.Status: 48,
        p.Ack: 8,
    }
    for msg in EXAMPLES:
        n = len(p.encode(msg, 0)) - p.FRAME_OVERHEAD
        if isinstance(msg, p.ImuDatagram):
            assert n == 16 + len(msg.raw)
        else:
            assert n == sizes[type(msg)]


@settings(max_examples=60, deadline=None)
@given(
    st.tuples(U32, I64).map(lambda a: p.TimeSyncRequest(*a))
    | U16.map(p.SetTriggerRatio)
    | st.tuples(U8, U16).map(lambda a: p.SetLight(*a))
    | st.tuples(U32, U16).map(lambda a: p.StartOffsetCalibration(*a))
    | st.tuples(U32, U8, U8, U8, U8, U64, U16, U16).map(lambda a: p.Boot(*a))
    | st.tuples(U64, U32, U16, U16, st.binary(max_size=128)).map(lambda a: p.ImuDatagram(*a))
    | st.tuples(U32, U64, U32, U16, U8).map(lambda a: p.Trigger(*a))
    | st.tuples(U32, I64, U64, U64).map(lambda a: p.TimeSyncReply(*a))
    | st.tuples(U64, U8, U8).map(lambda a: p.LeakAlarm(*a))
    | st.tuples(U64, *([U32] * 8), U16, st.tuples(U16, U16), U8, U8).map(lambda a: p.Status(*a))
    | st.tuples(U32, U8, U8).map(lambda a: p.Ack(*a)),
    U32,
)
def test_round_trip_any_field_values(msg: p.Message, seq: int) -> None:
    out = p.decode(p.encode(msg, seq))
    assert out.message == msg
    assert out.seq == seq


def test_rejections_name_the_problem() -> None:
    frame = p.encode(p.SetTriggerRatio(6), 1)
    with pytest.raises(p.ShortFrameError, match="short frame"):
        p.decode(frame[:1])
    with pytest.raises(p.ShortFrameError, match="short frame"):
        p.decode(frame[:9])
    with pytest.raises(p.ShortFrameError, match="declares 16"):
        p.decode(frame[:-1])
    with pytest.raises(p.BadMagicError, match="bad magic 0x0042"):
        p.decode(b"\x00" + frame[1:])
    with pytest.raises(p.LengthError, match="after the end"):
        p.decode(frame + b"\x00")
    too_long = bytearray(frame)
    too_long[4:6] = struct.pack("<H", 513)
    with pytest.raises(p.LengthError, match="exceeds 512"):
        p.decode(bytes(too_long))
    flipped = bytearray(frame)
    flipped[10] ^= 0x01
    with pytest.raises(p.CrcError, match="CRC mismatch"):
        p.decode(bytes(flipped))
    v2 = bytearray(frame)
    v2[2] = 2
    with pytest.raises(p.VersionError, match="wrong version 2"):
        p.decode(_reseal(bytes(v2)))
    unknown = bytearray(frame)
    unknown[3] = 0x42
    with pytest.raises(p.UnknownTypeError, match="unknown message type 0x42"):
        p.decode(_reseal(bytes(unknown)))
    short_payload = p.encode(p.SetTriggerRatio(6), 1)[:10] + b"\x06"
    short_payload = short_payload[:4] + struct.pack("<H", 1) + short_payload[6:]
    short_payload += struct.pack("<I", zlib.crc32(short_payload))
    with pytest.raises(p.PayloadError, match="SetTriggerRatio payload is 1 bytes, needs 2"):
        p.decode(short_payload)
    for exc in (
        p.ShortFrameError,
        p.BadMagicError,
        p.LengthError,
        p.CrcError,
        p.VersionError,
        p.UnknownTypeError,
        p.PayloadError,
        p.FieldRangeError,
    ):
        assert issubclass(exc, p.ProtocolError)
        assert issubclass(exc, ValueError)


def test_longer_payloads_are_accepted_for_minor_revisions() -> None:
    frame = p.encode(p.Ack(1, 2, 0), 5)
    body = bytearray(frame[:-4]) + b"\xaa\xbb"
    body[4:6] = struct.pack("<H", 10)
    out = p.decode(bytes(body) + struct.pack("<I", zlib.crc32(bytes(body))))
    assert out.message == p.Ack(1, 2, 0)


def test_encode_rejects_values_that_do_not_fit() -> None:
    with pytest.raises(p.FieldRangeError, match="SetTriggerRatio"):
        p.encode(p.SetTriggerRatio(70_000), 0)
    with pytest.raises(p.FieldRangeError, match="TimeSyncRequest"):
        p.encode(p.TimeSyncRequest(-1, 0), 0)
    with pytest.raises(p.FieldRangeError, match="sequence"):
        p.encode(p.GetStatus(), 2**32)
    with pytest.raises(p.FieldRangeError, match="exceeds 512"):
        p.encode(p.ImuDatagram(0, 0, 0, 0, bytes(600)), 0)
    with pytest.raises(p.FieldRangeError, match="2 channels"):
        p.encode(p.Status(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, (1,), 0, 0), 0)  # type: ignore[arg-type]


def test_stream_decoder_finds_frames_split_anywhere() -> None:
    frames = [p.encode(m, i) for i, m in enumerate(EXAMPLES)]
    stream = b"".join(frames)
    for chunk in (1, 2, 3, 7, 64, len(stream)):
        dec = p.FrameStreamDecoder()
        out: list[p.Frame] = []
        for i in range(0, len(stream), chunk):
            out += dec.feed(stream[i : i + chunk])
        out += dec.finish()
        assert [f.message for f in out] == EXAMPLES
        assert [f.seq for f in out] == list(range(len(EXAMPLES)))
        c = dec.counters
        assert c.bytes_in == c.bytes_in_frames == len(stream)
        assert c.bytes_discarded == 0 and dec.pending == 0


def test_stream_decoder_recovers_after_a_truncated_frame_and_skips_unusable_frames() -> None:
    good = p.encode(p.Trigger(1, 2, 3, 6, 0), 10)
    truncated = p.encode(p.Status(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, (0, 0), 0, 0), 9)[:30]
    unknown = bytearray(p.encode(p.GetStatus(), 11))
    unknown[3] = 0x55
    unknown_b = _reseal(bytes(unknown))
    dec = p.FrameStreamDecoder()
    out = dec.feed(b"xxSB" + truncated + good + unknown_b + good) + dec.finish()
    assert [f.seq for f in out] == [10, 10]
    c = dec.counters
    assert c.unknown_types == 1
    assert c.bytes_in_skipped_frames == len(unknown_b)
    assert c.bytes_discarded == 4 + 30
    assert c.bytes_in == c.bytes_in_frames + c.bytes_in_skipped_frames + c.bytes_discarded

"""Fuzzing the sync-board protocol decoders with random and mutated bytes (issue 4: at least
10^6 bytes; no exception escapes but ProtocolError; every valid frame interleaved with garbage
is recovered; the counters add up)."""

from __future__ import annotations

import struct
import zlib
from collections import Counter

import numpy as np
import pytest

from usm_autonomy.drivers.syncboard import protocol as p


def _random_message(rng: np.random.Generator) -> p.Message:
    k = int(rng.integers(0, 13))
    r = [int(v) for v in rng.integers(0, 2**31, size=14)]
    if k == 0:
        return p.TimeSyncRequest(r[0], r[1] * 1000)
    if k == 1:
        return p.SetTriggerRatio(r[0] & 0xFFFF)
    if k == 2:
        return p.SetLight(r[0] & 1, r[1] % 1001)
    if k == 3:
        return p.StartOffsetCalibration(r[0] % 60000, r[1] & 0xFFFF)
    if k == 4:
        return p.StopOffsetCalibration()
    if k == 5:
        return p.GetStatus()
    if k == 6:
        return p.Boot(r[0], 1, 0, 0, 6, r[1], 6, 125)
    if k == 7:
        raw = rng.integers(0, 256, size=int(rng.integers(0, 129)), dtype=np.uint8).tobytes()
        return p.ImuDatagram(r[0], r[1], r[2] & 0xFFFF, r[3] & 0x3F, raw)
    if k == 8:
        return p.Trigger(r[0], r[1], r[2], r[3] & 0xFFFF, r[4] & 1)
    if k == 9:
        return p.TimeSyncReply(r[0], r[1], r[2], r[3])
    if k == 10:
        return p.LeakAlarm(r[0], r[1] & 3, r[2] & 1)
    if k == 11:
        return p.Status(
            r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8], r[9] & 0xFFFF,
            (r[10] % 1001, r[11] % 1001), r[12] & 3, r[13] & 15,
        )  # fmt: skip
    return p.Ack(r[0], r[1] & 0xFF, r[2] % 5)


def _reseal(body: bytes) -> bytes:
    return body + struct.pack("<I", zlib.crc32(body))


DAMAGED = (0, 4)  # ops that break the CRC or the length: never a valid frame
UNUSABLE = (4, 7)  # ops that reseal the CRC: a valid frame the decoder must refuse


def _mutate(rng: np.random.Generator, frame: bytes, ops: tuple[int, int] = (0, 7)) -> bytes:
    """A damaged copy of `frame` (ops 0-3 break it, ops 4-6 reseal an unusable frame)."""
    b = bytearray(frame)
    op = int(rng.integers(*ops))
    if op == 0:  # flip 1..4 bits
        for _ in range(int(rng.integers(1, 5))):
            i = int(rng.integers(0, len(b)))
            b[i] ^= 1 << int(rng.integers(0, 8))
        if bytes(b) == frame:
            b[-1] ^= 0xFF
    elif op == 1:  # truncate
        b = b[: int(rng.integers(0, len(b)))]
    elif op == 2:  # random tail instead of the CRC
        b = b[:-4] + bytearray(rng.integers(0, 256, size=4, dtype=np.uint8).tobytes())
        if bytes(b) == frame:
            b[-1] ^= 0xFF
    elif op == 3:  # impossible length
        b[4:6] = struct.pack("<H", int(rng.integers(513, 65536)))
    elif op == 4:  # resealed: another version
        b[2] = int(rng.integers(2, 256))
        b = bytearray(_reseal(bytes(b[:-4])))
    elif op == 5:  # resealed: unknown type
        b[3] = int(rng.choice([0x00, 0x07, 0x3F, 0x7F, 0x87, 0xC0, 0xFF]))
        b = bytearray(_reseal(bytes(b[:-4])))
    else:  # resealed: payload shorter than its type needs
        typ = b[3]
        if typ in (int(p.MsgType.STOP_OFFSET_CALIBRATION), int(p.MsgType.GET_STATUS)):
            typ = int(p.MsgType.ACK)
        body = bytes(b[:2]) + bytes([1, typ]) + struct.pack("<H", 1) + bytes(b[6:10]) + b"\x00"
        b = bytearray(_reseal(body))
    return bytes(b)


def _single_frame_fuzz(total_bytes: int, seed: int) -> Counter[str]:
    rng = np.random.default_rng(seed)
    outcomes: Counter[str] = Counter()
    fed = 0
    while fed < total_bytes:
        r = rng.random()
        if r < 0.1:
            msg = _random_message(rng)
            buf = p.encode(msg, 5)
            fed += len(buf)
            assert p.decode(buf).message == msg
            outcomes["ok"] += 1
            continue
        if r < 0.45:
            buf = rng.integers(0, 256, size=int(rng.integers(0, 96)), dtype=np.uint8).tobytes()
            if len(buf) >= 2 and rng.random() < 0.5:
                buf = p.MAGIC + buf[2:]
        else:
            buf = _mutate(rng, p.encode(_random_message(rng), int(rng.integers(0, 2**32))))
        fed += len(buf)
        try:
            p.decode(buf)
        except p.ProtocolError as exc:  # anything else escapes and fails the test
            outcomes[type(exc).__name__] += 1
        else:
            outcomes["damaged_but_accepted"] += 1
    outcomes["bytes"] = fed
    return outcomes


def _stream_fuzz(total_bytes: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    parts: list[bytes] = []
    valid: list[tuple[int, p.Message]] = []
    skipped = 0
    skipped_bytes = 0
    size = 0
    seq = 0
    while size < total_bytes:
        kind = rng.random()
        if kind < 0.45:
            msg = _random_message(rng)
            frame = p.encode(msg, seq)
            valid.append((seq, msg))
            seq += 1
            part = frame
        elif kind < 0.7:
            part = rng.integers(0, 256, size=int(rng.integers(1, 200)), dtype=np.uint8).tobytes()
        elif kind < 0.8:  # false magic followed by a plausible header
            part = p.MAGIC + bytes([1, 0x81]) + rng.integers(0, 256, 40, dtype=np.uint8).tobytes()
        elif kind < 0.93:
            part = _mutate(rng, p.encode(_random_message(rng), 99), DAMAGED)
        else:  # CRC-valid but unusable: must be skipped whole and counted
            part = _mutate(rng, p.encode(_random_message(rng), 99), UNUSABLE)
            with pytest.raises(p.ProtocolError):
                p.decode(part)
            skipped += 1
            skipped_bytes += len(part)
        parts.append(part)
        size += len(part)
    stream = b"".join(parts)
    dec = p.FrameStreamDecoder()
    got: list[p.Frame] = []
    pos = 0
    while pos < len(stream):
        n = int(rng.integers(1, 700))
        got += dec.feed(stream[pos : pos + n])
        pos += n
    got += dec.finish()
    assert [(f.seq, f.message) for f in got] == valid
    c = dec.counters
    assert c.frames == len(valid)
    assert c.version_errors + c.unknown_types + c.payload_errors == skipped
    assert c.bytes_in_skipped_frames == skipped_bytes
    assert c.bytes_in == len(stream) >= total_bytes
    assert dec.pending == 0
    assert c.bytes_in == c.bytes_in_frames + c.bytes_in_skipped_frames + c.bytes_discarded
    assert c.crc_errors > 0 and c.bad_length_candidates > 0


def _check_single(outcomes: Counter[str]) -> None:
    for name in ("ShortFrameError", "BadMagicError", "LengthError", "CrcError", "VersionError"):
        assert outcomes[name] > 0, name
    for name in ("UnknownTypeError", "PayloadError"):
        assert outcomes[name] > 0, name


def test_single_frame_decoder_fuzz_1e6_bytes() -> None:
    out = _single_frame_fuzz(1_000_000, seed=3)
    assert out["bytes"] >= 1_000_000
    assert out["ok"] > 0
    assert out["damaged_but_accepted"] == 0  # every damaged frame was refused
    _check_single(out)


def test_stream_decoder_fuzz_1e6_bytes() -> None:
    _stream_fuzz(1_000_000, seed=4)

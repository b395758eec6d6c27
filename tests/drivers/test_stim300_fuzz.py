"""Fuzzing the STIM300 decoder with random and mutated bytes.

A stream interleaves valid datagrams (every normal and special identifier, with and without
CR/LF) with random garbage, bit-flipped copies and truncated copies of datagrams, and is fed in
random chunk sizes. No exception may escape, every valid datagram must come out (at its byte
offset, with its fields), and the counters must balance.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from usm_autonomy.drivers.stim300.codec import Stim300Decoder, encode_special, encode_stream
from usm_autonomy.drivers.stim300.protocol import (
    NORMAL_DATAGRAMS,
    SPECIAL_BYTES_BEFORE_CRC,
    SPECIAL_DATAGRAMS,
    Stim300Config,
)


def _pool(rng: np.random.Generator, per_id: int = 24) -> list[bytes]:
    """Valid datagrams of every identifier, random field values."""
    out: list[bytes] = []
    cfg = Stim300Config(acc_range_g=80)
    for did, spec in NORMAL_DATAGRAMS.items():
        n = per_id
        f: dict[str, object] = {"gyro": rng.uniform(-8, 8, (n, 3))}
        if spec.has_acc:
            f["acc"] = rng.uniform(-100, 100, (n, 3))
        if spec.has_incl:
            f["incl"] = rng.uniform(-19, 19, (n, 3))
        for cluster in spec.temp_clusters:
            f[f"temp_{cluster}_c"] = rng.uniform(-40, 85, (n, 3))
        if spec.ext is not None:
            f["ext_raw"] = rng.integers(0, 1 << 24, n)
        data = encode_stream(
            did,
            config=cfg,
            counter=rng.integers(0, 256, n),
            latency_us=rng.integers(0, 65536, n),
            status_gyro=rng.integers(0, 256, n),
            **f,  # type: ignore[arg-type]
        )
        size = spec.length
        out += [data[k * size : (k + 1) * size] for k in range(n)]
    for did, (kind, _) in SPECIAL_DATAGRAMS.items():
        for _ in range(4):
            payload = rng.integers(0, 256, SPECIAL_BYTES_BEFORE_CRC[kind] - 1).astype(np.uint8)
            out.append(encode_special(did, payload.tobytes()))
    return out


def build_stream(rng: np.random.Generator, n_bytes: int) -> tuple[bytes, list[tuple[int, bytes]]]:
    """A stream of about ``n_bytes`` and the (offset, bytes) of every valid datagram in it."""
    pool = _pool(rng)
    parts: list[bytes] = []
    valid: list[tuple[int, bytes]] = []
    pos = 0
    while pos < n_bytes:
        r = rng.random()
        d = pool[int(rng.integers(len(pool)))]
        frame = d[:-2] if d[0] in SPECIAL_DATAGRAMS and SPECIAL_DATAGRAMS[d[0]][1] else d
        if r < 0.45:
            piece = d + (b"\r\n" if rng.random() < 0.2 else b"")
            valid.append((pos, d))
        elif r < 0.70:
            piece = rng.integers(0, 256, int(rng.integers(1, 80))).astype(np.uint8).tobytes()
        elif r < 0.85:  # one flipped bit inside the CRC-covered frame: always detected
            m = bytearray(frame)
            i = int(rng.integers(len(m)))
            m[i] ^= 1 << int(rng.integers(8))
            piece = bytes(m)
        else:
            # Truncated copy, at least 4 bytes short: a frame missing its last k CRC bytes
            # followed by bytes equal to them is a valid datagram (chance 2^-8k) that the
            # decoder rightly accepts, so k < 4 would make "garbage" that is not garbage.
            piece = frame[: int(rng.integers(1, len(frame) - 3))]
        parts.append(piece)
        pos += len(piece)
    return b"".join(parts), valid


def _feed_randomly(
    dec: Stim300Decoder, stream: bytes, rng: np.random.Generator, small: bool = False
) -> tuple[list, list]:
    offsets: list[int] = []
    counters: list[int] = []
    sizes = [1, 2, 3, 7, 17, 63, 64, 65] if small else [1, 2, 7, 63, 64, 500, 4096, 20000]
    i = 0
    while i < len(stream):
        k = int(rng.choice(sizes))
        chunk = stream[i : i + k]
        if rng.random() < 0.5:
            batch = dec.feed_batch(chunk)
            offsets += batch.offset.tolist()
            counters += batch.counter.tolist()
        else:
            samples = dec.feed(chunk)
            offsets += [s.offset for s in samples]
            counters += [s.counter for s in samples]
        i += k
    dec.finish()
    return offsets, counters


def _check(n_bytes: int, seed: int, small: bool = False) -> None:
    rng = np.random.default_rng(seed)
    stream, valid = build_stream(rng, n_bytes)
    assert len(stream) >= n_bytes and len(valid) > n_bytes // 200
    dec = Stim300Decoder(Stim300Config(acc_range_g=80))
    offsets, counters = _feed_randomly(dec, stream, rng, small)
    specials = dec.pop_specials()
    got = sorted(offsets + [s.offset for s in specials])
    assert got == [off for off, _ in valid]  # every valid datagram, nothing else
    want_counters = [
        d[NORMAL_DATAGRAMS[d[0]].bytes_before_crc - 3] for _, d in valid if d[0] in NORMAL_DATAGRAMS
    ]
    assert counters == want_counters  # fields come out of the right datagram
    c = dec.counters
    assert c.bytes_fed == len(stream)
    assert c.good == len(valid)
    trailers = sum(2 for _, d in valid if d[0] in SPECIAL_DATAGRAMS and SPECIAL_DATAGRAMS[d[0]][1])
    assert c.good_bytes == sum(len(d) for _, d in valid) - trailers
    assert c.bytes_fed == c.good_bytes + c.trailer_bytes + c.skipped_bytes + dec.pending_bytes
    assert dec.pending_bytes == 0
    assert c.crc_failed > 0 and c.skipped_bytes > 0


def test_fuzz_interleaved_1e5_small_chunks() -> None:
    _check(100_000, seed=1, small=True)


def test_fuzz_interleaved_1e6() -> None:  # well under 15 s, so not marked slow
    t0 = time.perf_counter()
    _check(1_000_000, seed=2)
    print(f"10^6 interleaved bytes in {time.perf_counter() - t0:.1f} s")


@pytest.mark.parametrize("n_bytes", [100_000, 1_000_000])
def test_fuzz_pure_random_bytes(n_bytes: int) -> None:
    rng = np.random.default_rng(n_bytes)
    stream = rng.integers(0, 256, n_bytes).astype(np.uint8).tobytes()
    dec = Stim300Decoder()
    _feed_randomly(dec, stream, rng)
    c = dec.counters
    assert c.good == 0 and c.bytes_fed == n_bytes
    assert c.skipped_bytes + c.trailer_bytes == n_bytes
    assert c.crc_failed > 0


def test_one_byte_at_a_time_matches_one_feed() -> None:
    rng = np.random.default_rng(7)
    stream, valid = build_stream(rng, 15_000)
    whole = Stim300Decoder()
    ref = [s.offset for s in whole.feed(stream)]
    dec = Stim300Decoder()
    got: list[int] = []
    for b in stream:
        got += [s.offset for s in dec.feed(bytes([b]))]
    assert got == ref
    assert dec.counters.good == whole.counters.good == len(valid)

"""Chunk integrity: raw chunks carry a CRC-32, compressed ones the zstd frame checksum instead.

A flipped byte inside a compressed chunk's payload must still be caught, by the MCAP reader
and by ``recording repair`` (which skips that chunk and keeps the others).
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import pytest
import zstandard
from mcap.reader import make_reader

from usm_autonomy.io.channels import ChannelDef
from usm_autonomy.io.mcapwriter import McapChunkWriter
from usm_autonomy.io.repair import repair

CH = ChannelDef("test/json", "json", "", "", b"", ())


def _write(path: Path, compression: str, n_chunks: int = 3) -> list[bytes]:
    """A file of ``n_chunks`` chunks of compressible JSON messages; returns the payloads."""
    sent: list[bytes] = []
    with path.open("wb") as f:
        w = McapChunkWriter(f, compression=compression)
        cid = w.channel_id(CH)
        for c in range(n_chunks):
            for i in range(200):
                data = f'{{"chunk": {c}, "i": {i}, "text": "{"abc" * (i % 17)}"}}'.encode()
                t = 1_000_000 * (c * 200 + i + 1)
                w.add_message(cid, t, t, data, i)
                sent.append(data)
            w.close_chunk()
        w.finish()
    return sent


def _chunks(path: Path) -> list[tuple[int, int, str, int, int]]:
    """(offset, length, compression, crc field, payload offset) of every chunk record."""
    raw = path.read_bytes()
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    out = []
    for ci in summary.chunk_indexes:
        o = ci.chunk_start_offset
        (crc,) = struct.unpack_from("<I", raw, o + 1 + 8 + 24)
        (n_comp,) = struct.unpack_from("<I", raw, o + 1 + 8 + 28)
        payload = o + 1 + 8 + 32 + n_comp + 8
        out.append((o, ci.chunk_length, ci.compression, crc, payload))
    return out


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_chunk_checksums_and_round_trip(tmp_path: Path, compression: str) -> None:
    p = tmp_path / f"{compression}.mcap"
    sent = _write(p, compression)
    with p.open("rb") as f:
        got = [bytes(m.data) for _, _, m in make_reader(f).iter_messages(log_time_order=True)]
    assert got == sent
    raw = p.read_bytes()
    for off, length, comp, crc, payload in _chunks(p):
        if compression == "zstd":
            assert comp == "zstd" and crc == 0  # the zstd frame checksum protects it
            assert raw[payload : payload + 4] == b"\x28\xb5\x2f\xfd"  # zstd frame magic
            (fhd,) = struct.unpack_from("<B", raw, payload + 4)
            assert fhd & 0x04, "zstd frame without its content checksum"
        else:
            assert comp == ""
            records = raw[payload : off + length]
            assert crc != 0 and crc == zlib.crc32(records)


def test_corrupt_compressed_chunk_is_detected(tmp_path: Path) -> None:
    p = tmp_path / "ok.mcap"
    _write(p, "zstd")
    chunks = _chunks(p)
    bad = bytearray(p.read_bytes())
    off, length, _, _, payload = chunks[1]
    bad[payload + (off + length - payload) // 2] ^= 0x20  # inside the compressed payload
    q = tmp_path / "bad.mcap"
    q.write_bytes(bytes(bad))
    # the flip decodes to bytes of the right length: only the frame checksum catches it
    with q.open("rb") as f, pytest.raises(zstandard.ZstdError, match="checksum"):
        list(make_reader(f).iter_messages())
    report = repair(q, tmp_path / "bad.fixed.mcap", force=True)
    assert report.chunks_corrupt == 1 and report.chunks_ok == len(chunks) - 1

"""Recover the completed chunks of a truncated or partly corrupt MCAP recording.

A recording cut short by a crash or power loss has no summary or footer, and its last record
(usually the chunk being written) is incomplete. ``scan`` walks the data section record by
record using the length prefix of each record: complete chunks are decompressed and checked
against their CRC (a corrupt chunk is skipped, the framing lets the scan continue), schema,
channel, metadata and attachment records are kept, and the scan stops at the first incomplete
record. ``repair`` writes everything recovered to a new, finished file (never in place).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from mcap.opcode import Opcode

from usm_autonomy.io.channels import ChannelDef
from usm_autonomy.io.mcapwriter import MCAP_MAGIC, McapChunkWriter

__all__ = [
    "RepairError",
    "RecoveredMessage",
    "ScanReport",
    "scan",
    "repair",
    "iter_recovered",
]

_MAX_RECORD = 4 << 30


class RepairError(ValueError):
    """The input is not an MCAP file, or the output cannot be written."""


@dataclass(frozen=True, slots=True)
class RecoveredMessage:
    channel_id: int
    sequence: int
    log_time_ns: int
    publish_time_ns: int
    data: bytes
    chunk: int  # index of the chunk it came from (-1 outside chunks)


@dataclass
class ScanReport:
    path: Path
    size: int = 0
    profile: str = ""
    library: str = ""
    complete: bool = False  # footer and closing magic present
    chunks_ok: int = 0
    chunks_corrupt: int = 0
    messages: int = 0
    truncated_at: int | None = None  # offset of the first incomplete record
    problems: list[str] = field(default_factory=list)
    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)
    channels: dict[int, tuple[str, str, int, dict[str, str]]] = field(default_factory=dict)
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    attachments: list[tuple[str, str, bytes, int]] = field(default_factory=list)

    @property
    def bytes_lost(self) -> int:
        return 0 if self.truncated_at is None else self.size - self.truncated_at

    def summary(self) -> str:
        state = (
            "complete"
            if self.complete
            else (
                f"truncated at byte {self.truncated_at} of {self.size}"
                if self.truncated_at is not None
                else "no footer"
            )
        )
        return (
            f"{self.path}: {state}; {self.chunks_ok} chunks recovered, {self.chunks_corrupt} "
            f"corrupt, {self.messages} messages on {len(self.channels)} channels"
        )


class _Buf:
    """Little-endian reader over a bytes object with bounds checks."""

    __slots__ = ("b", "i")

    def __init__(self, b: bytes | memoryview) -> None:
        self.b = b
        self.i = 0

    def take(self, n: int) -> bytes:
        if n < 0 or self.i + n > len(self.b):
            raise ValueError("record field runs past the record")
        out = bytes(self.b[self.i : self.i + n])
        self.i += n
        return out

    def u16(self) -> int:
        return int(struct.unpack("<H", self.take(2))[0])

    def u32(self) -> int:
        return int(struct.unpack("<I", self.take(4))[0])

    def u64(self) -> int:
        return int(struct.unpack("<Q", self.take(8))[0])

    def string(self) -> str:
        return self.take(self.u32()).decode("utf-8")

    def str_map(self) -> dict[str, str]:
        end = self.u32() + self.i
        out: dict[str, str] = {}
        while self.i < end:
            k = self.string()
            out[k] = self.string()
        return out


def _records(body: bytes) -> Iterator[tuple[int, bytes]]:
    i, n = 0, len(body)
    while i + 9 <= n:
        op = body[i]
        (ln,) = struct.unpack_from("<Q", body, i + 1)
        if i + 9 + ln > n:
            raise ValueError(f"record at {i} runs past the end of the chunk")
        yield op, body[i + 9 : i + 9 + ln]
        i += 9 + ln
    if i != n:
        raise ValueError("trailing bytes after the last record of the chunk")


def _decompress(comp: str, data: bytes, size: int) -> bytes:
    if comp == "":
        return data
    if comp == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if comp == "lz4":
        import lz4.frame

        return bytes(lz4.frame.decompress(data))
    raise ValueError(f"unknown chunk compression {comp!r}")


def _scan(f: BinaryIO, report: ScanReport, messages: list[RecoveredMessage] | None) -> None:
    magic = f.read(8)
    if magic != MCAP_MAGIC:
        raise RepairError(f"{report.path}: not an MCAP file (bad magic {magic[:8]!r})")
    off = 8
    chunk_no = 0

    def on_inner(op: int, body: bytes, chunk: int) -> None:
        b = _Buf(body)
        if op == Opcode.SCHEMA:
            sid = b.u16()
            name = b.string()
            enc = b.string()
            report.schemas[sid] = (name, enc, b.take(b.u32()))
        elif op == Opcode.CHANNEL:
            cid = b.u16()
            sid = b.u16()
            topic = b.string()
            enc = b.string()
            report.channels[cid] = (topic, enc, sid, b.str_map())
        elif op == Opcode.MESSAGE:
            cid = b.u16()
            seq = b.u32()
            lt = b.u64()
            pt = b.u64()
            report.messages += 1
            if messages is not None:
                messages.append(RecoveredMessage(cid, seq, lt, pt, bytes(body[22:]), chunk))

    while True:
        head = f.read(9)
        if len(head) == 0:
            report.truncated_at = off
            report.problems.append("file ends without a footer")
            return
        if len(head) < 9:
            report.truncated_at = off
            report.problems.append(f"incomplete record header at byte {off}")
            return
        op = head[0]
        (ln,) = struct.unpack("<Q", head[1:])
        if ln > _MAX_RECORD or off + 9 + ln > report.size:
            report.truncated_at = off
            report.problems.append(
                f"record (opcode 0x{op:02x}) at byte {off} is cut off: needs {ln} bytes, "
                f"{report.size - off - 9} left"
            )
            return
        body = f.read(ln)
        if op == Opcode.FOOTER:
            report.complete = f.read(8) == MCAP_MAGIC
            if not report.complete:
                report.problems.append("footer without closing magic")
            return
        try:
            b = _Buf(body)
            if op == Opcode.HEADER:
                report.profile = b.string()
                report.library = b.string()
            elif op == Opcode.CHUNK:
                b.u64()
                b.u64()
                size = b.u64()
                crc = b.u32()
                comp = b.string()
                data = b.take(b.u64())
                try:
                    raw = _decompress(comp, data, size)
                    if len(raw) != size:
                        raise ValueError(f"decompressed to {len(raw)} bytes, header says {size}")
                    if crc != 0 and zlib.crc32(raw) != crc:
                        raise ValueError("CRC mismatch")
                    inner = list(_records(raw))
                except Exception as exc:  # zstd/lz4 raise their own error types
                    report.chunks_corrupt += 1
                    report.problems.append(f"chunk {chunk_no} at byte {off} skipped: {exc}")
                else:
                    for iop, ibody in inner:
                        on_inner(iop, ibody, chunk_no)
                    report.chunks_ok += 1
                chunk_no += 1
            elif op in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
                on_inner(op, body, -1)
            elif op == Opcode.METADATA:
                report.metadata.append((b.string(), b.str_map()))
            elif op == Opcode.ATTACHMENT:
                lt = b.u64()
                b.u64()
                name = b.string()
                media = b.string()
                report.attachments.append((name, media, b.take(b.u64()), lt))
        except (ValueError, UnicodeDecodeError) as exc:
            report.problems.append(f"record (opcode 0x{op:02x}) at byte {off} unreadable: {exc}")
        off += 9 + ln


def scan(path: Path, keep_messages: bool = False) -> tuple[ScanReport, list[RecoveredMessage]]:
    """Walk a (possibly truncated) MCAP file; returns the report and, if asked, the messages."""
    path = Path(path)
    if not path.is_file():
        raise RepairError(f"{path}: no such file")
    report = ScanReport(path=path, size=path.stat().st_size)
    messages: list[RecoveredMessage] | None = [] if keep_messages else None
    with path.open("rb") as f:
        _scan(f, report, messages)
    return report, messages or []


def iter_recovered(path: Path) -> tuple[ScanReport, list[tuple[ChannelDef, RecoveredMessage]]]:
    """Recovered messages with their channel definitions, in file order."""
    report, msgs = scan(path, keep_messages=True)
    defs: dict[int, ChannelDef] = {}
    out: list[tuple[ChannelDef, RecoveredMessage]] = []
    for rm in msgs:
        ch = defs.get(rm.channel_id)
        if ch is None:
            info = report.channels.get(rm.channel_id)
            if info is None:
                report.problems.append(f"message on unknown channel {rm.channel_id} dropped")
                continue
            topic, enc, sid, meta = info
            sname, senc, sdata = report.schemas.get(sid, ("", "", b""))
            ch = ChannelDef(topic, enc, sname, senc, sdata, tuple(sorted(meta.items())))
            defs[rm.channel_id] = ch
        out.append((ch, rm))
    return report, out


def repair(path: Path, output: Path | None = None, force: bool = False) -> ScanReport:
    """Write the recoverable content of ``path`` to ``output`` (default ``<stem>.repaired.mcap``).

    Raises RepairError for a non-MCAP input, an existing output, or a complete input (unless
    ``force``).
    """
    path = Path(path)
    report, items = iter_recovered(path)
    if report.complete and report.chunks_corrupt == 0 and not force:
        raise RepairError(f"{path}: the file is complete, nothing to repair (use --force)")
    out = Path(output) if output is not None else path.with_name(path.stem + ".repaired.mcap")
    if out.resolve() == path.resolve():
        raise RepairError("the output must not be the input file")
    try:
        f = out.open("xb")
    except FileExistsError:
        raise RepairError(f"{out}: exists; remove it or name another --output") from None
    except OSError as exc:
        raise RepairError(f"{out}: cannot create: {exc}") from None
    with f:
        w = McapChunkWriter(f, profile=report.profile, library=report.library or "repaired")
        for name, meta in report.metadata:
            w.add_metadata(name, meta)
        for name, media, data, lt in report.attachments:
            w.add_attachment(name, media, data, lt)
        chunk = None
        for ch, rm in items:
            if rm.chunk != chunk:
                w.close_chunk()
                chunk = rm.chunk
            w.add_message(
                w.channel_id(ch), rm.log_time_ns, rm.publish_time_ns, rm.data, rm.sequence
            )
        w.finish()
    return report

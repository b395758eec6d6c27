"""A chunked MCAP writer whose chunks close on time as well as size (crash-tolerant layout).

Built on the record classes of the ``mcap`` package (MCAP spec v0); differences from
``mcap.writer.Writer`` that recording needs:

- the caller closes chunks (the recorder closes one per ``chunk_s`` of wall time, so a crash
  loses at most about a second), and each closed chunk is written and flushed at once;
- schema and channel records go into the data section *before* the chunk that first uses them,
  never inside a chunk, so one lost or corrupt chunk cannot orphan later messages;
- chunks that do not compress (noisy raw images) are stored raw after a probe and compression
  is re-probed every ``probe_every`` chunks, which keeps recording cheap;
- byte counts (``bytes_written``) for size rotation and the open chunk's age and size;
- integrity: raw chunks carry the CRC-32 of their records; compressed chunks carry CRC 0 ("not
  computed" in the spec) and a zstd frame with its XXH64 content checksum, which every zstd
  decoder verifies, so the CRC pass over the uncompressed bytes is saved where it is redundant.

``finish`` writes the summary (schemas, channels, statistics, chunk/metadata/attachment
indexes, summary offsets) and the footer, so finished files open with ``mcap.reader.make_reader``
and in Foxglove/Lichtblick.
"""

from __future__ import annotations

import struct
import zlib
from collections import defaultdict
from typing import BinaryIO

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from usm_autonomy.io.channels import ChannelDef

__all__ = ["McapChunkWriter", "MCAP_MAGIC"]

MCAP_MAGIC = b"\x89MCAP0\r\n"
_MSG_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log, publish
_CHUNK_HEAD = struct.Struct("<BQQQQI")  # opcode, length, start, end, uncompressed size, crc


class McapChunkWriter:
    """Write one MCAP file to ``stream`` (a binary file opened for writing)."""

    def __init__(
        self,
        stream: BinaryIO,
        *,
        profile: str = "ros2",
        library: str = "usm-autonomy",
        compression: str = "zstd",
        compression_level: int = 1,
        min_compression_ratio: float = 1.05,
        probe_every: int = 10,
    ) -> None:
        if compression not in ("zstd", "none"):
            raise ValueError(f"compression must be 'zstd' or 'none', got {compression!r}")
        self._f = stream
        self._compressor = None
        if compression == "zstd":
            import zstandard

            # the frame's XXH64 content checksum protects compressed chunks (checked on
            # decompression), so the chunk CRC-32 is only computed for raw chunks
            self._compressor = zstandard.ZstdCompressor(
                level=compression_level, write_checksum=True
            )
        self._min_ratio = min_compression_ratio
        self._probe_every = max(1, probe_every)
        self._raw_left = 0  # chunks still to store raw before the next compression probe
        self._schemas: dict[tuple[str, str, bytes], int] = {}
        self._schema_recs: list[Schema] = []
        self._channels: dict[ChannelDef, int] = {}
        self._channel_recs: list[Channel] = []
        self._chunk: list[bytes | memoryview] = []
        self._chunk_size = 0
        self._chunk_index: dict[int, list[tuple[int, int]]] = defaultdict(list)
        self._chunk_start = 0
        self._chunk_end = 0
        self._chunk_msgs = 0
        self._chunk_indexes: list[ChunkIndex] = []
        self._meta_indexes: list[MetadataIndex] = []
        self._att_indexes: list[AttachmentIndex] = []
        self._counts: dict[int, int] = defaultdict(int)
        self.message_count = 0
        self._t_min = 0
        self._t_max = 0
        self.metadata_count = 0
        self.attachment_count = 0
        self.bytes_written = 0
        self.raw_chunks = 0
        self.finished = False
        self._write(MCAP_MAGIC)
        self._record(Header(profile=profile, library=library))

    # -- low level -------------------------------------------------------------------------
    def _write(self, data: bytes | memoryview) -> None:
        self._f.write(data)
        self.bytes_written += len(data)

    def _record(self, rec: object) -> tuple[int, int]:
        b = RecordBuilder()
        rec.write(b)  # type: ignore[attr-defined]
        data = b.end()
        off = self.bytes_written
        self._write(data)
        return off, len(data)

    # -- registration ----------------------------------------------------------------------
    def channel_id(self, ch: ChannelDef) -> int:
        """Id of ``ch``; the first call writes its schema and channel records."""
        cid = self._channels.get(ch)
        if cid is not None:
            return cid
        key = (ch.schema_name, ch.schema_encoding, ch.schema_data)
        sid = 0 if key == ("", "", b"") else self._schemas.get(key)  # 0: schema-less channel
        if sid is None:
            sid = len(self._schemas) + 1
            self._schemas[key] = sid
            rec = Schema(
                id=sid, name=ch.schema_name, encoding=ch.schema_encoding, data=ch.schema_data
            )
            self._schema_recs.append(rec)
            self._record(rec)
        cid = len(self._channels) + 1
        if cid > 0xFFFF:
            raise ValueError("an MCAP file holds at most 65535 channels")
        self._channels[ch] = cid
        crec = Channel(
            id=cid,
            topic=ch.name,
            message_encoding=ch.message_encoding,
            schema_id=sid,
            metadata=dict(ch.metadata),
        )
        self._channel_recs.append(crec)
        self._record(crec)
        return cid

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        off, n = self._record(Metadata(name=name, metadata=data))
        self._meta_indexes.append(MetadataIndex(offset=off, length=n, name=name))
        self.metadata_count += 1

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time_ns: int) -> None:
        rec = Attachment(
            create_time=log_time_ns,
            log_time=log_time_ns,
            name=name,
            media_type=media_type,
            data=data,
        )
        off, n = self._record(rec)
        self._att_indexes.append(
            AttachmentIndex(
                offset=off,
                length=n,
                log_time=log_time_ns,
                create_time=log_time_ns,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )
        self.attachment_count += 1

    # -- messages and chunks ---------------------------------------------------------------
    def add_message(
        self,
        channel_id: int,
        log_time_ns: int,
        publish_time_ns: int,
        data: bytes | memoryview | tuple[bytes | memoryview, ...],
        sequence: int = 0,
    ) -> None:
        """Append one message to the open chunk (nothing reaches the file until it closes).

        The chunk keeps references to the message buffers (no copy); they are read once by
        the compressor (or once for the CRC when the chunk is stored raw) and written.
        """
        if self._chunk_msgs == 0:
            self._chunk_start = self._chunk_end = log_time_ns
        else:
            self._chunk_start = min(self._chunk_start, log_time_ns)
            self._chunk_end = max(self._chunk_end, log_time_ns)
        parts = data if isinstance(data, tuple) else (data,)
        n = sum(len(p) for p in parts)
        self._chunk_index[channel_id].append((log_time_ns, self._chunk_size))
        self._chunk.append(
            _MSG_HEAD.pack(
                Opcode.MESSAGE, 22 + n, channel_id, sequence, log_time_ns, publish_time_ns
            )
        )
        self._chunk.extend(parts)
        self._chunk_size += _MSG_HEAD.size + n
        self._chunk_msgs += 1
        if self.message_count == 0:
            self._t_min = self._t_max = log_time_ns
        else:
            self._t_min = min(self._t_min, log_time_ns)
            self._t_max = max(self._t_max, log_time_ns)
        self.message_count += 1
        self._counts[channel_id] += 1

    @property
    def chunk_bytes(self) -> int:
        """Uncompressed bytes in the open chunk."""
        return self._chunk_size

    @property
    def chunk_messages(self) -> int:
        return self._chunk_msgs

    def _compress(self, pieces: list[bytes | memoryview], size: int) -> list[bytes] | None:
        """Compressed pieces, or None when the chunk is to be stored raw."""
        if self._compressor is None:
            return None
        if self._raw_left > 0:
            self._raw_left -= 1
            return None
        cobj = self._compressor.compressobj(size=size)
        out = [c for c in (cobj.compress(p) for p in pieces) if c]
        out.append(cobj.flush())
        if size >= self._min_ratio * sum(len(c) for c in out):
            return out
        self._raw_left = self._probe_every - 1
        return None

    def close_chunk(self) -> int:
        """Compress and write the open chunk and its message indexes; returns bytes written."""
        if self._chunk_msgs == 0:
            return 0
        pieces, size = self._chunk, self._chunk_size
        packed = self._compress(pieces, size)
        comp = "zstd" if packed is not None else ""
        payload: list[bytes] | list[bytes | memoryview] = packed if packed is not None else pieces
        crc = 0  # compressed: 0 = "no CRC" (MCAP spec); the zstd frame checksum covers it
        if packed is None:
            self.raw_chunks += 1
            for p in pieces:
                crc = zlib.crc32(p, crc)
        payload_len = sum(len(p) for p in payload)
        comp_b = comp.encode()
        rec_len = 8 + 8 + 8 + 4 + 4 + len(comp_b) + 8 + payload_len
        start = self.bytes_written
        head = _CHUNK_HEAD.pack(
            Opcode.CHUNK, rec_len, self._chunk_start, self._chunk_end, size, crc
        )
        tail = struct.pack("<I", len(comp_b)) + comp_b + struct.pack("<Q", payload_len)
        self._write(head + tail)
        for p in payload:
            self._write(p)
        chunk_len = self.bytes_written - start
        b = RecordBuilder()
        offsets: dict[int, int] = {}
        idx_start = self.bytes_written
        for cid, recs in self._chunk_index.items():
            offsets[cid] = idx_start + b.count
            MessageIndex(channel_id=cid, records=recs).write(b)
        idx = b.end()
        self._write(idx)
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=self._chunk_start,
                message_end_time=self._chunk_end,
                chunk_start_offset=start,
                chunk_length=chunk_len,
                message_index_offsets=offsets,
                message_index_length=len(idx),
                compression=comp,
                compressed_size=payload_len,
                uncompressed_size=size,
            )
        )
        self._chunk = []
        self._chunk_size = 0
        self._chunk_index = defaultdict(list)
        self._chunk_msgs = 0
        return chunk_len + len(idx)

    def finish(self) -> None:
        """Close the chunk, write the summary and footer (the stream stays open)."""
        if self.finished:
            return
        self.close_chunk()
        self._record(DataEnd(data_section_crc=0))
        summary_start = self.bytes_written
        b = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: int, recs: list[object]) -> None:
            if not recs:
                return
            g0 = b.count
            for r in recs:
                r.write(b)  # type: ignore[attr-defined]
            offsets.append(
                SummaryOffset(
                    group_opcode=opcode, group_start=summary_start + g0, group_length=b.count - g0
                )
            )

        group(Opcode.SCHEMA, list(self._schema_recs))
        group(Opcode.CHANNEL, list(self._channel_recs))
        stats = Statistics(
            message_count=self.message_count,
            schema_count=len(self._schema_recs),
            channel_count=len(self._channel_recs),
            attachment_count=self.attachment_count,
            metadata_count=self.metadata_count,
            chunk_count=len(self._chunk_indexes),
            message_start_time=self._t_min,
            message_end_time=self._t_max,
            channel_message_counts=dict(self._counts),
        )
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, list(self._chunk_indexes))
        group(Opcode.ATTACHMENT_INDEX, list(self._att_indexes))
        group(Opcode.METADATA_INDEX, list(self._meta_indexes))
        offset_start = summary_start + b.count
        for o in offsets:
            o.write(b)
        summary = b.end()
        footer_fields = struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offset_start)
        summary_crc = zlib.crc32(footer_fields, zlib.crc32(summary))
        self._write(summary)
        self._record(
            Footer(
                summary_start=summary_start,
                summary_offset_start=offset_start,
                summary_crc=summary_crc,
            )
        )
        self._write(MCAP_MAGIC)
        self.finished = True

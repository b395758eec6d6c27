"""GVSP wire format and frame reassembly (pure: packets in, frames out, no sockets).

A GigE Vision stream carries each image as one block: a leader packet (payload type, device
timestamp, pixel format, size), payload packets with consecutive packet ids, and a trailer.
The standard header is 8 bytes (status, 16-bit block id, packet format, 24-bit packet id); the
extended-id header of GigE Vision 2.0 is 20 bytes (64-bit block id, 32-bit packet id).
``FrameAssembler`` writes payload straight into the frame buffer at ``(packet_id - 1) *
packet_data_bytes``, marks which packets arrived, and emits the frame at its trailer - or,
when the trailer was lost, when the next block's leader arrives. Packet resend is not
requested: a frame with missing packets is emitted with its ``missing_packets`` count so the
consumer can drop it; block-id gaps (whole frames lost) are the consumer's business
(``frame_sequence.BlockIdTracker``).
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = [
    "GVSP_HEADER_BYTES",
    "GVSP_EXTENDED_HEADER_BYTES",
    "IP_UDP_HEADER_BYTES",
    "PacketFormat",
    "PixelFormat",
    "PIXEL_FORMATS",
    "pixel_format_by_name",
    "packet_data_bytes",
    "AssembledFrame",
    "AssemblerStats",
    "FrameAssembler",
]

GVSP_HEADER_BYTES = 8
GVSP_EXTENDED_HEADER_BYTES = 20
IP_UDP_HEADER_BYTES = 28  # IPv4 (20) + UDP (8): counted in the device's packet size
_PAYLOAD_TYPE_IMAGE = 0x0001
_LEADER = struct.Struct(">HHIIIIIIIHH")  # reserved, type, ts_hi, ts_lo, pf, w, h, ox, oy, px, py
_STD = struct.Struct(">HHI")
_EXT = struct.Struct(">HHIQI")


class PacketFormat(enum.IntEnum):
    LEADER = 1
    TRAILER = 2
    PAYLOAD = 3
    ALL_IN = 4


@dataclass(frozen=True, slots=True)
class PixelFormat:
    """A PFNC pixel format this driver can turn into a NumPy image."""

    name: str
    code: int
    bytes_per_pixel: int
    channels: int
    dtype: str  # NumPy dtype of one channel (GigE Vision multi-byte pixels are little-endian)


PIXEL_FORMATS: dict[int, PixelFormat] = {
    pf.code: pf
    for pf in (
        PixelFormat("Mono8", 0x01080001, 1, 1, "u1"),
        PixelFormat("Mono16", 0x01100007, 2, 1, "<u2"),
        PixelFormat("BayerGR8", 0x01080008, 1, 1, "u1"),
        PixelFormat("BayerRG8", 0x01080009, 1, 1, "u1"),
        PixelFormat("BayerGB8", 0x0108000A, 1, 1, "u1"),
        PixelFormat("BayerBG8", 0x0108000B, 1, 1, "u1"),
        PixelFormat("RGB8", 0x02180014, 3, 3, "u1"),
    )
}


def pixel_format_by_name(name: str) -> PixelFormat:
    for pf in PIXEL_FORMATS.values():
        if pf.name == name:
            return pf
    raise ValueError(
        f"pixel format {name!r} is not supported (have {[p.name for p in PIXEL_FORMATS.values()]})"
    )


def packet_data_bytes(packet_size_bytes: int, *, extended_ids: bool = False) -> int:
    """Image bytes per payload packet for the device's packet size (SCPS, IP/UDP included)."""
    header = GVSP_EXTENDED_HEADER_BYTES if extended_ids else GVSP_HEADER_BYTES
    n = packet_size_bytes - IP_UDP_HEADER_BYTES - header
    if n <= 0:
        raise ValueError(f"packet size {packet_size_bytes} B leaves no room for image data")
    return n


@dataclass(frozen=True, slots=True)
class AssembledFrame:
    """One reassembled image block."""

    block_id: int
    timestamp_ticks: int  # device timestamp from the leader
    pixel_format: int  # PFNC code
    width: int
    height: int
    padding_x: int
    data: npt.NDArray[np.uint8]  # the payload bytes
    expected_packets: int
    missing_packets: int  # payload packets that never arrived (plus 1 if the trailer is lost)
    t_rx_ns: int  # host time of the last packet of the block
    trailer_seen: bool

    @property
    def complete(self) -> bool:
        return self.missing_packets == 0 and self.trailer_seen

    def image(self) -> npt.NDArray[np.generic]:
        """The image as (height, width) or (height, width, channels), a view of ``data``."""
        pf = PIXEL_FORMATS.get(self.pixel_format)
        if pf is None:
            raise ValueError(f"pixel format 0x{self.pixel_format:08x} is not supported")
        row = self.width * pf.bytes_per_pixel + self.padding_x
        rows = self.data[: row * self.height].reshape(self.height, row)
        pixels = rows[:, : self.width * pf.bytes_per_pixel]
        img = np.ascontiguousarray(pixels).view(pf.dtype) if pf.dtype != "u1" else pixels
        return img.reshape(self.height, self.width, pf.channels) if pf.channels > 1 else img


@dataclass(slots=True)
class AssemblerStats:
    packets: int = 0
    bytes: int = 0
    leaders: int = 0
    trailers: int = 0
    frames_complete: int = 0
    frames_incomplete: int = 0
    missing_packets: int = 0
    orphan_packets: int = 0  # payload/trailer of a block whose leader was not seen
    duplicate_packets: int = 0
    malformed_packets: int = 0
    unsupported_payloads: int = 0


class _Block:
    __slots__ = (
        "block_id",
        "ts",
        "pf",
        "width",
        "height",
        "padding_x",
        "size",
        "buf",
        "mv",
        "received",
        "n_received",
        "n_packets",
    )

    def __init__(
        self, block_id: int, ts: int, pf: int, w: int, h: int, px: int, py: int, data_bytes: int
    ) -> None:
        bpp = PIXEL_FORMATS[pf].bytes_per_pixel if pf in PIXEL_FORMATS else 1
        self.block_id, self.ts, self.pf = block_id, ts, pf
        self.width, self.height, self.padding_x = w, h, px
        self.size = (w * bpp + px) * h + py
        self.buf = np.empty(self.size, dtype=np.uint8)
        self.mv = self.buf.data
        self.n_packets = -(-self.size // data_bytes)
        self.received = bytearray(self.n_packets + 1)
        self.n_received = 0


class FrameAssembler:
    """Packets of one stream channel in, frames out (see the module docstring)."""

    def __init__(self, packet_data_bytes: int, *, max_image_bytes: int = 64 << 20) -> None:
        if packet_data_bytes <= 0:
            raise ValueError(f"packet_data_bytes must be > 0, got {packet_data_bytes}")
        self.packet_data_bytes = packet_data_bytes
        self.max_image_bytes = max_image_bytes
        self.stats = AssemblerStats()
        self._block: _Block | None = None

    def push(self, packet: memoryview | bytes, t_rx_ns: int) -> list[AssembledFrame]:
        """Feed one datagram; return the frames it completes (usually none or one)."""
        st = self.stats
        n = len(packet)
        st.packets += 1
        st.bytes += n
        if n < GVSP_HEADER_BYTES:
            st.malformed_packets += 1
            return []
        status, bid16, fmt_pid = _STD.unpack_from(packet)
        fmt = fmt_pid >> 24
        if fmt & 0x80:  # extended ids
            if n < GVSP_EXTENDED_HEADER_BYTES:
                st.malformed_packets += 1
                return []
            _, _, fmt_word, block_id, packet_id = _EXT.unpack_from(packet)
            fmt = (fmt_word >> 24) & 0x0F
            hdr = GVSP_EXTENDED_HEADER_BYTES
        else:
            block_id, packet_id, fmt, hdr = bid16, fmt_pid & 0xFFFFFF, fmt & 0x0F, 8
        blk = self._block
        if fmt == PacketFormat.PAYLOAD:
            if blk is None or blk.block_id != block_id:
                st.orphan_packets += 1
                return []
            if not 1 <= packet_id <= blk.n_packets:
                st.malformed_packets += 1
                return []
            if blk.received[packet_id]:
                st.duplicate_packets += 1
                return []
            off = (packet_id - 1) * self.packet_data_bytes
            k = min(n - hdr, blk.size - off)
            if k <= 0:
                st.malformed_packets += 1
                return []
            blk.mv[off : off + k] = packet[hdr : hdr + k]
            blk.received[packet_id] = 1
            blk.n_received += 1
            return []
        if fmt == PacketFormat.LEADER or fmt == PacketFormat.ALL_IN:
            out = self._finish(t_rx_ns, trailer=False) if blk is not None else []
            if n < hdr + _LEADER.size:
                st.malformed_packets += 1
                return out
            _, ptype, ts_hi, ts_lo, pf, w, h, _, _, px, py = _LEADER.unpack_from(packet, hdr)
            if ptype & 0x3FFF != _PAYLOAD_TYPE_IMAGE:
                st.unsupported_payloads += 1
                return out
            bpp = PIXEL_FORMATS[pf].bytes_per_pixel if pf in PIXEL_FORMATS else 1
            size = (w * bpp + px) * h + py
            if w == 0 or h == 0 or size > self.max_image_bytes:
                st.malformed_packets += 1
                return out
            st.leaders += 1
            self._block = _Block(
                block_id, (ts_hi << 32) | ts_lo, pf, w, h, px, py, self.packet_data_bytes
            )
            if fmt == PacketFormat.ALL_IN:
                blk = self._block
                k = min(n - hdr - _LEADER.size, blk.size)
                blk.mv[:k] = packet[hdr + _LEADER.size : hdr + _LEADER.size + k]
                blk.received[1 : blk.n_packets + 1] = b"\x01" * blk.n_packets
                blk.n_received = blk.n_packets if k == blk.size else 0
                out.extend(self._finish(t_rx_ns, trailer=True))
            return out
        if fmt == PacketFormat.TRAILER:
            if blk is None or blk.block_id != block_id:
                st.orphan_packets += 1
                return []
            st.trailers += 1
            return self._finish(t_rx_ns, trailer=True)
        st.unsupported_payloads += 1
        return []

    def flush(self, t_rx_ns: int) -> list[AssembledFrame]:
        """Emit the block in progress (its trailer will not come, e.g. at stream stop)."""
        return self._finish(t_rx_ns, trailer=False) if self._block is not None else []

    def _finish(self, t_rx_ns: int, *, trailer: bool) -> list[AssembledFrame]:
        blk = self._block
        assert blk is not None
        self._block = None
        missing = blk.n_packets - blk.n_received + (0 if trailer else 1)
        st = self.stats
        if missing:
            st.frames_incomplete += 1
            st.missing_packets += missing
        else:
            st.frames_complete += 1
        return [
            AssembledFrame(
                block_id=blk.block_id,
                timestamp_ticks=blk.ts,
                pixel_format=blk.pf,
                width=blk.width,
                height=blk.height,
                padding_x=blk.padding_x,
                data=blk.buf,
                expected_packets=blk.n_packets,
                missing_packets=missing,
                t_rx_ns=t_rx_ns,
                trailer_seen=trailer,
            )
        ]

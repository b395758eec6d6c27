"""GVCP wire format: GigE Vision control-protocol packets, bootstrap registers and XML URLs.

Pure encoding and decoding, no sockets. GVCP runs over UDP port 3956. A command is an 8-byte
header (key 0x42, flags, command, payload length, request id) plus a big-endian payload; the
device answers with an acknowledge (status, answer, payload length, ack id). The commands used
here are DISCOVERY, READREG, WRITEREG, READMEM, WRITEMEM and the device's PENDING_ACK. The
bootstrap registers are the fixed addresses every GigE Vision device implements (version,
identity, first XML URL, heartbeat timeout, timestamp tick frequency, control-channel
privilege, stream-channel 0 destination and packet size).
"""

from __future__ import annotations

import enum
import io
import ipaddress
import struct
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

__all__ = [
    "GVCP_PORT",
    "GVCP_KEY",
    "FLAG_ACK_REQUIRED",
    "FLAG_DISCOVERY_BROADCAST_ACK",
    "READMEM_MAX_BYTES",
    "GvcpCommand",
    "GvcpStatus",
    "Bootstrap",
    "CCP_EXCLUSIVE",
    "CCP_CONTROL",
    "GigEError",
    "GvcpProtocolError",
    "GvcpAck",
    "DeviceInfo",
    "XmlLocation",
    "encode_command",
    "decode_ack",
    "encode_readreg",
    "decode_readreg_ack",
    "encode_writereg",
    "encode_readmem",
    "decode_readmem_ack",
    "encode_writemem",
    "decode_pending_ack",
    "decode_discovery_ack",
    "parse_xml_url",
    "unpack_xml",
    "ipv4_to_int",
    "int_to_ipv4",
]

GVCP_PORT = 3956
GVCP_KEY = 0x42
FLAG_ACK_REQUIRED = 0x01
FLAG_DISCOVERY_BROADCAST_ACK = 0x10
READMEM_MAX_BYTES = 536  # largest READMEM/WRITEMEM data block that fits a 576-byte datagram
_HEADER = struct.Struct(">BBHHH")
_ACK_HEADER = struct.Struct(">HHHH")
_DISCOVERY_ACK_BYTES = 248


class GvcpCommand(enum.IntEnum):
    DISCOVERY = 0x0002
    DISCOVERY_ACK = 0x0003
    FORCEIP = 0x0004
    FORCEIP_ACK = 0x0005
    PACKETRESEND = 0x0040
    READREG = 0x0080
    READREG_ACK = 0x0081
    WRITEREG = 0x0082
    WRITEREG_ACK = 0x0083
    READMEM = 0x0084
    READMEM_ACK = 0x0085
    WRITEMEM = 0x0086
    WRITEMEM_ACK = 0x0087
    PENDING_ACK = 0x0089


class GvcpStatus(enum.IntEnum):
    SUCCESS = 0x0000
    PACKET_RESEND = 0x0100
    NOT_IMPLEMENTED = 0x8001
    INVALID_PARAMETER = 0x8002
    INVALID_ADDRESS = 0x8003
    WRITE_PROTECT = 0x8004
    BAD_ALIGNMENT = 0x8005
    ACCESS_DENIED = 0x8006
    BUSY = 0x8007
    LOCAL_PROBLEM = 0x8008
    MSG_MISMATCH = 0x8009
    INVALID_PROTOCOL = 0x800A
    NO_MSG = 0x800B
    PACKET_UNAVAILABLE = 0x800C
    DATA_OVERRUN = 0x800D
    INVALID_HEADER = 0x800E
    WRONG_CONFIG = 0x800F
    ERROR = 0x8FFF


class Bootstrap(enum.IntEnum):
    """Bootstrap register addresses (GigE Vision 2.x, chapter 28)."""

    VERSION = 0x0000
    DEVICE_MODE = 0x0004
    MAC_HIGH = 0x0008
    MAC_LOW = 0x000C
    CURRENT_IP = 0x0024
    MANUFACTURER_NAME = 0x0048
    MODEL_NAME = 0x0068
    DEVICE_VERSION = 0x0088
    MANUFACTURER_INFO = 0x00A8
    SERIAL_NUMBER = 0x00D8
    USER_NAME = 0x00E8
    FIRST_URL = 0x0200
    SECOND_URL = 0x0400
    N_STREAM_CHANNELS = 0x0904
    GVCP_CAPABILITY = 0x0934
    HEARTBEAT_TIMEOUT = 0x0938
    TICK_FREQUENCY_HIGH = 0x093C
    TICK_FREQUENCY_LOW = 0x0940
    TIMESTAMP_CONTROL = 0x0944
    TIMESTAMP_VALUE_HIGH = 0x0948
    TIMESTAMP_VALUE_LOW = 0x094C
    CCP = 0x0A00
    SCP0_HOST_PORT = 0x0D00
    SCPS0_PACKET_SIZE = 0x0D04
    SCPD0_PACKET_DELAY = 0x0D08
    SCDA0_DESTINATION = 0x0D18
    SCSP0_SOURCE_PORT = 0x0D1C


CCP_EXCLUSIVE = 0x1  # exclusive access: no other application may even read
CCP_CONTROL = 0x2  # control access: others may monitor
URL_REGISTER_BYTES = 512


class GigEError(Exception):
    """Base class of GigE Vision failures (device errors, lost links, time-outs)."""


class GvcpProtocolError(GigEError, ValueError):
    """A GVCP packet or bootstrap string is malformed."""


@dataclass(frozen=True, slots=True)
class GvcpAck:
    status: int
    answer: int
    ack_id: int
    payload: bytes

    @property
    def status_name(self) -> str:
        try:
            return GvcpStatus(self.status).name
        except ValueError:
            return f"0x{self.status:04x}"


@dataclass(frozen=True, slots=True)
class DeviceInfo:
    """What a DISCOVERY acknowledge tells about a device."""

    ip: str
    mac: str
    spec_version: tuple[int, int]
    manufacturer: str
    model: str
    device_version: str
    serial: str
    user_name: str
    subnet_mask: str
    gateway: str

    @property
    def device_id(self) -> str:
        """Identifier in Aravis' style: manufacturer-model-serial."""
        return f"{self.manufacturer}-{self.model}-{self.serial}"


@dataclass(frozen=True, slots=True)
class XmlLocation:
    """The parsed first-URL register: where the GenICam description lives."""

    scheme: str  # "local", "file" or "http"
    filename: str
    address: int = 0
    length: int = 0


def ipv4_to_int(ip: str) -> int:
    try:
        return int(ipaddress.IPv4Address(ip))
    except ValueError as exc:
        raise GvcpProtocolError(f"not an IPv4 address: {ip!r}") from exc


def int_to_ipv4(value: int) -> str:
    return str(ipaddress.IPv4Address(value & 0xFFFFFFFF))


def encode_command(
    command: int, req_id: int, payload: bytes = b"", *, flags: int = FLAG_ACK_REQUIRED
) -> bytes:
    """A GVCP command packet; ``req_id`` must be 1..65535 (0 is reserved)."""
    if not 1 <= req_id <= 0xFFFF:
        raise GvcpProtocolError(f"GVCP request id must be in 1..65535, got {req_id}")
    if len(payload) % 4 or len(payload) > 0xFFFF:
        raise GvcpProtocolError(f"GVCP payload length {len(payload)} is not a multiple of 4")
    return _HEADER.pack(GVCP_KEY, flags & 0xFF, command, len(payload), req_id) + payload


def decode_ack(data: bytes) -> GvcpAck:
    """Decode an acknowledge; raises GvcpProtocolError when it is truncated."""
    if len(data) < _ACK_HEADER.size:
        raise GvcpProtocolError(f"GVCP acknowledge of {len(data)} bytes is shorter than 8")
    status, answer, length, ack_id = _ACK_HEADER.unpack_from(data)
    payload = bytes(data[8 : 8 + length])
    if len(payload) < length:
        raise GvcpProtocolError(
            f"GVCP acknowledge announces {length} payload bytes but carries {len(payload)}"
        )
    return GvcpAck(status, answer, ack_id, payload)


def encode_readreg(addresses: Sequence[int]) -> bytes:
    if not addresses:
        raise GvcpProtocolError("READREG needs at least one address")
    for a in addresses:
        _check_aligned(a)
    return struct.pack(f">{len(addresses)}I", *addresses)


def decode_readreg_ack(payload: bytes, count: int) -> list[int]:
    if len(payload) < 4 * count:
        raise GvcpProtocolError(f"READREG acknowledge has {len(payload)} bytes for {count} values")
    return list(struct.unpack_from(f">{count}I", payload))


def encode_writereg(pairs: Iterable[tuple[int, int]]) -> bytes:
    out = bytearray()
    for address, value in pairs:
        _check_aligned(address)
        out += struct.pack(">II", address, value & 0xFFFFFFFF)
    if not out:
        raise GvcpProtocolError("WRITEREG needs at least one (address, value) pair")
    return bytes(out)


def encode_readmem(address: int, count: int) -> bytes:
    _check_aligned(address)
    if count <= 0 or count % 4 or count > READMEM_MAX_BYTES:
        raise GvcpProtocolError(
            f"READMEM count must be a positive multiple of 4 up to {READMEM_MAX_BYTES}, got {count}"
        )
    return struct.pack(">IHH", address, 0, count)


def decode_readmem_ack(payload: bytes, address: int, count: int) -> bytes:
    if len(payload) < 4 + count:
        raise GvcpProtocolError(
            f"READMEM acknowledge carries {len(payload) - 4} data bytes, expected {count}"
        )
    (echo,) = struct.unpack_from(">I", payload)
    if echo != address:
        raise GvcpProtocolError(f"READMEM acknowledge for 0x{echo:x}, asked 0x{address:x}")
    return payload[4 : 4 + count]


def encode_writemem(address: int, data: bytes) -> bytes:
    _check_aligned(address)
    if not data or len(data) % 4 or len(data) > READMEM_MAX_BYTES:
        raise GvcpProtocolError(
            f"WRITEMEM data must be a multiple of 4 bytes up to {READMEM_MAX_BYTES}, "
            f"got {len(data)}"
        )
    return struct.pack(">I", address) + data


def decode_pending_ack(payload: bytes) -> float:
    """The extra wait a PENDING_ACK announces, in seconds."""
    if len(payload) < 4:
        raise GvcpProtocolError("PENDING_ACK payload shorter than 4 bytes")
    (ms,) = struct.unpack_from(">H", payload, 2)
    return float(ms) / 1000.0


def _cstr(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("latin-1").strip()


def decode_discovery_ack(payload: bytes) -> DeviceInfo:
    """Decode the 248-byte DISCOVERY acknowledge payload."""
    if len(payload) < _DISCOVERY_ACK_BYTES:
        raise GvcpProtocolError(
            f"DISCOVERY acknowledge has {len(payload)} bytes, expected {_DISCOVERY_ACK_BYTES}"
        )
    major, minor = struct.unpack_from(">HH", payload, 0)
    mac_high, mac_low = struct.unpack_from(">HI", payload, 10)
    mac_int = (mac_high << 32) | mac_low
    mac = ":".join(f"{(mac_int >> s) & 0xFF:02x}" for s in range(40, -8, -8))
    (ip, mask, gw) = (struct.unpack_from(">I", payload, o)[0] for o in (36, 52, 68))
    return DeviceInfo(
        ip=int_to_ipv4(ip),
        mac=mac,
        spec_version=(major, minor),
        manufacturer=_cstr(payload[72:104]),
        model=_cstr(payload[104:136]),
        device_version=_cstr(payload[136:168]),
        serial=_cstr(payload[216:232]),
        user_name=_cstr(payload[232:248]),
        subnet_mask=int_to_ipv4(mask),
        gateway=int_to_ipv4(gw),
    )


def parse_xml_url(raw: bytes | str) -> XmlLocation:
    """Parse the first-URL register: ``Local:name.xml;ADDR;LEN`` (hex), ``File:`` or ``http://``.

    Accepts the raw 512-byte register (NUL padded) or a string.
    """
    text = _cstr(raw) if isinstance(raw, bytes) else raw.strip()
    if not text:
        raise GvcpProtocolError("the XML URL register is empty")
    scheme, sep, rest = text.partition(":")
    if not sep:
        raise GvcpProtocolError(f"XML URL without a scheme: {text!r}")
    scheme = scheme.lower()
    if scheme == "local":
        rest = rest.split("?", 1)[0]  # drop an optional ?SchemaVersion= suffix
        parts = rest.split(";")
        if len(parts) != 3:
            raise GvcpProtocolError(f"local XML URL needs name;address;length: {text!r}")
        try:
            address, length = int(parts[1], 16), int(parts[2], 16)
        except ValueError as exc:
            raise GvcpProtocolError(f"local XML URL with bad hex numbers: {text!r}") from exc
        if length <= 0:
            raise GvcpProtocolError(f"local XML URL with length {length}: {text!r}")
        return XmlLocation("local", parts[0].lstrip("/"), address, length)
    if scheme in ("file", "http", "https"):
        return XmlLocation(scheme, rest.lstrip("/") if scheme == "file" else text)
    raise GvcpProtocolError(f"unknown XML URL scheme {scheme!r} in {text!r}")


def unpack_xml(filename: str, data: bytes) -> bytes:
    """The GenICam XML text from the file read off the device (zipped when ``*.zip``)."""
    if filename.lower().endswith(".zip"):
        try:
            with zipfile.ZipFile(io.BytesIO(data)) as zf:
                names = [n for n in zf.namelist() if n.lower().endswith(".xml")]
                if not names:
                    raise GvcpProtocolError(f"{filename}: the archive holds no .xml file")
                return zf.read(names[0])
        except zipfile.BadZipFile as exc:
            raise GvcpProtocolError(f"{filename}: not a zip archive ({exc})") from exc
    return data.rstrip(b"\0")


def _check_aligned(address: int) -> None:
    if address < 0 or address > 0xFFFFFFFF or address % 4:
        raise GvcpProtocolError(f"GVCP address 0x{address:x} is not a 32-bit aligned address")

"""Pure-core tests of the GigE Vision wire formats, GenICam formulas and node map, GVSP."""

from __future__ import annotations

import io
import struct
import zipfile

import numpy as np
import pytest

from usm_autonomy.drivers.gige.genicam import GenICamError, NodeMap
from usm_autonomy.drivers.gige.genicam_formula import Formula, FormulaError
from usm_autonomy.drivers.gige.gvcp_codec import (
    GvcpCommand,
    GvcpProtocolError,
    decode_ack,
    decode_discovery_ack,
    decode_pending_ack,
    decode_readmem_ack,
    decode_readreg_ack,
    encode_command,
    encode_readmem,
    encode_readreg,
    encode_writereg,
    parse_xml_url,
    unpack_xml,
)
from usm_autonomy.drivers.gige.gvsp import (
    FrameAssembler,
    pixel_format_by_name,
)
from usm_autonomy.drivers.gige.gvsp import (
    packet_data_bytes as data_bytes_for,
)

# -- GVCP codec ------------------------------------------------------------------------------


def test_command_header_and_payloads() -> None:
    pkt = encode_command(GvcpCommand.READREG, 7, encode_readreg([0x0A00, 0x0938]))
    assert pkt[:8] == bytes([0x42, 0x01, 0x00, 0x80, 0x00, 0x08, 0x00, 0x07])
    assert struct.unpack(">II", pkt[8:]) == (0x0A00, 0x0938)
    assert encode_writereg([(0x0D18, 0x7F000001)]) == struct.pack(">II", 0x0D18, 0x7F000001)
    assert encode_readmem(0x200, 512) == struct.pack(">IHH", 0x200, 0, 512)
    with pytest.raises(GvcpProtocolError, match="request id"):
        encode_command(GvcpCommand.READREG, 0)
    with pytest.raises(GvcpProtocolError, match="aligned"):
        encode_readreg([0x0A01])
    with pytest.raises(GvcpProtocolError, match="multiple of 4"):
        encode_readmem(0x200, 6)


def test_acknowledge_decoding_and_truncation() -> None:
    ack = decode_ack(struct.pack(">HHHHI", 0, 0x81, 4, 9, 0xDEADBEEF))
    assert (ack.status, ack.answer, ack.ack_id) == (0, 0x81, 9)
    assert decode_readreg_ack(ack.payload, 1) == [0xDEADBEEF]
    assert decode_ack(struct.pack(">HHHH", 0x8006, 0x83, 0, 3)).status_name == "ACCESS_DENIED"
    with pytest.raises(GvcpProtocolError, match="shorter than 8"):
        decode_ack(b"\x00\x00\x00")
    with pytest.raises(GvcpProtocolError, match="announces 8"):
        decode_ack(struct.pack(">HHHHI", 0, 0x81, 8, 9, 1))
    with pytest.raises(GvcpProtocolError, match="2 values"):
        decode_readreg_ack(ack.payload, 2)
    mem = struct.pack(">I", 0x200) + b"abcd"
    assert decode_readmem_ack(mem, 0x200, 4) == b"abcd"
    with pytest.raises(GvcpProtocolError, match="asked 0x204"):
        decode_readmem_ack(mem, 0x204, 4)
    assert decode_pending_ack(struct.pack(">HH", 0, 250)) == pytest.approx(0.25)


def test_discovery_acknowledge_fields() -> None:
    p = bytearray(248)
    struct.pack_into(">HH", p, 0, 2, 1)
    struct.pack_into(">HI", p, 10, 0x0011, 0x22334455)
    struct.pack_into(">I", p, 36, 0xC0A80A0B)
    struct.pack_into(">I", p, 52, 0xFFFFFF00)
    p[72:78] = b"FLIR\0\0"
    p[104:116] = b"Blackfly BFL"
    p[216:224] = b"17123456"
    info = decode_discovery_ack(bytes(p))
    assert info.ip == "192.168.10.11" and info.subnet_mask == "255.255.255.0"
    assert info.mac == "00:11:22:33:44:55" and info.spec_version == (2, 1)
    assert info.device_id == "FLIR-Blackfly BFL-17123456"
    with pytest.raises(GvcpProtocolError, match="248"):
        decode_discovery_ack(bytes(100))


def test_xml_url_forms_and_zipped_xml() -> None:
    loc = parse_xml_url(b"Local:arv-fake-camera.xml;10000;3e67\0\0\0")
    assert (loc.scheme, loc.filename, loc.address, loc.length) == (
        "local",
        "arv-fake-camera.xml",
        0x10000,
        0x3E67,
    )
    assert parse_xml_url("local:cam.zip;A0000;1F00?SchemaVersion=1.1.0").length == 0x1F00
    assert parse_xml_url("File:///opt/cam.xml").scheme == "file"
    for bad, msg in (("", "empty"), ("cam.xml", "scheme"), ("Local:cam.xml;zz;10", "hex")):
        with pytest.raises(GvcpProtocolError, match=msg):
            parse_xml_url(bad)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("camera.xml", "<RegisterDescription/>")
    assert unpack_xml("cam.zip", buf.getvalue()) == b"<RegisterDescription/>"
    assert unpack_xml("cam.xml", b"<x/>\0\0") == b"<x/>"
    with pytest.raises(GvcpProtocolError, match="not a zip"):
        unpack_xml("cam.zip", b"plain text")


# -- GenICam formulas ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "env", "integer", "expected"),
    [
        (
            "WIDTH * HEIGHT * ((PIXELFORMAT>>16)&0xFF) / 8",
            {"WIDTH": 644, "HEIGHT": 482, "PIXELFORMAT": 0x01080001},
            True,
            310408,
        ),  # fmt: skip
        ("(1000000 / FROM)", {"FROM": 20.0}, False, 50000.0),
        ("2 ** 3 ** 2", {}, True, 512),  # right-associative power
        ("1 + 2 * 3 - 4 / 2", {}, False, 5.0),
        ("-7 / 2", {}, True, -3),  # C division truncates toward zero
        ("-7 % 3", {}, True, -1),
        ("X = 1 ? 10 : 20", {"X": 1}, True, 10),
        ("X = 1 ? 10 : 20", {"X": 2}, True, 20),
        ("(A > 1) && (B <> 0) || !C", {"A": 2, "B": 0, "C": 0}, True, 1),
        ("~0 & 0xF", {}, True, 15),
        ("ROUND(PI * 2, 2) + SGN(-3) + ABS(-1)", {}, False, 6.28),
        ("TRUNC(2.7) + FLOOR(-0.5) + CEIL(0.2)", {}, False, 2.0),
        ("E", {"E": 4}, True, 4),  # a declared variable shadows the constant
    ],
)
def test_formula_evaluation(
    text: str, env: dict[str, float], integer: bool, expected: float
) -> None:
    f = Formula.parse(text, integer=integer, declared=frozenset(env))
    assert f.evaluate(env) == pytest.approx(expected)


def test_formula_errors_name_the_problem() -> None:
    with pytest.raises(FormulaError, match="unexpected"):
        Formula.parse("1 +")
    with pytest.raises(FormulaError, match="unknown function"):
        Formula.parse("FOO(1)")
    with pytest.raises(FormulaError, match="expected"):
        Formula.parse("(1 + 2")
    with pytest.raises(FormulaError, match="character"):
        Formula.parse("1 $ 2")
    with pytest.raises(FormulaError, match="division by zero"):
        Formula.parse("1 / X", integer=True).evaluate({"X": 0})
    with pytest.raises(FormulaError, match="no value"):
        Formula.parse("Y + 1").evaluate({})


# -- GenICam node map over an in-memory register space ---------------------------------------

XML = """<?xml version="1.0"?>
<RegisterDescription xmlns="http://www.genicam.org/GenApi/Version_1_0">
  <Integer Name="Width"><pValue>WidthReg</pValue><Min>8</Min><Max>1024</Max><Inc>4</Inc></Integer>
  <IntReg Name="WidthReg"><Address>0x100</Address><Length>4</Length><AccessMode>RW</AccessMode>
    <pPort>Device</pPort><Sign>Unsigned</Sign><Endianess>BigEndian</Endianess></IntReg>
  <IntReg Name="LittleReg"><Address>0x104</Address><Length>2</Length><AccessMode>RW</AccessMode>
    <pPort>Device</pPort><Sign>Signed</Sign><Endianess>LittleEndian</Endianess></IntReg>
  <MaskedIntReg Name="Gain"><Address>0x108</Address><Length>4</Length><AccessMode>RW</AccessMode>
    <pPort>Device</pPort><LSB>23</LSB><MSB>16</MSB><Endianess>BigEndian</Endianess></MaskedIntReg>
  <Enumeration Name="TriggerSelector"><EnumEntry Name="FrameStart"><Value>0</Value></EnumEntry>
    <EnumEntry Name="AcquisitionStart"><Value>1</Value></EnumEntry>
    <pValue>SelectorInt</pValue></Enumeration>
  <Integer Name="SelectorInt"><Value>0</Value></Integer>
  <Enumeration Name="TriggerMode"><EnumEntry Name="Off"><Value>0</Value></EnumEntry>
    <EnumEntry Name="On"><Value>1</Value></EnumEntry><pValue>TriggerModeReg</pValue></Enumeration>
  <IntReg Name="TriggerModeReg"><Address>0x300</Address><pIndex Offset="0x20">SelectorInt</pIndex>
    <Length>4</Length><AccessMode>RW</AccessMode><pPort>Device</pPort>
    <Endianess>BigEndian</Endianess></IntReg>
  <Float Name="AcquisitionFrameRate"><pValue>RateConv</pValue></Float>
  <Converter Name="RateConv"><FormulaTo>(1000000 / FROM)</FormulaTo>
    <FormulaFrom>(1000000 / TO)</FormulaFrom><pValue>PeriodReg</pValue></Converter>
  <IntReg Name="PeriodReg"><Address>0x138</Address><Length>4</Length><AccessMode>RW</AccessMode>
    <pPort>Device</pPort><Endianess>BigEndian</Endianess></IntReg>
  <IntSwissKnife Name="PayloadSize"><pVariable Name="W">Width</pVariable>
    <Constant Name="H">10</Constant><Formula>W * H</Formula></IntSwissKnife>
  <FloatReg Name="Temperature"><Address>0x10C</Address><Length>4</Length><AccessMode>RO</AccessMode>
    <pPort>Device</pPort><Endianess>BigEndian</Endianess></FloatReg>
  <Command Name="AcquisitionStart"><pValue>AcqReg</pValue><CommandValue>1</CommandValue></Command>
  <IntReg Name="AcqReg"><Address>0x124</Address><Length>4</Length><AccessMode>WO</AccessMode>
    <pPort>Device</pPort><Endianess>BigEndian</Endianess></IntReg>
  <Boolean Name="Test"><pValue>WidthReg</pValue><OnValue>321</OnValue><OffValue>123</OffValue>
  </Boolean>
  <Group Comment="strings">
    <StringReg Name="DeviceUserID"><Address>0x200</Address><Length>16</Length>
      <AccessMode>RW</AccessMode><pPort>Device</pPort></StringReg>
  </Group>
  <Port Name="Device"/>
</RegisterDescription>
"""


class MemoryPort:
    """A 4 KiB register space in memory (the device side of the port)."""

    def __init__(self) -> None:
        self.mem = bytearray(4096)
        self.writes: list[tuple[int, bytes]] = []

    async def read(self, address: int, length: int) -> bytes:
        return bytes(self.mem[address : address + length])

    async def write(self, address: int, data: bytes) -> None:
        self.mem[address : address + len(data)] = data
        self.writes.append((address, data))


async def test_node_map_reads_and_writes_through_registers() -> None:
    port = MemoryPort()
    nm = NodeMap.from_xml(XML, port)
    await nm.set("Width", 644)
    assert port.mem[0x100:0x104] == struct.pack(">I", 644)
    assert await nm.get("Width") == 644
    assert await nm.get("PayloadSize") == 6440
    port.mem[0x104:0x106] = (-2).to_bytes(2, "little", signed=True)
    assert await nm.get("LittleReg") == -2
    port.mem[0x108:0x10C] = bytes([0xAA, 0x00, 0xBB, 0xCC])
    await nm.set("Gain", 0x12)  # big-endian bit 0 is the MSB: bits 16..23 are the third byte
    assert port.mem[0x108:0x10C] == bytes([0xAA, 0x00, 0x12, 0xCC])
    assert await nm.get("Gain") == 0x12
    await nm.set("TriggerMode", "On")
    assert port.mem[0x300:0x304] == struct.pack(">I", 1)
    await nm.set("TriggerSelector", "AcquisitionStart")  # selector moves the register by 0x20
    await nm.set("TriggerMode", "On")
    assert port.mem[0x320:0x324] == struct.pack(">I", 1)
    assert await nm.get("TriggerSelector") == "AcquisitionStart"
    await nm.set("AcquisitionFrameRate", 20.0)
    assert port.mem[0x138:0x13C] == struct.pack(">I", 50000)
    assert await nm.get("AcquisitionFrameRate") == pytest.approx(20.0)
    port.mem[0x10C:0x110] = struct.pack(">f", 36.5)
    assert await nm.get("Temperature") == pytest.approx(36.5)
    await nm.execute("AcquisitionStart")
    assert port.writes[-1] == (0x124, struct.pack(">I", 1))
    await nm.set("Test", True)
    assert await nm.get("Width") == 321 and await nm.get("Test") is True
    await nm.set("DeviceUserID", "left")
    assert await nm.get("DeviceUserID") == "left"
    assert "Width" in nm.features() and nm.kind("Gain") == "MaskedIntReg"


async def test_node_map_refuses_bad_values_by_name() -> None:
    nm = NodeMap.from_xml(XML, MemoryPort())
    with pytest.raises(GenICamError, match=r"Width: 2000 is outside \[8.0, 1024.0\]"):
        await nm.set("Width", 2000)
    with pytest.raises(GenICamError, match=r"Width: 10 is not 8 \+ k \* 4"):
        await nm.set("Width", 10)
    with pytest.raises(GenICamError, match="no entry 'Sometimes'"):
        await nm.set("TriggerMode", "Sometimes")
    with pytest.raises(GenICamError, match="Temperature is read-only"):
        await nm.set("Temperature", 1.0)
    with pytest.raises(GenICamError, match="no feature 'Height'"):
        await nm.get("Height")
    with pytest.raises(GenICamError, match="Gain: 300 does not fit a 8-bit field"):
        await nm.set("Gain", 300)
    with pytest.raises(GenICamError, match="needs a number"):
        await nm.set("Width", "wide")
    with pytest.raises(GenICamError, match="does not parse"):
        NodeMap.from_xml("<RegisterDescription>", MemoryPort())
    with pytest.raises(GenICamError, match="not RegisterDescription"):
        NodeMap.from_xml("<Other/>", MemoryPort())


# -- GVSP reassembly ------------------------------------------------------------------------

MONO8 = 0x01080001


def leader(block: int, w: int, h: int, ts: int = 123456789) -> bytes:
    return struct.pack(">HHI", 0, block, (1 << 24) | 0) + struct.pack(
        ">HHIIIIIIIHH", 0, 1, ts >> 32, ts & 0xFFFFFFFF, MONO8, w, h, 0, 0, 0, 0
    )


def payload(block: int, pid: int, data: bytes) -> bytes:
    return struct.pack(">HHI", 0, block, (3 << 24) | pid) + data


def trailer(block: int, pid: int) -> bytes:
    return struct.pack(">HHI", 0, block, (2 << 24) | pid) + struct.pack(">HHI", 0, 1, 0)


def frame_packets(block: int, img: np.ndarray, chunk: int) -> list[bytes]:
    raw = img.tobytes()
    parts = [raw[i : i + chunk] for i in range(0, len(raw), chunk)]
    h, w = img.shape
    return (
        [leader(block, w, h)]
        + [payload(block, i + 1, p) for i, p in enumerate(parts)]
        + [trailer(block, len(parts) + 1)]
    )


def test_assembler_rebuilds_an_image() -> None:
    img = np.arange(48 * 64, dtype=np.uint32).astype(np.uint8).reshape(48, 64)
    asm = FrameAssembler(1000)
    out = []
    for i, pkt in enumerate(frame_packets(7, img, 1000)):
        out += asm.push(pkt, i)
    assert len(out) == 1
    f = out[0]
    assert f.complete and f.block_id == 7 and f.timestamp_ticks == 123456789
    assert f.expected_packets == 4 and f.t_rx_ns == 5
    np.testing.assert_array_equal(f.image(), img)
    assert asm.stats.frames_complete == 1 and asm.stats.missing_packets == 0


def test_assembler_reports_missing_packets_and_lost_trailers() -> None:
    img = np.ones((10, 100), dtype=np.uint8)
    asm = FrameAssembler(300)
    pkts = frame_packets(1, img, 300)
    del pkts[2]  # payload packet 2 lost
    out = [f for p in pkts for f in asm.push(p, 0)]
    assert len(out) == 1 and out[0].missing_packets == 1 and not out[0].complete
    # block 2 loses its trailer: it is emitted when block 3's leader arrives
    pkts2 = frame_packets(2, img, 300)[:-1]
    assert [f for p in pkts2 for f in asm.push(p, 0)] == []
    out3 = [f for p in frame_packets(3, img, 300) for f in asm.push(p, 0)]
    assert [(f.block_id, f.missing_packets, f.trailer_seen) for f in out3] == [
        (2, 1, False),
        (3, 0, True),
    ]
    assert asm.push(payload(9, 1, b"x" * 300), 0) == []  # no leader for block 9
    assert asm.push(b"\x00\x01", 0) == []  # too short
    st = asm.stats
    assert (st.orphan_packets, st.malformed_packets, st.frames_incomplete) == (1, 1, 2)


def test_assembler_extended_ids_and_duplicates() -> None:
    img = np.full((4, 50), 9, dtype=np.uint8)
    asm = FrameAssembler(100)
    block = 1 << 40

    def ext(fmt: int, pid: int, body: bytes) -> bytes:
        return struct.pack(">HHIQI", 0, 0, ((0x80 | fmt) << 24), block, pid) + body

    lead = struct.pack(">HHIIIIIIIHH", 0, 1, 0, 42, MONO8, 50, 4, 0, 0, 0, 0)
    raw = img.tobytes()
    pkts = [ext(1, 0, lead), ext(3, 1, raw[:100]), ext(3, 1, raw[:100]), ext(3, 2, raw[100:])]
    out = [f for p in [*pkts, ext(2, 3, struct.pack(">HHI", 0, 1, 4))] for f in asm.push(p, 0)]
    assert len(out) == 1 and out[0].block_id == block and out[0].complete
    np.testing.assert_array_equal(out[0].image(), img)
    assert asm.stats.duplicate_packets == 1


def test_pixel_formats_and_packet_sizes() -> None:
    assert pixel_format_by_name("Mono16").bytes_per_pixel == 2
    with pytest.raises(ValueError, match="not supported"):
        pixel_format_by_name("YUV422")
    assert data_bytes_for(1400) == 1364  # what the fake camera puts in each payload packet
    assert data_bytes_for(9000, extended_ids=True) == 8952
    with pytest.raises(ValueError, match="no room"):
        data_bytes_for(30)

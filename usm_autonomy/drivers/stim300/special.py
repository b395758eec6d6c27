"""STIM300 special datagrams: Configuration, Part Number, Serial Number, Bias Trim, Extended Error.

The unit sends Part Number, Serial Number and Configuration (and optionally Bias Trim) in Init
mode after power-on or reset, and any of them on the normal-mode commands ``N``, ``I``, ``C``,
``T`` and ``E`` in place of the next normal datagram (reference sec. 1.2-1.5). Payloads here are
the bytes between the identifier and the CRC; framing and the CRC live in ``codec``.

Confidence: the Configuration layout is checked against the test vector (DS Table 5-16); the
Part Number nibble map (Table 5-14), the Serial Number BCD layout and the Bias Trim trailer
come from one public reading of the datasheet [1].
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from usm_autonomy.drivers.stim300.protocol import (
    ACC_LSB_G,
    SPECIAL_BYTES_BEFORE_CRC,
    AccUnit,
    GyroUnit,
    SpecialKind,
    Stim300Config,
    Stim300Error,
    normal_datagram_id,
)

__all__ = [
    "ConfigurationDatagram",
    "PartNumberDatagram",
    "SerialNumberDatagram",
    "BiasTrimDatagram",
    "ExtendedErrorDatagram",
    "SpecialDatagram",
    "decode_special_payload",
    "PART_NUMBER_ACC_RANGE_G",
]

_SAMPLE_RATES: dict[int, float | None] = {
    0: 125.0,
    1: 250.0,
    2: 500.0,
    3: 1000.0,
    4: 2000.0,
    5: None,
}
_BIT_RATES: dict[int, int | None] = {0: 374400, 1: 460800, 2: 921600, 3: 1843200, 15: None}
_PARITY = {0: "none", 1: "even", 2: "odd"}
_LP_FILTERS = {0: 16, 1: 33, 2: 66, 3: 131, 4: 262}
_ACC_RANGE_CODES = {0b0000: 10, 0b0011: 5, 0b0100: 30, 0b0110: 80, 0b0010: 2}
#: part-number prefix -> accelerometer range (DS sec. 12)
PART_NUMBER_ACC_RANGE_G = {"84458": 5, "84167": 10, "84461": 30, "84615": 80}


def _payload_len(kind: SpecialKind) -> int:
    return SPECIAL_BYTES_BEFORE_CRC[kind] - 1


def _check_len(payload: bytes, kind: SpecialKind) -> None:
    if len(payload) != _payload_len(kind):
        raise Stim300Error(
            f"{kind.value} payload must be {_payload_len(kind)} bytes, got {len(payload)}"
        )


def _inverse(table: dict[int, object], value: object, what: str) -> int:
    for code, v in table.items():
        if v == value:
            return code
    raise Stim300Error(f"{what} {value!r} cannot be encoded; one of {list(table.values())}")


def _filters(hi: int, lo: int) -> tuple[int | None, int | None, int | None]:
    """LP filter -3 dB frequencies of X (hi bits 6..4), Y (hi bits 2..0), Z (lo bits 6..4)."""
    return (
        _LP_FILTERS.get((hi >> 4) & 7),
        _LP_FILTERS.get(hi & 7),
        _LP_FILTERS.get((lo >> 4) & 7),
    )


def _axes(byte: int) -> tuple[bool, bool, bool]:
    return bool(byte & 0x40), bool(byte & 0x20), bool(byte & 0x10)


@dataclass(frozen=True, slots=True)
class ConfigurationDatagram:
    """Configuration datagram 0xBC/0xBD (DS Table 5-16, reference sec. 1.5)."""

    revision: str = "G"
    firmware_revision: int = 0
    sample_rate_hz: float | None = 125.0  # None: external trigger
    ext_in_datagram: bool = True  # byte 3 bit 4: AUX on AUX units, PPS on rev.31 units
    temperature_included: bool = True
    inclination_included: bool = True
    acceleration_included: bool = True
    crlf: bool = False
    bit_rate: int | None = 921600  # None: user-defined
    stop_bits: int = 1
    parity: str = "none"
    line_termination: bool = True
    gyro_axes: tuple[bool, bool, bool] = (True, True, True)
    gyro_unit_code: int = 0
    gyro_lp_filter_hz: tuple[int | None, int | None, int | None] = (262, 262, 262)
    gyro_g_compensation: int = 0
    acc_axes: tuple[bool, bool, bool] = (True, True, True)
    acc_unit_code: int = 0
    acc_lp_filter_hz: tuple[int | None, int | None, int | None] = (262, 262, 262)
    incl_axes: tuple[bool, bool, bool] = (True, True, True)
    incl_unit_code: int = 0
    incl_lp_filter_hz: tuple[int | None, int | None, int | None] = (262, 262, 262)
    pps_unit: int = 0
    pps_input: bool = False  # byte 14 bit 3: False = the unit has an AUX input
    acc_range_g: tuple[int, int, int] = (10, 10, 10)
    tov_3v3: bool = False
    tov_toggle_startup: bool = False
    bias_trim_at_startup: bool = False
    raw: bytes = field(default=b"", repr=False, compare=False)  # payload as received (bytes 1..21)

    @classmethod
    def from_payload(cls, payload: bytes) -> ConfigurationDatagram:
        _check_len(payload, SpecialKind.CONFIGURATION)
        b = bytes([0xBC]) + bytes(payload)  # index by datasheet byte number
        rate_code = b[3] >> 5
        if rate_code not in _SAMPLE_RATES:
            raise Stim300Error(f"configuration: reserved sample-rate code {rate_code}")
        parity_code = (b[4] >> 1) & 3
        ranges = []
        for nibble in (b[17] >> 4, b[17] & 0xF, b[18] >> 4):
            if nibble not in _ACC_RANGE_CODES:
                raise Stim300Error(f"configuration: unknown accelerometer range code {nibble:04b}")
            ranges.append(_ACC_RANGE_CODES[nibble])
        return cls(
            revision=chr(b[1]),
            firmware_revision=b[2],
            sample_rate_hz=_SAMPLE_RATES[rate_code],
            ext_in_datagram=bool(b[3] & 0x10),
            temperature_included=bool(b[3] & 0x08),
            inclination_included=bool(b[3] & 0x04),
            acceleration_included=bool(b[3] & 0x02),
            crlf=bool(b[3] & 0x01),
            bit_rate=_BIT_RATES.get(b[4] >> 4, None),
            stop_bits=2 if b[4] & 0x08 else 1,
            parity=_PARITY.get(parity_code, "reserved"),
            line_termination=bool(b[4] & 0x01),
            gyro_axes=_axes(b[5]),
            gyro_unit_code=b[5] & 0xF,
            gyro_lp_filter_hz=_filters(b[6], b[7]),
            gyro_g_compensation=b[7] & 0xF,
            acc_axes=_axes(b[8]),
            acc_unit_code=b[8] & 0xF,
            acc_lp_filter_hz=_filters(b[9], b[10]),
            incl_axes=_axes(b[11]),
            incl_unit_code=b[11] & 0xF,
            incl_lp_filter_hz=_filters(b[12], b[13]),
            pps_unit=b[13] & 0xF,
            pps_input=bool(b[14] & 0x08),
            acc_range_g=(ranges[0], ranges[1], ranges[2]),
            tov_3v3=bool(b[21] & 0x08),
            tov_toggle_startup=bool(b[21] & 0x04),
            bias_trim_at_startup=bool(b[21] & 0x02),
            raw=bytes(payload),
        )

    def to_payload(self) -> bytes:
        """The 21 payload bytes; bytes without a decoded meaning are taken from ``raw``."""
        n = _payload_len(SpecialKind.CONFIGURATION)
        b = bytearray(b"\x00") + (bytearray(self.raw) if self.raw else bytearray(n))
        if len(b) != n + 1:
            raise Stim300Error(f"configuration raw payload must be {n} bytes")
        if len(self.revision) != 1:
            raise Stim300Error(f"revision must be one character, got {self.revision!r}")
        b[1] = ord(self.revision)
        b[2] = self.firmware_revision & 0xFF
        b[3] = (
            (_inverse(dict(_SAMPLE_RATES), self.sample_rate_hz, "sample rate") << 5)
            | (0x10 * self.ext_in_datagram)
            | (0x08 * self.temperature_included)
            | (0x04 * self.inclination_included)
            | (0x02 * self.acceleration_included)
            | (0x01 * self.crlf)
        )
        b[4] = (
            (_inverse(dict(_BIT_RATES), self.bit_rate, "bit rate") << 4)
            | (0x08 * (self.stop_bits == 2))
            | (_inverse(dict(_PARITY), self.parity, "parity") << 1)
            | (0x01 * self.line_termination)
        )
        clusters = (
            (5, self.gyro_axes, self.gyro_unit_code, self.gyro_lp_filter_hz),
            (8, self.acc_axes, self.acc_unit_code, self.acc_lp_filter_hz),
            (11, self.incl_axes, self.incl_unit_code, self.incl_lp_filter_hz),
        )
        for pos, axes, unit, filt in clusters:
            b[pos] = (0x40 * axes[0]) | (0x20 * axes[1]) | (0x10 * axes[2]) | (unit & 0xF)
            fx, fy, fz = (_inverse(dict(_LP_FILTERS), f, "LP filter") for f in filt)
            b[pos + 1] = (fx << 4) | fy
            b[pos + 2] = (fz << 4) | (b[pos + 2] & 0x0F)
        b[7] = (b[7] & 0xF0) | (self.gyro_g_compensation & 0xF)
        b[13] = (b[13] & 0xF0) | (self.pps_unit & 0xF)
        b[14] = (b[14] & ~0x08 & 0xFF) | (0x08 * self.pps_input)
        rx, ry, rz = (_inverse(dict(_ACC_RANGE_CODES), r, "acc range") for r in self.acc_range_g)
        b[17] = (rx << 4) | ry
        b[18] = (rz << 4) | (b[18] & 0x0F)
        b[21] = (b[21] & 0xF1) | (0x08 * self.tov_3v3) | (0x04 * self.tov_toggle_startup)
        b[21] |= 0x02 * self.bias_trim_at_startup
        return bytes(b[1:])

    @property
    def ext_kind(self) -> str | None:
        """Which 24-bit block the normal datagram carries: "aux", "pps" or None."""
        if not self.ext_in_datagram:
            return None
        return "pps" if self.pps_input else "aux"

    @property
    def normal_datagram_id(self) -> int:
        """The identifier of the normal datagrams this configuration produces (0xAF on the rig)."""
        return normal_datagram_id(
            self.acceleration_included,
            self.inclination_included,
            self.temperature_included,
            self.ext_kind,
        )

    def to_config(self, aux_signed: bool = True) -> Stim300Config:
        """The decoding settings implied by this configuration."""
        try:
            acc_unit = AccUnit(self.acc_unit_code)
            incl_unit = AccUnit(self.incl_unit_code)
        except ValueError as exc:
            raise Stim300Error(f"configuration: unsupported acc/incl output unit: {exc}") from exc
        # Gyro codes 4-7 (VX) or 8-11 (rev.31) are the "delayed" variants of codes 0-3.
        if self.gyro_unit_code > 11:
            raise Stim300Error(f"configuration: unknown gyro output unit {self.gyro_unit_code}")
        return Stim300Config(
            gyro_unit=GyroUnit(self.gyro_unit_code & 3),
            gyro_delayed=self.gyro_unit_code >= 4,
            acc_unit=acc_unit,
            incl_unit=incl_unit,
            acc_range_g=self.acc_range_g,
            aux_signed=aux_signed,
            sample_rate_hz=self.sample_rate_hz,
            crlf=self.crlf,
            datagram_id=self.normal_datagram_id,
        )

    def summary(self) -> str:
        """One line: datagram, rate, range, line settings."""
        rate = "external trigger" if self.sample_rate_hz is None else f"{self.sample_rate_hz:g} Hz"
        bits = "user-defined" if self.bit_rate is None else f"{self.bit_rate}"
        try:
            did = f"0x{self.normal_datagram_id:02X}"
        except Stim300Error:
            did = "unknown"
        return (
            f"normal datagram {did}, {rate}, acc range {self.acc_range_g} g, "
            f"gyro unit {self.gyro_unit_code}, acc unit {self.acc_unit_code}, "
            f"{bits} bit/s, CR/LF {'on' if self.crlf else 'off'}, "
            f"{'PPS' if self.pps_input else 'AUX'} input, revision {self.revision}"
        )

    def replace(self, **changes: object) -> ConfigurationDatagram:
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]


def _nibble_char(n: int) -> str:
    return "0123456789ABCDEF"[n] if 0 <= n <= 15 else "?"


@dataclass(frozen=True, slots=True)
class PartNumberDatagram:
    """Part Number datagram 0xB1/0xB3: ``DDDDD-DDDDDD-DDDD`` and a revision character."""

    part_number: str
    revision: str
    raw: bytes = field(default=b"", repr=False, compare=False)

    @classmethod
    def from_payload(cls, payload: bytes) -> PartNumberDatagram:
        _check_len(payload, SpecialKind.PART_NUMBER)
        b = payload
        g1 = [b[0] & 0xF, b[1] >> 4, b[1] & 0xF, b[2] >> 4, b[2] & 0xF]
        g2 = [b[4] >> 4, b[4] & 0xF, b[5] >> 4, b[5] & 0xF, b[6] >> 4, b[6] & 0xF]
        # Table 5-14 builds digits 13 and 15 from two nibbles [1].
        g3 = [
            b[10] & 0xF,
            (b[8] >> 4) + ((b[10] >> 4) << 4),
            b[8] & 0xF,
            (b[9] >> 4) + ((b[9] & 0xF) << 4),
        ]
        text = "-".join("".join(_nibble_char(d) for d in g) for g in (g1, g2, g3))
        return cls(part_number=text, revision=chr(b[14]), raw=bytes(payload))

    def to_payload(self) -> bytes:
        groups = self.part_number.split("-")
        if [len(g) for g in groups] != [5, 6, 4] or len(self.revision) != 1:
            raise Stim300Error(
                f"part number must look like DDDDD-DDDDDD-DDDD, got {self.part_number!r}"
            )
        try:
            g1, g2, g3 = ([int(c, 16) for c in g] for g in groups)
        except ValueError as exc:
            raise Stim300Error(f"part number digits must be hex: {self.part_number!r}") from exc
        b = bytearray(15)
        b[0] = g1[0]
        b[1] = (g1[1] << 4) | g1[2]
        b[2] = (g1[3] << 4) | g1[4]
        b[3] = ord("-")
        b[4], b[5], b[6] = ((g2[k] << 4) | g2[k + 1] for k in (0, 2, 4))
        b[7] = ord("-")
        b[8] = (g3[1] << 4) | g3[2]
        b[9] = g3[3] << 4
        b[10] = g3[0]
        b[14] = ord(self.revision)
        return bytes(b)

    @property
    def acc_range_g(self) -> int | None:
        """Accelerometer range implied by the part-number prefix (DS sec. 12), if known."""
        return PART_NUMBER_ACC_RANGE_G.get(self.part_number[:5])


@dataclass(frozen=True, slots=True)
class SerialNumberDatagram:
    """Serial Number datagram 0xB5/0xB7: ASCII 'N' and 14 BCD digits [1]."""

    serial_number: str
    raw: bytes = field(default=b"", repr=False, compare=False)

    @classmethod
    def from_payload(cls, payload: bytes) -> SerialNumberDatagram:
        _check_len(payload, SpecialKind.SERIAL_NUMBER)
        if payload[0] != ord("N"):
            raise Stim300Error(f"serial number must start with 'N', got 0x{payload[0]:02X}")
        digits = "".join(_nibble_char(b >> 4) + _nibble_char(b & 0xF) for b in payload[1:8])
        return cls(serial_number="N" + digits, raw=bytes(payload))

    def to_payload(self) -> bytes:
        s = self.serial_number
        if len(s) != 15 or s[0] != "N" or not s[1:].isdigit():
            raise Stim300Error(f"serial number must be 'N' and 14 digits, got {s!r}")
        d = [int(c) for c in s[1:]]
        body = bytes((d[2 * k] << 4) | d[2 * k + 1] for k in range(7))
        return b"N" + body + bytes(_payload_len(SpecialKind.SERIAL_NUMBER) - 8)


def _s24(b: bytes, pos: int) -> int:
    v = int.from_bytes(b[pos : pos + 3], "big")
    return v - (1 << 24) if v & 0x800000 else v


@dataclass(frozen=True, slots=True)
class BiasTrimDatagram:
    """Bias Trim Offset datagram 0xD1/0xD2: 9 s24 offsets (gyro deg/s, acc and incl g) [1]."""

    gyro_offset_deg_s: tuple[float, float, float]
    acc_offset_g: tuple[float, float, float]
    incl_offset_g: tuple[float, float, float]
    reference: int
    remaining_saves: int
    raw: bytes = field(default=b"", repr=False, compare=False)

    @classmethod
    def from_payload(cls, payload: bytes, acc_range_g: int = 10) -> BiasTrimDatagram:
        _check_len(payload, SpecialKind.BIAS_TRIM)
        counts = [_s24(payload, 3 * k) for k in range(9)]
        acc_lsb = ACC_LSB_G[acc_range_g]
        return cls(
            gyro_offset_deg_s=tuple(c * 2.0**-14 for c in counts[0:3]),  # type: ignore[arg-type]
            acc_offset_g=tuple(c * acc_lsb for c in counts[3:6]),  # type: ignore[arg-type]
            incl_offset_g=tuple(c * 2.0**-22 for c in counts[6:9]),  # type: ignore[arg-type]
            reference=int.from_bytes(payload[27:31], "big"),
            remaining_saves=int.from_bytes(payload[31:33], "big"),
            raw=bytes(payload),
        )


@dataclass(frozen=True, slots=True)
class ExtendedErrorDatagram:
    """Extended Error datagram 0xBE/0xBF: the 128 error bits E127..E0, MSB first."""

    error_bits: int
    raw: bytes = field(default=b"", repr=False, compare=False)

    @classmethod
    def from_payload(cls, payload: bytes) -> ExtendedErrorDatagram:
        _check_len(payload, SpecialKind.EXTENDED_ERROR)
        return cls(error_bits=int.from_bytes(payload, "big"), raw=bytes(payload))

    def bit(self, index: int) -> bool:
        if not 0 <= index <= 127:
            raise Stim300Error(f"extended error bit index is 0..127, got {index}")
        return bool(self.error_bits >> index & 1)

    @property
    def set_bits(self) -> list[int]:
        return [i for i in range(128) if self.error_bits >> i & 1]


SpecialPayload = (
    ConfigurationDatagram
    | PartNumberDatagram
    | SerialNumberDatagram
    | BiasTrimDatagram
    | ExtendedErrorDatagram
)


@dataclass(frozen=True, slots=True)
class SpecialDatagram:
    """A framed special datagram found in the stream; ``decoded`` is None when ``error`` says
    why its payload could not be interpreted (its CRC was valid)."""

    kind: SpecialKind
    datagram_id: int
    offset: int  # stream byte offset of the identifier
    payload: bytes
    decoded: SpecialPayload | None
    error: str = ""


def decode_special_payload(
    kind: SpecialKind, payload: bytes, acc_range_g: int = 10
) -> SpecialPayload:
    """Interpret the payload of a special datagram of ``kind``."""
    if kind is SpecialKind.CONFIGURATION:
        return ConfigurationDatagram.from_payload(payload)
    if kind is SpecialKind.PART_NUMBER:
        return PartNumberDatagram.from_payload(payload)
    if kind is SpecialKind.SERIAL_NUMBER:
        return SerialNumberDatagram.from_payload(payload)
    if kind is SpecialKind.BIAS_TRIM:
        return BiasTrimDatagram.from_payload(payload, acc_range_g)
    return ExtendedErrorDatagram.from_payload(payload)

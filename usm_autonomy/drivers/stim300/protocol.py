"""STIM300 protocol facts: datagram catalogue, scale factors, output configuration, status bits.

Pure data and small functions, no I/O. The facts come from ``shared/reference/stim300.md`` (the
Sensonor datasheet TS1524 rev.31, "DS", plus the AUX-era identifiers of the public drivers);
section numbers below refer to that reference.

- Normal-mode datagrams (sec. 2.1): a gyro block, then optional accelerometer, inclinometer,
  temperature (one block per present sensor cluster) and AUX-or-PPS blocks, then counter,
  latency and a CRC. Every identifier of the AUX era (0x90-0x94, 0x98-0x9C, 0xA5-0xA7,
  0xAD-0xAF), the rev.B 0x97 and the rev.31 PPS variants (0xF0-0xF7) are catalogued.
- Scale factors (sec. 3): value = signed count / 2^k; SI with g0 = 9.80665 m/s^2, pi/180 rad/deg.
- STATUS bits (sec. 5.1), decoded per sensor cluster and per bit (never summed, pitfall 14).
- Normal-mode, service-mode and utility-mode command framing (sec. 1.2, 1.3).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from usm_autonomy.core.messages import HealthLevel

__all__ = [
    "Stim300Error",
    "G0_M_S2",
    "DEG_TO_RAD",
    "HAS_ACC",
    "HAS_INCL",
    "TEMP_GYRO",
    "TEMP_ACC",
    "TEMP_INCL",
    "HAS_AUX",
    "HAS_PPS",
    "IS_SPECIAL",
    "FieldSpec",
    "DatagramSpec",
    "NORMAL_DATAGRAMS",
    "SpecialKind",
    "SPECIAL_DATAGRAMS",
    "SPECIAL_BYTES_BEFORE_CRC",
    "dummy_bytes",
    "normal_datagram_id",
    "id_tables",
    "GyroUnit",
    "AccUnit",
    "ACC_LSB_G",
    "ACC_DV_LSB_M_S",
    "Stim300Config",
    "COLUMNS",
    "N_COLUMNS",
    "StatusBit",
    "describe_status",
    "status_health",
    "normal_command",
    "SERVICE_MODE_ENTER",
    "SERVICE_MODE_EXIT",
    "SERVICE_MODE_EXIT_LINE",
    "UTILITY_MODE_ENTER",
    "utility_crc8",
    "utility_command",
    "parse_utility_reply",
]


class Stim300Error(ValueError):
    """A malformed STIM300 datagram, configuration or command."""


G0_M_S2 = 9.80665  # the STIM300's internal k0 (DS Table 7-2), sec. 3
DEG_TO_RAD = math.pi / 180.0

# Block flags of a datagram identifier (one bit per optional block).
HAS_ACC = 1 << 0
HAS_INCL = 1 << 1
TEMP_GYRO = 1 << 2
TEMP_ACC = 1 << 3
TEMP_INCL = 1 << 4
HAS_AUX = 1 << 5
HAS_PPS = 1 << 6
IS_SPECIAL = 1 << 8

_INERTIAL_BLOCK = 3 * 3 + 1  # three s24 values and a STATUS byte
_TEMP_BLOCK = 3 * 2 + 1  # three s16 values and a STATUS byte
_EXT_BLOCK = 3 + 1  # one 24-bit AUX/PPS value and a STATUS byte
_TRAILER = 1 + 2  # counter (u8) and latency (u16)


def dummy_bytes(n_covered: int) -> int:
    """Zero bytes appended after the covered bytes before the CRC (DS sec. 5.5.7)."""
    return (4 - n_covered % 4) % 4


@dataclass(frozen=True, slots=True)
class FieldSpec:
    """One field of a datagram: name, byte offset, size and wire type."""

    name: str
    offset: int
    size: int
    kind: str  # "u8", "s24be", "s16be", "u24be", "u16be", "u32be"


@dataclass(frozen=True, slots=True)
class DatagramSpec:
    """A normal-mode datagram identifier and the blocks it carries (sec. 2.1)."""

    datagram_id: int
    name: str
    flags: int
    confidence: str  # tag from the reference: "R", "V2", "DS", "1"

    @property
    def has_acc(self) -> bool:
        return bool(self.flags & HAS_ACC)

    @property
    def has_incl(self) -> bool:
        return bool(self.flags & HAS_INCL)

    @property
    def temp_clusters(self) -> tuple[str, ...]:
        """Sensor clusters whose temperature block is present, in wire order."""
        out = []
        for bit, name in ((TEMP_GYRO, "gyro"), (TEMP_ACC, "acc"), (TEMP_INCL, "incl")):
            if self.flags & bit:
                out.append(name)
        return tuple(out)

    @property
    def ext(self) -> str | None:
        """ "aux" (older units), "pps" (rev.31 units) or None."""
        if self.flags & HAS_AUX:
            return "aux"
        if self.flags & HAS_PPS:
            return "pps"
        return None

    @property
    def bytes_before_crc(self) -> int:
        n = 1 + _INERTIAL_BLOCK
        n += _INERTIAL_BLOCK * (self.has_acc + self.has_incl)
        n += _TEMP_BLOCK * len(self.temp_clusters)
        n += _EXT_BLOCK * (self.ext is not None)
        return n + _TRAILER

    @property
    def dummy_bytes(self) -> int:
        return dummy_bytes(self.bytes_before_crc)

    @property
    def length(self) -> int:
        """Bytes on the wire without CR/LF (identifier to CRC)."""
        return self.bytes_before_crc + 4

    def layout(self) -> list[FieldSpec]:
        """Every field with its offset, in wire order (matches the vectors' ``layout``)."""
        out = [FieldSpec("identifier", 0, 1, "u8")]
        pos = 1

        def inertial(prefix: str) -> None:
            nonlocal pos
            for axis in "xyz":
                out.append(FieldSpec(f"{prefix}_{axis}", pos, 3, "s24be"))
                pos += 3
            out.append(FieldSpec(f"status_{prefix}", pos, 1, "u8"))
            pos += 1

        inertial("gyro")
        if self.has_acc:
            inertial("acc")
        if self.has_incl:
            inertial("incl")
        for cluster in self.temp_clusters:
            for axis in "xyz":
                out.append(FieldSpec(f"temp_{cluster}_{axis}", pos, 2, "s16be"))
                pos += 2
            out.append(FieldSpec(f"status_temp_{cluster}", pos, 1, "u8"))
            pos += 1
        ext = self.ext
        if ext is not None:
            out.append(FieldSpec(ext, pos, 3, "u24be"))
            out.append(FieldSpec(f"status_{ext}", pos + 3, 1, "u8"))
            pos += 4
        out.append(FieldSpec("counter", pos, 1, "u8"))
        out.append(FieldSpec("latency_us", pos + 1, 2, "u16be"))
        out.append(FieldSpec("crc32", pos + 3, 4, "u32be"))
        return out


def _normal_catalogue() -> dict[int, DatagramSpec]:
    base = {
        0x90: ("rate", 0, "R"),
        0x91: ("rate_acc", HAS_ACC, "R"),
        0x92: ("rate_incl", HAS_INCL, "V2"),
        0x93: ("rate_acc_incl", HAS_ACC | HAS_INCL, "R"),
        0x94: ("rate_temp", TEMP_GYRO, "R"),
        0xA5: ("rate_acc_temp", HAS_ACC | TEMP_GYRO | TEMP_ACC, "V2"),
        0xA6: ("rate_incl_temp", HAS_INCL | TEMP_GYRO | TEMP_INCL, "V2"),
        0xA7: ("rate_acc_incl_temp", HAS_ACC | HAS_INCL | TEMP_GYRO | TEMP_ACC | TEMP_INCL, "R"),
    }
    cat: dict[int, DatagramSpec] = {}
    for did, (name, flags, conf) in base.items():
        cat[did] = DatagramSpec(did, name, flags, conf)
    # AUX variants of the older units: 0x90-0x94 -> 0x98-0x9C, 0xA5-0xA7 -> 0xAD-0xAF.
    for did, (name, flags, _) in base.items():
        aux_id = did + 8
        cat[aux_id] = DatagramSpec(aux_id, name + "_aux", flags | HAS_AUX, "1")
    cat[0xAF] = dataclasses.replace(cat[0xAF], confidence="R")  # a real unit's CRC matches
    # rev.31 PPS variants, in the order 0x90, 0x91, 0x92, 0x93, 0x94, 0xA5, 0xA6, 0xA7.
    for k, did in enumerate(base):
        name, flags, _ = base[did]
        cat[0xF0 + k] = DatagramSpec(0xF0 + k, name + "_pps", flags | HAS_PPS, "V2")
    # rev.B: rate, acc, incl and the gyro temperatures only.
    cat[0x97] = DatagramSpec(0x97, "rate_acc_incl_temp_revb", HAS_ACC | HAS_INCL | TEMP_GYRO, "1")
    return dict(sorted(cat.items()))


NORMAL_DATAGRAMS: dict[int, DatagramSpec] = _normal_catalogue()


class SpecialKind(enum.Enum):
    """The special (init-mode / on-request) datagrams, sec. 1.4."""

    PART_NUMBER = "part_number"
    SERIAL_NUMBER = "serial_number"
    CONFIGURATION = "configuration"
    BIAS_TRIM = "bias_trim"
    EXTENDED_ERROR = "extended_error"


SPECIAL_BYTES_BEFORE_CRC: dict[SpecialKind, int] = {
    SpecialKind.PART_NUMBER: 16,
    SpecialKind.SERIAL_NUMBER: 16,
    SpecialKind.CONFIGURATION: 22,
    SpecialKind.BIAS_TRIM: 36,
    SpecialKind.EXTENDED_ERROR: 17,
}

#: identifier -> (kind, followed by CR/LF); unlike normal datagrams the identifier changes.
SPECIAL_DATAGRAMS: dict[int, tuple[SpecialKind, bool]] = {
    0xB1: (SpecialKind.PART_NUMBER, False),
    0xB3: (SpecialKind.PART_NUMBER, True),
    0xB5: (SpecialKind.SERIAL_NUMBER, False),
    0xB7: (SpecialKind.SERIAL_NUMBER, True),
    0xBC: (SpecialKind.CONFIGURATION, False),
    0xBD: (SpecialKind.CONFIGURATION, True),
    0xD1: (SpecialKind.BIAS_TRIM, False),
    0xD2: (SpecialKind.BIAS_TRIM, True),
    0xBE: (SpecialKind.EXTENDED_ERROR, False),
    0xBF: (SpecialKind.EXTENDED_ERROR, True),
}


def normal_datagram_id(acc: bool, incl: bool, temp: bool, ext: str | None) -> int:
    """The normal datagram a unit sends for the content flags of its configuration."""
    if ext not in (None, "aux", "pps"):
        raise Stim300Error(f"ext must be None, 'aux' or 'pps', got {ext!r}")
    want = (HAS_ACC if acc else 0) | (HAS_INCL if incl else 0)
    if temp:
        want |= TEMP_GYRO | (TEMP_ACC if acc else 0) | (TEMP_INCL if incl else 0)
    want |= {None: 0, "aux": HAS_AUX, "pps": HAS_PPS}[ext]
    for did, spec in NORMAL_DATAGRAMS.items():
        if spec.flags == want and did != 0x97:
            return did
    raise Stim300Error(f"no datagram identifier carries acc={acc} incl={incl} temp={temp} {ext}")


def id_tables() -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Per-byte lookup tables for the scanner: bytes before the CRC (0 = not an identifier)
    and block flags (``IS_SPECIAL`` for special datagrams)."""
    lengths = np.zeros(256, dtype=np.int64)
    flags = np.zeros(256, dtype=np.int64)
    for did, spec in NORMAL_DATAGRAMS.items():
        lengths[did] = spec.bytes_before_crc
        flags[did] = spec.flags
    for did, (kind, _) in SPECIAL_DATAGRAMS.items():
        lengths[did] = SPECIAL_BYTES_BEFORE_CRC[kind]
        flags[did] = IS_SPECIAL
    return lengths, flags


class GyroUnit(enum.IntEnum):
    """Gyro output unit code (config byte 5 bits 3..0, low two bits; sec. 1.5)."""

    ANGULAR_RATE = 0  # deg/s
    INCREMENTAL_ANGLE = 1  # deg/sample
    AVERAGE_ANGULAR_RATE = 2  # deg/s
    INTEGRATED_ANGLE = 3  # deg, wraps without a flag


class AccUnit(enum.IntEnum):
    """Accelerometer/inclinometer output unit code (config bytes 8 and 11, bits 3..0)."""

    ACCELERATION = 0  # g
    INCREMENTAL_VELOCITY = 1  # m/s/sample
    AVERAGE_ACCELERATION = 2  # g
    INTEGRATED_VELOCITY_G_S = 3  # g*s; LSB taken as the acceleration LSB [?]
    INTEGRATED_VELOCITY = 4  # m/s, LSB as the incremental velocity


#: accelerometer LSB in g per count by range (sec. 3); the 2 g range is unverified [?]
ACC_LSB_G: dict[int, float] = {2: 2.0**-21, 5: 2.0**-20, 10: 2.0**-19, 30: 2.0**-18, 80: 2.0**-16}
#: accelerometer incremental velocity LSB in m/s per count by range (DS Eq.4)
ACC_DV_LSB_M_S: dict[int, float] = {
    2: 2.0**-24,
    5: 2.0**-23,
    10: 2.0**-22,
    30: 2.0**-21,
    80: 2.0**-19,
}
_GYRO_RATE_LSB_DEG_S = 2.0**-14  # DS Eq.1
_GYRO_ANGLE_LSB_DEG = 2.0**-21  # DS Eq.2
_INCL_LSB_G = 2.0**-22  # DS Eq.5
_INCL_DV_LSB_M_S = 2.0**-25  # DS Eq.6
_TEMP_LSB_C = 2.0**-8  # DS Eq.9
AUX_LSB_V = 5.0 / 2.0**24  # VX/USM lineage [1]; sign handling unverified (sec. 3.3)

#: canonical column layout of a decoded row (raw integer counts), used by codec and batch
COLUMNS: tuple[str, ...] = (
    "gyro_x", "gyro_y", "gyro_z", "status_gyro",
    "acc_x", "acc_y", "acc_z", "status_acc",
    "incl_x", "incl_y", "incl_z", "status_incl",
    "temp_gyro_x", "temp_gyro_y", "temp_gyro_z", "status_temp_gyro",
    "temp_acc_x", "temp_acc_y", "temp_acc_z", "status_temp_acc",
    "temp_incl_x", "temp_incl_y", "temp_incl_z", "status_temp_incl",
    "ext", "status_ext", "counter", "latency_us",
    "offset", "datagram_id",
)  # fmt: skip
N_COLUMNS = len(COLUMNS)


def _acc_lsb(unit: AccUnit, range_g: int, incl: bool) -> tuple[float, float]:
    """(native LSB, SI LSB) of an accelerometer or inclinometer count for ``unit``."""
    g_lsb = _INCL_LSB_G if incl else ACC_LSB_G[range_g]
    dv_lsb = _INCL_DV_LSB_M_S if incl else ACC_DV_LSB_M_S[range_g]
    if unit in (AccUnit.ACCELERATION, AccUnit.AVERAGE_ACCELERATION):
        return g_lsb, g_lsb * G0_M_S2  # g -> m/s^2
    if unit is AccUnit.INTEGRATED_VELOCITY_G_S:
        return g_lsb, g_lsb * G0_M_S2  # g*s -> m/s
    return dv_lsb, dv_lsb  # m/s per count already


@dataclass(frozen=True, slots=True)
class Stim300Config:
    """How to read the counts of a unit: output units, accelerometer range, AUX sign.

    Normally built from the unit's Configuration datagram (``from_configuration``); the
    defaults match the rig (angular rate, acceleration, 10 g, 125 Hz, datagram 0xAF).
    """

    gyro_unit: GyroUnit = GyroUnit.ANGULAR_RATE
    acc_unit: AccUnit = AccUnit.ACCELERATION
    incl_unit: AccUnit = AccUnit.ACCELERATION
    acc_range_g: int | tuple[int, int, int] = 10  # per axis X, Y, Z
    aux_signed: bool = True  # two's complement x 5/2^24 V (VX/USM, the thesis' calibration)
    sample_rate_hz: float | None = 125.0  # None: external trigger
    crlf: bool = False
    datagram_id: int | None = None  # the normal datagram the unit is configured to send
    gyro_delayed: bool = False

    def __post_init__(self) -> None:
        given = self.acc_range_g
        rng = (given,) * 3 if isinstance(given, int) else tuple(int(r) for r in given)
        if len(rng) != 3 or any(r not in ACC_LSB_G for r in rng):
            raise Stim300Error(
                f"acc_range_g must be one of {sorted(ACC_LSB_G)} (or three of them), "
                f"got {self.acc_range_g!r}"
            )
        object.__setattr__(self, "acc_range_g", rng)
        object.__setattr__(self, "gyro_unit", GyroUnit(self.gyro_unit))
        object.__setattr__(self, "acc_unit", AccUnit(self.acc_unit))
        object.__setattr__(self, "incl_unit", AccUnit(self.incl_unit))
        if self.sample_rate_hz is not None and not self.sample_rate_hz > 0:
            raise Stim300Error(f"sample_rate_hz must be > 0 or None, got {self.sample_rate_hz}")
        if self.datagram_id is not None and self.datagram_id not in NORMAL_DATAGRAMS:
            raise Stim300Error(f"unknown normal datagram identifier 0x{self.datagram_id:02X}")

    @property
    def ranges(self) -> tuple[int, int, int]:
        rng = self.acc_range_g
        assert isinstance(rng, tuple)
        return rng

    def replace(self, **changes: object) -> Stim300Config:
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    def scales(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """(native, SI) multiplier per canonical column; 1 for status/counter/latency columns.

        Native units: deg/s or deg, g or m/s, degC, V. SI: rad/s or rad, m/s^2 or m/s, degC, V.
        The AUX column is scaled after sign handling (see ``aux_signed``).
        """
        native = np.ones(N_COLUMNS, dtype=np.float64)
        si = np.ones(N_COLUMNS, dtype=np.float64)
        if self.gyro_unit in (GyroUnit.ANGULAR_RATE, GyroUnit.AVERAGE_ANGULAR_RATE):
            g = _GYRO_RATE_LSB_DEG_S
        else:
            g = _GYRO_ANGLE_LSB_DEG
        native[0:3] = g
        si[0:3] = g * DEG_TO_RAD
        for axis in range(3):
            n_lsb, s_lsb = _acc_lsb(self.acc_unit, self.ranges[axis], incl=False)
            native[4 + axis], si[4 + axis] = n_lsb, s_lsb
        n_lsb, s_lsb = _acc_lsb(self.incl_unit, 10, incl=True)
        native[8:11], si[8:11] = n_lsb, s_lsb
        for c in (12, 16, 20):
            native[c : c + 3] = _TEMP_LSB_C
            si[c : c + 3] = _TEMP_LSB_C
        native[24] = si[24] = AUX_LSB_V
        return native, si


class StatusBit(enum.IntFlag):
    """STATUS byte bits (DS Table 5-23); one byte per sensor cluster."""

    X = 1 << 0
    Y = 1 << 1
    Z = 1 << 2
    CHANNEL_ERROR = 1 << 3
    OVERLOAD = 1 << 4
    OUTSIDE_CONDITIONS = 1 << 5
    STARTUP = 1 << 6
    INTEGRITY = 1 << 7


_STATUS_TEXT = (
    (StatusBit.INTEGRITY, "system integrity error", HealthLevel.FAILED),
    (StatusBit.CHANNEL_ERROR, "measurement channel error", HealthLevel.FAILED),
    (StatusBit.STARTUP, "start-up, data not yet valid", HealthLevel.DEGRADED),
    (StatusBit.OUTSIDE_CONDITIONS, "outside operating conditions", HealthLevel.DEGRADED),
    (StatusBit.OVERLOAD, "overload", HealthLevel.DEGRADED),
)


def describe_status(status: int, cluster: str = "gyro") -> list[tuple[HealthLevel, str]]:
    """Every problem a STATUS byte reports, with the axes bits 0-2 name (sec. 5.1)."""
    if not 0 <= status <= 0xFF:
        raise Stim300Error(f"a STATUS byte is 0..255, got {status}")
    axes = "".join(a for bit, a in ((1, "X"), (2, "Y"), (4, "Z")) if status & bit)
    out = []
    for bit, text, level in _STATUS_TEXT:
        if status & bit:
            where = (
                f" on {axes}"
                if axes and bit in (StatusBit.OVERLOAD, StatusBit.CHANNEL_ERROR)
                else ""
            )
            out.append((level, f"{cluster}: {text}{where}"))
    return out


def status_health(statuses: Mapping[str, int]) -> tuple[HealthLevel, str]:
    """Health from the STATUS bytes of one datagram, cluster by cluster (never summed).

    Integrity and channel errors are FAILED; start-up, outside operating conditions and
    overload are DEGRADED; all-zero is OK.
    """
    level = HealthLevel.OK
    texts: list[str] = []
    for cluster, status in statuses.items():
        for lvl, text in describe_status(int(status), cluster):
            level = max(level, lvl)
            texts.append(text)
    return level, "; ".join(texts)


_NORMAL_COMMANDS = {
    "N": "part number datagram",
    "I": "serial number datagram",
    "C": "configuration datagram",
    "T": "bias trim offset datagram",
    "E": "extended error datagram (clears the error registers)",
    "R": "reset the unit",
}


def normal_command(letter: str) -> bytes:
    """A normal-mode command (sec. 1.3): upper case, terminated by CR, no echo, no reply text.

    ``N``, ``I``, ``C``, ``T`` and ``E`` make the unit send that special datagram in place of
    the next normal datagram(s); ``R`` resets it.
    """
    if letter not in _NORMAL_COMMANDS:
        raise Stim300Error(
            f"unknown normal-mode command {letter!r}; one of {sorted(_NORMAL_COMMANDS)}"
        )
    return letter.encode("ascii") + b"\r"


SERVICE_MODE_ENTER = b"SERVICEMODE\r"
SERVICE_MODE_EXIT = b"x N\r"  # to normal mode at once; the parameter is a letter (pitfall 9)
#: what real firmware prints on leaving service mode (no trailing period, pitfall 9)
SERVICE_MODE_EXIT_LINE = b"SYSTEM RETURNING TO NORMAL MODE"
UTILITY_MODE_ENTER = b"UTILITYMODE\r"


def utility_crc8(text: bytes) -> int:
    """Utility-mode CRC-8: polynomial x^8+x^2+x+1 (0x07), seed 0xFF, MSB first (sec. 1.2)."""
    crc = 0xFF
    for byte in text:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def utility_command(cmd: str, *args: str) -> bytes:
    """Frame ``$cmd,arg,...,crc8<CR>``; the CRC covers ``$`` up to and including the last comma."""
    if not cmd or "," in cmd or any("," in a for a in args):
        raise Stim300Error(f"utility command fields must be non-empty and comma-free: {cmd!r}")
    body = ("$" + ",".join((cmd, *args)) + ",").encode("ascii")
    return body + str(utility_crc8(body)).encode("ascii") + b"\r"


def parse_utility_reply(line: bytes) -> tuple[str, int, list[str]]:
    """Check and split a ``#cmd,status,...,crc8`` reply into (cmd, status, fields)."""
    text = line.strip(b"\r\n\x00 ")
    if not text.startswith(b"#"):
        raise Stim300Error(f"utility reply must start with '#': {line!r}")
    head, sep, crc_text = text.rpartition(b",")
    if not sep or not crc_text.isdigit():
        raise Stim300Error(f"utility reply has no trailing decimal CRC-8: {line!r}")
    covered = head + b","
    if utility_crc8(covered) != int(crc_text):
        raise Stim300Error(
            f"utility reply CRC-8 mismatch: got {int(crc_text)}, computed {utility_crc8(covered)}"
        )
    parts = covered[1:-1].decode("ascii").split(",")
    if len(parts) < 2 or not parts[1].lstrip("-").isdigit():
        raise Stim300Error(f"utility reply needs a command and a numeric status: {line!r}")
    return parts[0], int(parts[1]), parts[2:]

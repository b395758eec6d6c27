"""STIM300 codec: bytes -> datagrams -> SI samples, and SI values -> datagrams.

Pure code, no I/O and no clock. The hot path is one Numba kernel (``_scan``) that walks a byte
buffer, checks every candidate datagram with the CRC-32/MPEG-2 and the dummy-byte rule
(reference sec. 4) and writes the raw counts of each valid datagram to one row of an integer
matrix; the conversion to SI is vectorised NumPy (scale factors, sec. 3).

Resynchronisation (sec. 5.2, the behaviour recommended there): a candidate starts at any byte
that is a known identifier (normal or special). When its CRC fails, the scanner advances by
**one** byte, never by the candidate's length, so a false identifier in garbage or a truncated
frame cannot swallow the next valid datagram. When a candidate runs past the end of the data,
the scanner waits for more bytes unless a complete, CRC-valid datagram already starts inside
the candidate (then the candidate is garbage and the bytes before the valid one are skipped).
An optional CR/LF after a datagram is consumed as its trailer. Counters always balance:
``bytes_fed == good_bytes + trailer_bytes + skipped_bytes + pending_bytes``.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numba
import numpy as np
import numpy.typing as npt

from usm_autonomy.drivers.stim300.protocol import (
    AUX_LSB_V,
    HAS_ACC,
    HAS_AUX,
    HAS_INCL,
    HAS_PPS,
    IS_SPECIAL,
    N_COLUMNS,
    NORMAL_DATAGRAMS,
    SPECIAL_BYTES_BEFORE_CRC,
    SPECIAL_DATAGRAMS,
    TEMP_ACC,
    TEMP_GYRO,
    TEMP_INCL,
    Stim300Config,
    Stim300Error,
    dummy_bytes,
    id_tables,
)
from usm_autonomy.drivers.stim300.special import (
    ConfigurationDatagram,
    ExtendedErrorDatagram,
    PartNumberDatagram,
    SerialNumberDatagram,
    SpecialDatagram,
    decode_special_payload,
)

__all__ = [
    "crc32_mpeg2",
    "stim300_crc",
    "Sample",
    "SampleBatch",
    "DecoderCounters",
    "Stim300Decoder",
    "CounterGapDetector",
    "encode_datagram",
    "encode_stream",
    "encode_special",
    "encode_configuration",
    "MIN_DATAGRAM_BYTES",
]

I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]


def _crc_table() -> I64:
    """Table of the MSB-first CRC-32 with polynomial 0x04C11DB7 (sec. 4)."""
    table = np.zeros(256, dtype=np.int64)
    for byte in range(256):
        c = byte << 24
        for _ in range(8):
            c = ((c << 1) ^ 0x04C11DB7) & 0xFFFFFFFF if c & 0x80000000 else (c << 1) & 0xFFFFFFFF
        table[byte] = c
    return table


_CRC_TABLE = _crc_table()
_LENGTHS, _FLAGS = id_tables()
MIN_DATAGRAM_BYTES = int(_LENGTHS[_LENGTHS > 0].min()) + 4  # 18 (0x90)
_STATUS_COLUMNS = [3, 7, 11, 15, 19, 23, 25]
_EXT_BLOCK = HAS_AUX | HAS_PPS
assert TEMP_ACC == TEMP_GYRO << 1 and TEMP_INCL == TEMP_GYRO << 2  # the kernel relies on it


@numba.njit(cache=True, nogil=True)
def _crc_block(buf, start, n_covered, pad, table):  # type: ignore[no-untyped-def]
    """CRC-32/MPEG-2 (init 0xFFFFFFFF, no reflection, no xor-out) of ``buf[start:start+n]``
    followed by ``pad`` zero bytes."""
    crc = 0xFFFFFFFF
    for p in range(start, start + n_covered):
        crc = ((crc << 8) & 0xFFFFFFFF) ^ table[((crc >> 24) ^ buf[p]) & 0xFF]
    for _ in range(pad):
        crc = ((crc << 8) & 0xFFFFFFFF) ^ table[(crc >> 24) & 0xFF]
    return crc


@numba.njit(cache=True, nogil=True)
def _scan(buf, n, lengths, flags, table, trail, out, counters):  # type: ignore[no-untyped-def]
    """Find every valid datagram in ``buf[:n]``; see the module docstring.

    ``out`` rows get the raw counts in the canonical column order of ``protocol.COLUMNS``
    (absent blocks stay 0). ``counters`` accumulates [good, crc_failed, skipped_bytes,
    trailer_bytes, good_bytes]. ``trail`` is 1 right after a datagram (a CR/LF may follow).
    Returns (bytes consumed, rows written, trail).
    """
    i = 0
    k = 0
    while i < n:
        b = buf[i]
        if trail == 1:
            if b == 0x0D:
                if i + 1 >= n:
                    break  # wait: the LF may still come
                if buf[i + 1] == 0x0A:
                    counters[3] += 2
                    i += 2
                    trail = 0
                    continue
            trail = 0
        length = lengths[b]
        if length == 0:
            counters[2] += 1
            i += 1
            continue
        end = i + length + 4
        if end > n:
            # Incomplete candidate: is there a complete valid datagram inside it?
            found = -1
            for j in range(i + 1, n):
                lj = lengths[buf[j]]
                if lj == 0 or j + lj + 4 > n:
                    continue
                cj = _crc_block(buf, j, lj, (4 - lj % 4) % 4, table)
                sj = (np.int64(buf[j + lj]) << 24) | (np.int64(buf[j + lj + 1]) << 16)
                sj |= (np.int64(buf[j + lj + 2]) << 8) | np.int64(buf[j + lj + 3])
                if cj == sj:
                    found = j
                    break
            if found < 0:
                break
            counters[2] += found - i
            i = found
            continue
        crc = _crc_block(buf, i, length, (4 - length % 4) % 4, table)
        stored = (np.int64(buf[i + length]) << 24) | (np.int64(buf[i + length + 1]) << 16)
        stored |= (np.int64(buf[i + length + 2]) << 8) | np.int64(buf[i + length + 3])
        if crc != stored:
            counters[1] += 1
            counters[2] += 1
            i += 1
            continue
        row = out[k]
        f = flags[b]
        row[28] = i
        row[29] = b
        if not f & IS_SPECIAL:
            p = i + 1
            for blk in range(3):
                if blk == 1 and not f & HAS_ACC:
                    continue
                if blk == 2 and not f & HAS_INCL:
                    continue
                for a in range(3):
                    v = (np.int64(buf[p]) << 16) | (np.int64(buf[p + 1]) << 8) | buf[p + 2]
                    if v & 0x800000:
                        v -= 0x1000000
                    row[4 * blk + a] = v
                    p += 3
                row[4 * blk + 3] = buf[p]
                p += 1
            for blk in range(3):
                if not f & (TEMP_GYRO << blk):  # TEMP_ACC, TEMP_INCL follow
                    continue
                for a in range(3):
                    v = (np.int64(buf[p]) << 8) | buf[p + 1]
                    if v & 0x8000:
                        v -= 0x10000
                    row[12 + 4 * blk + a] = v
                    p += 2
                row[12 + 4 * blk + 3] = buf[p]
                p += 1
            if f & _EXT_BLOCK:
                row[24] = (np.int64(buf[p]) << 16) | (np.int64(buf[p + 1]) << 8) | buf[p + 2]
                row[25] = buf[p + 3]
                p += 4
            row[26] = buf[p]
            row[27] = (np.int64(buf[p + 1]) << 8) | buf[p + 2]
        k += 1
        counters[0] += 1
        counters[4] += length + 4
        i = end
        trail = 1
    return i, k, trail


@numba.njit(cache=True, nogil=True)
def _crc_rows(mat, n_covered, table, out):  # type: ignore[no-untyped-def]
    """CRC of the first ``n_covered`` bytes of every row of ``mat`` (with dummy bytes)."""
    pad = (4 - n_covered % 4) % 4
    for r in range(mat.shape[0]):
        out[r] = _crc_block(mat[r], 0, n_covered, pad, table)


def crc32_mpeg2(data: bytes | bytearray | memoryview) -> int:
    """Plain CRC-32/MPEG-2 of ``data`` (check value over b"123456789" is 0x0376E6E7)."""
    arr = np.frombuffer(bytes(data), dtype=np.uint8)
    return int(_crc_block(arr, 0, arr.size, 0, _CRC_TABLE))


def stim300_crc(covered: bytes | bytearray | memoryview) -> int:
    """The CRC a STIM300 sends: CRC-32/MPEG-2 over the covered bytes plus dummy zero bytes."""
    arr = np.frombuffer(bytes(covered), dtype=np.uint8)
    return int(_crc_block(arr, 0, arr.size, dummy_bytes(arr.size), _CRC_TABLE))


class Sample(NamedTuple):
    """One decoded normal-mode datagram in SI units.

    ``gyro`` is rad/s for the (average) angular-rate units and rad for the incremental or
    integrated angle units; ``acc``/``incl`` are m/s^2 (specific force) for the acceleration
    units and m/s for the velocity units (see ``Stim300Config``). Blocks the datagram does not
    carry are None. ``ext_raw`` is the 24-bit AUX or PPS field as sent (unsigned);
    ``aux_v`` is the AUX voltage (None on PPS datagrams).
    """

    offset: int  # stream byte offset of the identifier
    datagram_id: int
    gyro: tuple[float, float, float]
    acc: tuple[float, float, float] | None
    incl: tuple[float, float, float] | None
    temp_gyro_c: tuple[float, float, float] | None
    temp_acc_c: tuple[float, float, float] | None
    temp_incl_c: tuple[float, float, float] | None
    aux_v: float | None
    ext_raw: int | None
    status_gyro: int
    status_acc: int | None
    status_incl: int | None
    status_temp: tuple[int, ...] | None
    status_ext: int | None
    counter: int
    latency_us: int

    def statuses(self) -> dict[str, int]:
        """Every STATUS byte of the datagram by cluster name."""
        out = {"gyro": self.status_gyro}
        if self.status_acc is not None:
            out["acc"] = self.status_acc
        if self.status_incl is not None:
            out["incl"] = self.status_incl
        spec = NORMAL_DATAGRAMS[self.datagram_id]
        for cluster, s in zip(spec.temp_clusters, self.status_temp or (), strict=True):
            out[f"temp_{cluster}"] = s
        if self.status_ext is not None:
            out[spec.ext or "ext"] = self.status_ext
        return out

    @property
    def status_any(self) -> int:
        """Bitwise OR of every STATUS byte (an OR, never a sum: pitfall 14)."""
        acc = 0
        for s in self.statuses().values():
            acc |= s
        return acc


_NONE_COLUMN: dict[int, list[None]] = {}


def _nones(m: int) -> list[None]:
    col = _NONE_COLUMN.get(m)
    if col is None:
        col = [None] * m
        if m <= 64:
            _NONE_COLUMN[m] = col
    return col


@dataclass(frozen=True, slots=True)
class SampleBatch:
    """Normal datagrams decoded by one ``feed`` call, as arrays (canonical columns).

    ``counts`` are the raw integer fields, ``native`` the datasheet units, ``si`` SI units;
    ``config_index`` says which of ``configs`` each row was read with (a Configuration
    datagram in the stream changes it).
    """

    counts: I64  # (N, N_COLUMNS)
    native: F64
    si: F64
    configs: tuple[Stim300Config, ...]
    config_index: I64

    def __len__(self) -> int:
        return int(self.counts.shape[0])

    @property
    def datagram_id(self) -> I64:
        return self.counts[:, 29]

    @property
    def offset(self) -> I64:
        return self.counts[:, 28]

    @property
    def gyro_si(self) -> F64:
        return self.si[:, 0:3]

    @property
    def acc_si(self) -> F64:
        return self.si[:, 4:7]

    @property
    def aux_v(self) -> F64:
        return self.si[:, 24]

    @property
    def counter(self) -> I64:
        return self.counts[:, 26]

    @property
    def flags(self) -> I64:
        """Block flags of each row's identifier (``protocol.HAS_ACC`` ...)."""
        return _FLAGS[self.counts[:, 29]]

    @property
    def status_or(self) -> I64:
        """Bitwise OR of every STATUS byte of each row (absent blocks read 0)."""
        out: I64 = np.bitwise_or.reduce(self.counts[:, _STATUS_COLUMNS], axis=1)
        return out

    def samples(self) -> list[Sample]:
        """One ``Sample`` per row, in stream order."""
        n = len(self)
        if n == 0:
            return []
        ids = self.counts[:, 29]
        first = int(ids[0])
        if bool((ids == first).all()):
            return self._group(np.arange(n), first)
        out: list[Sample | None] = [None] * n
        for did in np.unique(ids).tolist():
            idx = np.flatnonzero(ids == did)
            for pos, s in zip(idx.tolist(), self._group(idx, int(did)), strict=True):
                out[pos] = s
        return out  # type: ignore[return-value]

    def _group(self, idx: I64, did: int) -> list[Sample]:
        spec = NORMAL_DATAGRAMS[did]
        m = idx.size
        si = self.si[idx]
        c = self.counts[idx]
        none = _nones(m)

        def vec(col: int, present: bool) -> list[tuple[float, float, float]] | list[None]:
            if not present:
                return none
            block = si[:, col : col + 3].T.tolist()
            return list(zip(block[0], block[1], block[2], strict=True))

        def stat(col: int, present: bool) -> list[int] | list[None]:
            return c[:, col].tolist() if present else none

        f = spec.flags
        temps = [12 + 4 * k for k, bit in enumerate((TEMP_GYRO, TEMP_ACC, TEMP_INCL)) if f & bit]
        status_temp = (
            list(zip(*c[:, [t + 3 for t in temps]].T.tolist(), strict=True)) if temps else none
        )
        has_ext = bool(f & (HAS_AUX | HAS_PPS))
        cols = (
            c[:, 28].tolist(),
            c[:, 29].tolist(),
            vec(0, True),
            vec(4, bool(f & HAS_ACC)),
            vec(8, bool(f & HAS_INCL)),
            vec(12, bool(f & TEMP_GYRO)),
            vec(16, bool(f & TEMP_ACC)),
            vec(20, bool(f & TEMP_INCL)),
            si[:, 24].tolist() if f & HAS_AUX else none,
            stat(24, has_ext),
            c[:, 3].tolist(),
            stat(7, bool(f & HAS_ACC)),
            stat(11, bool(f & HAS_INCL)),
            status_temp,
            stat(25, has_ext),
            c[:, 26].tolist(),
            c[:, 27].tolist(),
        )
        return list(map(Sample._make, zip(*cols, strict=True)))


@dataclass(slots=True)
class DecoderCounters:
    """Running totals of a decoder; ``bytes_fed`` = good + trailer + skipped + pending."""

    bytes_fed: int = 0
    good: int = 0  # CRC-valid datagrams, normal and special
    good_bytes: int = 0
    special: int = 0
    special_errors: int = 0  # CRC-valid special datagrams whose payload made no sense
    crc_failed: int = 0  # candidates rejected by the CRC (each drops one byte)
    skipped_bytes: int = 0
    trailer_bytes: int = 0  # CR/LF after datagrams


@dataclass(slots=True)
class _State:
    buf: bytearray = field(default_factory=bytearray)
    base: int = 0  # stream offset of buf[0]
    trail: int = 0


class Stim300Decoder:
    """Streaming STIM300 decoder: ``feed(bytes) -> list[Sample]``.

    Accepts every normal and special identifier of ``protocol``; a Configuration datagram in
    the stream reconfigures the decoding of the datagrams after it (``auto_configure``).
    Special datagrams are collected for ``pop_specials``; the latest of each kind is kept in
    ``configuration``, ``part_number``, ``serial_number`` and ``extended_error``.
    """

    def __init__(self, config: Stim300Config | None = None, *, auto_configure: bool = True):
        self.config = config if config is not None else Stim300Config()
        self.auto_configure = auto_configure
        self.counters = DecoderCounters()
        self.configuration: ConfigurationDatagram | None = None
        self.part_number: PartNumberDatagram | None = None
        self.serial_number: SerialNumberDatagram | None = None
        self.extended_error: ExtendedErrorDatagram | None = None
        self._specials: list[SpecialDatagram] = []
        self._st = _State()
        self._cnt = np.zeros(5, dtype=np.int64)

    @property
    def pending_bytes(self) -> int:
        """Bytes kept for the next ``feed`` (an incomplete datagram at the end)."""
        return len(self._st.buf)

    @property
    def stream_offset(self) -> int:
        """Total bytes fed so far (offset of the next byte)."""
        return self.counters.bytes_fed

    def feed(self, data: bytes | bytearray | memoryview) -> list[Sample]:
        """Decode ``data`` (appended to any pending bytes) into samples, in stream order."""
        return self.feed_batch(data).samples()

    def feed_batch(self, data: bytes | bytearray | memoryview) -> SampleBatch:
        """As ``feed`` but returns the arrays (the fast path for large captures)."""
        st = self._st
        if st.buf:
            st.buf += data
            arr = np.frombuffer(bytes(st.buf), dtype=np.uint8)
        else:
            arr = np.frombuffer(data, dtype=np.uint8)
        n = arr.size
        self.counters.bytes_fed += len(data)
        rows = np.zeros((n // MIN_DATAGRAM_BYTES + 1, N_COLUMNS), dtype=np.int64)
        cnt = self._cnt
        cnt[:] = 0
        consumed, k, st.trail = _scan(arr, n, _LENGTHS, _FLAGS, _CRC_TABLE, st.trail, rows, cnt)
        c = self.counters
        c.good += int(cnt[0])
        c.crc_failed += int(cnt[1])
        c.skipped_bytes += int(cnt[2])
        c.trailer_bytes += int(cnt[3])
        c.good_bytes += int(cnt[4])
        rows = rows[:k]
        special = (_FLAGS[rows[:, 29]] & IS_SPECIAL) != 0 if k else np.zeros(0, dtype=bool)
        configs = [self.config]
        cfg_idx = np.zeros(k, dtype=np.int64)
        if special.any():
            for r in np.flatnonzero(special).tolist():
                if self._special(arr, rows[r], st.base) and self.auto_configure:
                    configs.append(self.config)
                    cfg_idx[r + 1 :] = len(configs) - 1
        rows[:, 28] += st.base
        st.buf = bytearray(arr[consumed:].tobytes()) if consumed < n else bytearray()
        st.base += consumed
        keep = ~special
        return _convert(rows[keep], configs, cfg_idx[keep])

    def _special(self, arr: npt.NDArray[np.uint8], row: I64, base: int) -> bool:
        """Record one special datagram; True when it changed ``self.config``."""
        did = int(row[29])
        off = int(row[28])
        kind, _ = SPECIAL_DATAGRAMS[did]
        payload = arr[off + 1 : off + SPECIAL_BYTES_BEFORE_CRC[kind]].tobytes()
        self.counters.special += 1
        try:
            decoded = decode_special_payload(kind, payload, self.config.ranges[0])
            err = ""
        except Stim300Error as exc:
            decoded, err = None, str(exc)
            self.counters.special_errors += 1
        self._specials.append(SpecialDatagram(kind, did, base + off, payload, decoded, err))
        changed = False
        if isinstance(decoded, ConfigurationDatagram):
            self.configuration = decoded
            if self.auto_configure:
                try:
                    self.config = decoded.to_config(aux_signed=self.config.aux_signed)
                    changed = True
                except Stim300Error as exc:
                    self.counters.special_errors += 1
                    self._specials[-1] = SpecialDatagram(
                        kind, did, base + off, payload, decoded, str(exc)
                    )
        elif isinstance(decoded, PartNumberDatagram):
            self.part_number = decoded
        elif isinstance(decoded, SerialNumberDatagram):
            self.serial_number = decoded
        elif isinstance(decoded, ExtendedErrorDatagram):
            self.extended_error = decoded
        return changed

    def pop_specials(self) -> list[SpecialDatagram]:
        """Special datagrams found since the previous call, in stream order."""
        out, self._specials = self._specials, []
        return out

    def finish(self) -> int:
        """End of stream: count the pending bytes as skipped and drop them; returns their number."""
        n = len(self._st.buf)
        self.counters.skipped_bytes += n
        self._st.base += n
        self._st.buf = bytearray()
        self._st.trail = 0
        return n


@functools.lru_cache(maxsize=32)
def _scales(cfg: Stim300Config) -> tuple[F64, F64]:
    return cfg.scales()


def _convert(rows: I64, configs: Sequence[Stim300Config], cfg_idx: I64) -> SampleBatch:
    """Raw counts -> native and SI units, vectorised (sec. 3)."""
    native = np.empty(rows.shape, dtype=np.float64)
    si = np.empty(rows.shape, dtype=np.float64)
    values = rows.astype(np.float64)
    for ci, cfg in enumerate(configs):
        sel = cfg_idx == ci if len(configs) > 1 else slice(None)
        n_scale, s_scale = _scales(cfg)
        v = values[sel]
        if cfg.aux_signed:
            raw = rows[sel, 24]
            v[:, 24] = np.where(raw >= 0x800000, raw - 0x1000000, raw)
        native[sel] = v * n_scale
        si[sel] = v * s_scale
    return SampleBatch(rows, native, si, tuple(configs), cfg_idx)


class CounterGapDetector:
    """Dropped-datagram detection from the 8-bit counter (sec. 6 pitfall 10).

    The step per datagram is not certain (2000/fs per the datasheet, +1 in one driver), so it
    is learned as the most common difference over the first ``learn`` datagrams.
    """

    def __init__(self, learn: int = 8) -> None:
        if learn < 2:
            raise ValueError(f"learn must be >= 2, got {learn}")
        self.learn = learn
        self.step: int | None = None
        self.gaps = 0
        self.missing = 0
        self._diffs: list[int] = []
        self._last: int | None = None

    def update(self, counter: int) -> int:
        """Feed the next counter; returns how many datagrams were missed before it."""
        last, self._last = self._last, counter & 0xFF
        if last is None:
            return 0
        diff = (counter - last) & 0xFF
        if self.step is None:
            self._diffs.append(diff)
            if len(self._diffs) >= self.learn:
                self.step = max(set(self._diffs), key=self._diffs.count) or 1
            return 0
        if diff == self.step:
            return 0
        missed = max(round(diff / self.step) - 1, 0) if diff else 0
        self.gaps += 1
        self.missing += missed
        return missed

    def reset(self) -> None:
        self._last = None


def _quantise(values: object, lsb: float, lo: int, hi: int, what: str, n: int) -> I64:
    a = np.asarray(values, dtype=np.float64)
    if not np.isfinite(a).all():
        raise Stim300Error(f"{what}: values must be finite")
    counts = np.rint(np.broadcast_to(a, (n,) + a.shape[1:]) / lsb)
    return np.clip(counts, lo, hi).astype(np.int64)


def _ints(values: object, lo: int, hi: int, what: str, n: int) -> I64:
    a = np.broadcast_to(np.asarray(values, dtype=np.int64), (n,))
    if (a < lo).any() or (a > hi).any():
        raise Stim300Error(f"{what} must be in [{lo}, {hi}]")
    return a


def encode_stream(
    datagram_id: int,
    *,
    gyro: object,
    acc: object = None,
    incl: object = None,
    temp_gyro_c: object = None,
    temp_acc_c: object = None,
    temp_incl_c: object = None,
    aux_v: object = None,
    ext_raw: object = None,
    status_gyro: object = 0,
    status_acc: object = 0,
    status_incl: object = 0,
    status_temp: object = 0,
    status_ext: object = 0,
    counter: object = 0,
    latency_us: object = 0,
    config: Stim300Config | None = None,
    crlf: bool | None = None,
) -> bytes:
    """Encode N normal datagrams from SI values (arrays of shape (N, 3) / (N,), or scalars).

    The inverse of the decoder with the same scale factors: each value is quantised to the
    nearest count and saturated to the field's range, like the unit's own output. ``counter``
    is taken modulo 256. ``aux_v`` (volts, per ``config.aux_signed``) or ``ext_raw`` (the raw
    24-bit field) fills an AUX block; PPS blocks take ``ext_raw``. ``crlf`` defaults to
    ``config.crlf``. Raises ``Stim300Error`` for an unknown identifier, a missing or
    unexpected block, or non-finite values.
    """
    spec = NORMAL_DATAGRAMS.get(datagram_id)
    if spec is None:
        raise Stim300Error(f"0x{datagram_id:02X} is not a normal-mode datagram identifier")
    cfg = config if config is not None else Stim300Config()
    crlf = cfg.crlf if crlf is None else crlf
    g = np.atleast_2d(np.asarray(gyro, dtype=np.float64))
    if g.shape[1:] != (3,):
        raise Stim300Error(f"gyro must have shape (N, 3) or (3,), got {g.shape}")
    n = g.shape[0]
    _, si = cfg.scales()
    given = {
        "acc": acc,
        "incl": incl,
        "temp_gyro": temp_gyro_c,
        "temp_acc": temp_acc_c,
        "temp_incl": temp_incl_c,
    }
    wanted = {
        "acc": spec.has_acc,
        "incl": spec.has_incl,
        "temp_gyro": "gyro" in spec.temp_clusters,
        "temp_acc": "acc" in spec.temp_clusters,
        "temp_incl": "incl" in spec.temp_clusters,
    }
    for name, present in wanted.items():
        if present and given[name] is None:
            raise Stim300Error(f"datagram 0x{datagram_id:02X} needs {name} values")
        if not present and given[name] is not None:
            raise Stim300Error(f"datagram 0x{datagram_id:02X} carries no {name} block")
    s24 = (-(1 << 23), (1 << 23) - 1)
    s16 = (-(1 << 15), (1 << 15) - 1)
    fields: dict[str, I64] = {}
    blocks: list[tuple[str, object, int, tuple[int, int]]] = [
        ("gyro", g, 0, s24),
        ("acc", acc, 4, s24),
        ("incl", incl, 8, s24),
        ("temp_gyro", temp_gyro_c, 12, s16),
        ("temp_acc", temp_acc_c, 16, s16),
        ("temp_incl", temp_incl_c, 20, s16),
    ]
    for name, values, col, rng in blocks:
        if values is None:
            continue
        arr = np.asarray(values, dtype=np.float64)
        if arr.shape[-1:] != (3,):
            raise Stim300Error(f"{name} must have shape (N, 3) or (3,), got {arr.shape}")
        q = np.empty((n, 3), dtype=np.int64)
        for a in range(3):
            q[:, a] = _quantise(arr[..., a], float(si[col + a]), rng[0], rng[1], name, n)
            fields[f"{name}_{'xyz'[a]}"] = q[:, a]
    fields["status_gyro"] = _ints(status_gyro, 0, 255, "status_gyro", n)
    fields["status_acc"] = _ints(status_acc, 0, 255, "status_acc", n)
    fields["status_incl"] = _ints(status_incl, 0, 255, "status_incl", n)
    st = np.asarray(status_temp, dtype=np.int64)
    n_temp = len(spec.temp_clusters)
    if n_temp and st.ndim and st.shape[-1] != n_temp:
        raise Stim300Error(f"status_temp needs one STATUS per temperature block ({n_temp})")
    for k, cluster in enumerate(spec.temp_clusters):
        per_block = st if st.ndim == 0 else st[..., k]
        fields[f"status_temp_{cluster}"] = _ints(per_block, 0, 255, "status_temp", n)
    if spec.ext is not None:
        if spec.ext == "aux" and aux_v is not None:
            if cfg.aux_signed:
                raw = _quantise(aux_v, AUX_LSB_V, s24[0], s24[1], "aux_v", n) & 0xFFFFFF
            else:
                raw = _quantise(aux_v, AUX_LSB_V, 0, (1 << 24) - 1, "aux_v", n)
        elif ext_raw is not None:
            raw = _ints(ext_raw, 0, (1 << 24) - 1, "ext_raw", n)
        else:
            raise Stim300Error(f"datagram 0x{datagram_id:02X} needs aux_v or ext_raw")
        fields[spec.ext] = raw
        fields[f"status_{spec.ext}"] = _ints(status_ext, 0, 255, "status_ext", n)
    elif aux_v is not None or ext_raw is not None:
        raise Stim300Error(f"datagram 0x{datagram_id:02X} carries no AUX/PPS block")
    fields["counter"] = np.broadcast_to(np.asarray(counter, dtype=np.int64), (n,)) & 0xFF
    fields["latency_us"] = _ints(latency_us, 0, 0xFFFF, "latency_us", n)
    length = spec.bytes_before_crc
    mat = np.zeros((n, length + 4 + 2 * bool(crlf)), dtype=np.uint8)
    mat[:, 0] = datagram_id
    for fs in spec.layout():
        if fs.name in ("identifier", "crc32"):
            continue
        v = fields[fs.name] & ((1 << (8 * fs.size)) - 1)
        for j in range(fs.size):
            mat[:, fs.offset + j] = (v >> (8 * (fs.size - 1 - j))) & 0xFF
    crc = np.zeros(n, dtype=np.int64)
    _crc_rows(mat, length, _CRC_TABLE, crc)
    for j in range(4):
        mat[:, length + j] = (crc >> (8 * (3 - j))) & 0xFF
    if crlf:
        mat[:, length + 4] = 0x0D
        mat[:, length + 5] = 0x0A
    return mat.tobytes()


def encode_datagram(datagram_id: int, **values: object) -> bytes:
    """Encode one normal datagram from SI values; keywords as ``encode_stream`` with scalars
    and 3-vectors (``gyro=(wx, wy, wz)`` in rad/s, ``acc=...`` in m/s^2, ``aux_v=1.3``, ...).

    This is what the simulator writes on its pty: the same scaling and quantisation as the
    decoder, so ``decode(encode(x))`` equals ``x`` to within half a count.
    """
    return encode_stream(datagram_id, **values)  # type: ignore[arg-type]


def encode_special(datagram_id: int, payload: bytes) -> bytes:
    """Frame a special datagram (identifier, payload, CRC; CR/LF for the CR/LF identifiers)."""
    if datagram_id not in SPECIAL_DATAGRAMS:
        raise Stim300Error(f"0x{datagram_id:02X} is not a special datagram identifier")
    kind, crlf = SPECIAL_DATAGRAMS[datagram_id]
    want = SPECIAL_BYTES_BEFORE_CRC[kind] - 1
    if len(payload) != want:
        raise Stim300Error(f"{kind.value} payload must be {want} bytes, got {len(payload)}")
    covered = bytes([datagram_id]) + bytes(payload)
    out = covered + stim300_crc(covered).to_bytes(4, "big")
    return out + b"\r\n" if crlf else out


def encode_configuration(cfg: ConfigurationDatagram, crlf: bool = False) -> bytes:
    """The Configuration datagram (0xBC, or 0xBD with CR/LF) a unit would send for ``cfg``."""
    return encode_special(0xBD if crlf else 0xBC, cfg.to_payload())

"""A STIM300 on a pseudo-terminal, for integration tests, benchmarks and the simulator.

A writer thread emits real datagrams (``codec.encode_stream``) on the master side of a pty at
the sample rate; the driver opens the slave side through a stable symlink, exactly as it would
open ``/dev/ttyUSB0``. The emulator answers the normal-mode commands ``C``, ``N`` and ``I``
with the special datagram in place of the next normal datagram, and a minimal service mode
(``SERVICEMODE`` ... ``x N``). ``vanish`` closes the pty (the port disappears: the driver sees
a hang-up) and ``reappear`` creates a new pty and re-points the symlink.

Writes are non-blocking like a real UART: bytes that do not fit in the pty buffer are dropped
and counted in ``bytes_dropped`` (a driver that falls behind loses data, it cannot stall the
device).
"""

from __future__ import annotations

import collections
import contextlib
import os
import threading
import time
import tty
from collections.abc import Callable
from pathlib import Path

import numpy as np

from usm_autonomy.drivers.depth import DepthCalibration
from usm_autonomy.drivers.stim300.codec import encode_configuration, encode_special, encode_stream
from usm_autonomy.drivers.stim300.protocol import (
    NORMAL_DATAGRAMS,
    SERVICE_MODE_EXIT_LINE,
    Stim300Config,
)
from usm_autonomy.drivers.stim300.special import (
    ConfigurationDatagram,
    PartNumberDatagram,
    SerialNumberDatagram,
)

__all__ = ["Stim300Emulator", "default_datagrams"]

#: make_datagrams(first_index, count) -> the bytes of datagrams first_index .. first_index+count-1
DatagramSource = Callable[[int, int], bytes]


def default_datagrams(
    datagram_id: int = 0xAF,
    config: Stim300Config | None = None,
    depth_m: float = 2.0,
    counter_step: int = 16,
) -> DatagramSource:
    """A source of plausible datagrams: a slow rotation, gravity on +z, 25 degC, a fixed depth.

    The latency field carries the datagram index modulo 65536 (for latency measurements).
    """
    spec = NORMAL_DATAGRAMS[datagram_id]
    cfg = config if config is not None else Stim300Config()
    aux_v = DepthCalibration().voltage_v(depth_m)

    def make(first: int, count: int) -> bytes:
        i = np.arange(first, first + count)
        t = i / 125.0
        gyro = np.stack([0.01 * np.sin(t), 0.02 * np.cos(t), 0.005 * np.ones_like(t)], axis=1)
        fields: dict[str, object] = {"gyro": gyro}
        if spec.has_acc:
            fields["acc"] = np.tile([0.05, -0.02, 9.80665], (count, 1))
        if spec.has_incl:
            fields["incl"] = np.tile([0.0, 0.0, 9.80665], (count, 1))
        for cluster in spec.temp_clusters:
            fields[f"temp_{cluster}_c"] = np.full((count, 3), 25.0)
        if spec.ext == "aux":
            fields["aux_v"] = np.full(count, aux_v)
        elif spec.ext == "pps":
            fields["ext_raw"] = np.zeros(count, dtype=np.int64)
        return encode_stream(
            datagram_id,
            counter=i * counter_step,
            latency_us=i & 0xFFFF,
            config=cfg,
            **fields,  # type: ignore[arg-type]
        )

    return make


class Stim300Emulator:
    """See the module docstring. Use as a context manager or call ``start``/``close``."""

    def __init__(
        self,
        link: Path,
        *,
        rate_hz: float = 125.0,
        datagram_id: int = 0xAF,
        source: DatagramSource | None = None,
        configuration: ConfigurationDatagram | None = None,
        per_write: int = 1,
        time_scale: float = 1.0,
        answer_commands: bool = True,
        log_writes: int = 0,
    ) -> None:
        if rate_hz <= 0 or per_write < 1 or time_scale <= 0:
            raise ValueError("rate_hz, per_write and time_scale must be positive")
        self.link = Path(link)
        self.rate_hz = rate_hz
        self.datagram_id = datagram_id
        self.source = source if source is not None else default_datagrams(datagram_id)
        self.configuration = configuration or ConfigurationDatagram(firmware_revision=12)
        self.per_write = per_write
        self.time_scale = time_scale
        self.answer_commands = answer_commands
        self.index = 0  # next datagram index
        self.bytes_written = 0
        self.bytes_dropped = 0
        self.commands: list[bytes] = []
        #: (first index, count, perf_counter_ns just before the write, bytes written so far)
        self.writes: collections.deque[tuple[int, int, int, int]] = collections.deque(
            maxlen=log_writes or None
        )
        self._log = log_writes > 0
        self._master: int | None = None
        self._slave: int | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._paused = threading.Event()
        self._thread: threading.Thread | None = None
        self._rx = bytearray()
        self._service = False
        self._pending: list[bytes] = []

    # -- pty management ---------------------------------------------------------------------
    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        tmp = self.link.with_name(self.link.name + ".tmp")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        tmp.symlink_to(os.ttyname(slave))
        os.replace(tmp, self.link)  # atomic re-point
        with self._lock:
            self._master, self._slave = master, slave
            self._rx.clear()
            self._service = False

    def _close_pty(self) -> None:
        with self._lock:
            master, slave = self._master, self._slave
            self._master = self._slave = None
        for fd in (master, slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)

    def start(self) -> Stim300Emulator:
        self._open_pty()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="stim300-emulator", daemon=True)
        self._thread.start()
        return self

    def vanish(self) -> None:
        """Close the pty: the port disappears under the driver."""
        self._paused.set()
        self._close_pty()

    def reappear(self) -> None:
        """A new pty behind the same symlink, and datagrams again."""
        self._open_pty()
        self._paused.clear()

    def pause(self) -> None:
        """Stop sending without closing the port (silence)."""
        self._paused.set()

    def resume(self) -> None:
        self._paused.clear()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._close_pty()
        with contextlib.suppress(FileNotFoundError):
            self.link.unlink()

    def __enter__(self) -> Stim300Emulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the device -------------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        with self._lock:
            fd = self._master
            if fd is None:
                return
            try:
                n = os.write(fd, data)
            except BlockingIOError:
                n = 0
            except OSError:
                return
        self.bytes_written += n
        self.bytes_dropped += len(data) - n

    def _handle_input(self) -> None:
        with self._lock:
            fd = self._master
            if fd is None:
                return
            try:
                data = os.read(fd, 4096)
            except (BlockingIOError, OSError):
                return
        self._rx += data
        while b"\r" in self._rx:
            line, _, rest = bytes(self._rx).partition(b"\r")
            self._rx = bytearray(rest)
            self.commands.append(line)
            self._command(line.strip())

    def _command(self, cmd: bytes) -> None:
        if not self.answer_commands:
            return
        if self._service:
            if cmd in (b"x N", b"x n"):
                self._service = False
                self._write(SERVICE_MODE_EXIT_LINE + b"\r\n")
            else:
                self._write(b"\r\n" + cmd + b": OK\r\n>")
            return
        if cmd == b"SERVICEMODE":
            self._service = True
            self._write(
                b"\r\nSTIM300 SERVICE MODE\r\nREVISION " + self.configuration.revision.encode()
            )
            self._write(b"\r\n>")
        elif cmd == b"C":
            self._pending.append(encode_configuration(self.configuration))
        elif cmd == b"N":
            part = PartNumberDatagram("84167-000012-0301", self.configuration.revision)
            self._pending.append(encode_special(0xB1, part.to_payload()))
        elif cmd == b"I":
            self._pending.append(
                encode_special(0xB5, SerialNumberDatagram("N25581846020020").to_payload())
            )

    def _run(self) -> None:
        period = self.per_write / (self.rate_hz * self.time_scale)
        next_t = time.perf_counter()
        while not self._stop.is_set():
            self._handle_input()
            if self._paused.is_set() or self._service:
                time.sleep(0.002)
                next_t = time.perf_counter()
                continue
            count = self.per_write
            if self._pending:
                special = self._pending.pop(0)  # replaces the next normal datagram
                self._write(special)
                self.index += 1
                count -= 1
            if count:
                data = self.source(self.index, count)
                t_write = time.perf_counter_ns()
                self._write(data)
                if self._log:
                    self.writes.append((self.index, count, t_write, self.bytes_written))
                self.index += count
            next_t += period
            delay = next_t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.5:
                next_t = time.perf_counter()  # fell far behind (machine stalled): resync

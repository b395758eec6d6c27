"""A virtual STIM300 on a pseudo-terminal, written by the simulator on its own clock.

The simulator's IMU samples (SI, eqs. (4.1)-(4.3)) and pressure voltages (eq. (4.5)) are encoded
as real STIM300 normal-mode datagrams (0xAF: rate, acceleration, inclination, temperatures and
AUX, the rig's configuration) with the drivers' encoder (``drivers.stim300.codec``), so the
daemon's serial driver reads the simulator exactly like hardware: it opens the pty's slave side
through a stable symlink as it would open ``/dev/ttyUSB0``. Unlike the drivers' wall-clock
emulator, nothing here paces itself: the simulator node calls :meth:`write` as each sample falls
due on the sim clock (125 Hz). Writes are non-blocking like a UART: bytes that do not fit in the
pty buffer are dropped and counted.

Frames: the datagram carries the body-frame (FRD) values, i.e. the IMU measurement frame is
taken equal to the body frame as in section 4.2.1; at rest the accelerometers read -g on z.
"""

from __future__ import annotations

import contextlib
import os
import tty
from pathlib import Path
from types import TracebackType

import numpy as np

from usm_autonomy.sim.engine import SensorStep

__all__ = ["VirtualStim300"]


class VirtualStim300:
    """See the module docstring. ``open()`` returns the slave device path."""

    def __init__(
        self,
        link: Path | None = None,
        datagram_id: int = 0xAF,
        temperature_c: float = 25.0,
    ) -> None:
        from usm_autonomy.drivers.stim300.codec import encode_stream  # the drivers' encoder
        from usm_autonomy.drivers.stim300.protocol import NORMAL_DATAGRAMS, Stim300Config

        if datagram_id not in NORMAL_DATAGRAMS:
            raise ValueError(f"0x{datagram_id:02X} is not a STIM300 normal datagram")
        self._encode = encode_stream
        self.spec = NORMAL_DATAGRAMS[datagram_id]
        self.config = Stim300Config(datagram_id=datagram_id)
        self.link = Path(link) if link is not None else None
        self.datagram_id = datagram_id
        self.temperature_c = temperature_c
        self.bytes_written = 0
        self.bytes_dropped = 0
        self.datagrams = 0
        self._master: int | None = None
        self._slave: int | None = None
        self.path = ""

    def open(self) -> str:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.path = os.ttyname(slave)
        if self.link is not None:
            tmp = self.link.with_name(self.link.name + ".tmp")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            tmp.symlink_to(self.path)
            tmp.replace(self.link)
        return self.path

    def encode(self, step: SensorStep, start: int = 0, stop: int | None = None) -> bytes:
        """Datagrams of samples ``start:stop`` of a sensor step."""
        sl = slice(start, stop)
        gyro = step.imu.omega_rad_s[sl]
        n = gyro.shape[0]
        fields: dict[str, object] = {"gyro": gyro}
        if self.spec.has_acc:
            fields["acc"] = step.imu.accel_m_s2[sl]
        if self.spec.has_incl:
            fields["incl"] = step.imu.accel_m_s2[sl]
        for cluster in self.spec.temp_clusters:
            fields[f"temp_{cluster}_c"] = np.full((n, 3), self.temperature_c)
        if self.spec.ext == "aux":
            fields["aux_v"] = step.voltage_v[sl]
        elif self.spec.ext == "pps":
            fields["ext_raw"] = np.zeros(n, dtype=np.int64)
        return self._encode(
            self.datagram_id,
            counter=step.counters[sl],
            config=self.config,
            **fields,  # type: ignore[arg-type]
        )

    def write(self, step: SensorStep, start: int = 0, stop: int | None = None) -> int:
        """Encode and write samples ``start:stop``; returns the bytes written."""
        if self._master is None:
            raise RuntimeError("VirtualStim300 is not open")
        data = self.encode(step, start, stop)
        self.datagrams += (stop if stop is not None else step.imu.t_s.shape[0]) - start
        try:
            n = os.write(self._master, data)
        except BlockingIOError:
            n = 0
        self.bytes_written += n
        self.bytes_dropped += len(data) - n
        return n

    def close(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        if self.link is not None and self.link.is_symlink():
            with contextlib.suppress(FileNotFoundError):
                self.link.unlink()

    def __enter__(self) -> VirtualStim300:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

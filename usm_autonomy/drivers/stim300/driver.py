"""STIM300 driver node: pyserial port read in the event loop, ImuSample on IMU, depth on DEPTH.

The port is opened with ``serial.Serial(port, baud, timeout=0)`` and its file descriptor is
watched with ``loop.add_reader``: every time bytes are waiting the callback drains them at once
and decodes everything complete, so the driver never falls behind the device (the failure of
thesis figure 5.7, where a node that read slower than the IMU wrote drifted to a ~1 s offset)
and never blocks the loop. Timestamps are host receive time (``ctx.clock``) minus the on-wire
time from the datagram's first byte to the end of the read (``ArrivalTimestamper``); a
sync-board source can feed raw datagrams with its own stamper through ``ingest``.

Start-up: after opening, the driver sends ``C<CR>`` (a normal-mode command: no service mode
needed) and holds samples until the Configuration datagram has set the units and the
accelerometer range, or ``config_timeout_s`` has passed (then the configured defaults are
used). Faults: a read error or hang-up (port vanished) reports DEGRADED at once, publishes
``Event(source="drivers", name="imu_lost")`` on EVENTS and reconnects with exponential
back-off; silence longer than ``silence_timeout_s`` does the same without closing the port.
"""

from __future__ import annotations

import asyncio
import contextlib
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from usm_autonomy.config.schema import DepthSection, ImuSection
from usm_autonomy.core.messages import DepthSample, Event, HealthLevel, ImuSample
from usm_autonomy.core.node import Node, NodeContext, RestartPolicy
from usm_autonomy.core.topics import DEPTH, EVENTS, IMU
from usm_autonomy.drivers.depth import DepthCalibration
from usm_autonomy.drivers.stim300.codec import (
    CounterGapDetector,
    Sample,
    SampleBatch,
    Stim300Decoder,
)
from usm_autonomy.drivers.stim300.emulator import default_datagrams
from usm_autonomy.drivers.stim300.protocol import (
    HAS_ACC,
    HAS_AUX,
    SERVICE_MODE_ENTER,
    SERVICE_MODE_EXIT,
    SERVICE_MODE_EXIT_LINE,
    TEMP_GYRO,
    AccUnit,
    GyroUnit,
    Stim300Config,
    normal_command,
    status_health,
)

if TYPE_CHECKING:
    from usm_autonomy.config.loader import Config

__all__ = [
    "ArrivalTimestamper",
    "Stim300Options",
    "Stim300Node",
    "Stim300PortError",
    "ServiceModeError",
    "to_imu_sample",
    "imu_arrays",
    "stim300_nodes",
]

F64 = npt.NDArray[np.float64]
_NAN3 = np.full(3, np.nan)
_NAN3.setflags(write=False)


def _has_marker(text: bytearray, marker: bytes) -> bool:
    """The service-mode prompt is a '>' at the start of a line (a binary datagram finishing
    before the switch may contain 0x3E anywhere); other markers match anywhere."""
    if marker == b">":
        return re.search(rb"[\r\n]>", text) is not None
    return marker in text


def _warm_up() -> None:
    """Run the codec once (Numba loads or compiles its kernels on first use)."""
    Stim300Decoder().feed(default_datagrams(0xAF)(0, 2))


class Stim300PortError(ConnectionError):
    """The serial port could not be opened."""


class ServiceModeError(RuntimeError):
    """The unit did not answer a service-mode exchange as expected."""


class ArrivalTimestamper:
    """Sample time from host arrival: ``t_rx - bytes_since_start * byte_time - latency``.

    ``bytes_since_start`` counts from the datagram's identifier to the last byte of the read,
    so the stamp is the start of transmission, which follows the sample tick (TOV falling) by
    at most 80 us (reference sec. 6 pitfall 12). ``latency_ns`` can remove a known constant
    (filter group delay, sec. 3.2).
    """

    def __init__(self, baudrate: int, bits_per_byte: int = 10, latency_ns: int = 0) -> None:
        if baudrate <= 0 or bits_per_byte <= 0:
            raise ValueError(
                f"baudrate and bits_per_byte must be > 0, got {baudrate}, {bits_per_byte}"
            )
        self.byte_ns = bits_per_byte * 1e9 / baudrate
        self.latency_ns = int(latency_ns)

    def __call__(self, t_rx_ns: int, bytes_since_start: int) -> int:
        return t_rx_ns - int(round(bytes_since_start * self.byte_ns)) - self.latency_ns


@dataclass(frozen=True, slots=True)
class Stim300Options:
    """Driver settings beyond ``ImuSection`` (port, baud rate, sample rate)."""

    config: Stim300Config = field(default_factory=Stim300Config)  # before the unit's own
    request_config: bool = True  # send C<CR> after every (re)connect
    config_timeout_s: float = 0.5
    silence_timeout_s: float = 0.1
    reconnect_initial_s: float = 0.05
    reconnect_max_s: float = 2.0
    latency_ns: int = 0
    bits_per_byte: int = 10  # 8N1

    def __post_init__(self) -> None:
        for name in ("config_timeout_s", "silence_timeout_s", "reconnect_initial_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.reconnect_max_s < self.reconnect_initial_s:
            raise ValueError("reconnect_max_s must be >= reconnect_initial_s")


def to_imu_sample(sample: Sample, t_ns: int, config: Stim300Config) -> ImuSample:
    """An ``ImuSample`` from one decoded datagram: rates in rad/s, specific force in m/s^2.

    Incremental angle/velocity outputs are divided by the sample period; integrated outputs
    cannot be turned into rates sample by sample and raise ``ValueError``.
    """
    g, a = _factors(config)
    omega = np.array(sample.gyro) * g
    accel = _NAN3 if sample.acc is None else np.array(sample.acc) * a
    tg = sample.temp_gyro_c
    temp = (tg[0] + tg[1] + tg[2]) / 3.0 if tg is not None else float("nan")
    return ImuSample(
        t_ns=t_ns,
        omega_rad_s=omega,
        accel_m_s2=accel,
        counter=sample.counter,
        temperature_c=temp,
        status=sample.status_any,
    )


def _factors(cfg: Stim300Config) -> tuple[float, float]:
    """Multipliers turning the gyro and accelerometer outputs into rad/s and m/s^2."""
    rate = cfg.sample_rate_hz or 0.0
    if cfg.gyro_unit in (GyroUnit.ANGULAR_RATE, GyroUnit.AVERAGE_ANGULAR_RATE):
        g = 1.0
    elif cfg.gyro_unit is GyroUnit.INCREMENTAL_ANGLE and rate > 0:
        g = rate
    else:
        raise ValueError(
            f"gyro output unit {cfg.gyro_unit.name} (rate {rate}) has no per-sample rate"
        )
    if cfg.acc_unit in (AccUnit.ACCELERATION, AccUnit.AVERAGE_ACCELERATION):
        a = 1.0
    elif cfg.acc_unit is AccUnit.INCREMENTAL_VELOCITY and rate > 0:
        a = rate
    else:
        raise ValueError(f"acc output unit {cfg.acc_unit.name} has no per-sample value")
    return g, a


def imu_arrays(batch: SampleBatch) -> tuple[F64, F64, F64]:
    """Rates (N, 3) rad/s, specific force (N, 3) m/s^2 (NaN without an accelerometer block)
    and the mean gyro temperature (N,) degC (NaN without one) of a decoded batch, vectorised.

    Raises ``ValueError`` for integrated output units (no per-sample rate).
    """
    n = len(batch)
    si = batch.si
    omega = np.empty((n, 3))
    accel = np.empty((n, 3))
    for ci, cfg in enumerate(batch.configs):
        if len(batch.configs) == 1:
            g, a = _factors(cfg)
            omega[:] = si[:, 0:3] * g
            accel[:] = si[:, 4:7] * a
            break
        rows = batch.config_index == ci
        if bool(rows.any()):
            g, a = _factors(cfg)
            omega[rows] = si[rows, 0:3] * g
            accel[rows] = si[rows, 4:7] * a
    flags = batch.flags
    accel[(flags & HAS_ACC) == 0] = np.nan
    temp = si[:, 12:15].mean(axis=1)
    temp[(flags & TEMP_GYRO) == 0] = np.nan
    return omega, accel, temp


class Stim300Node(Node):
    """The STIM300 on a serial port (the simulator serves a pty at the same path)."""

    name = "stim300"
    boot_step = "hardware"
    restart_policy = RestartPolicy(max_restarts=10)

    def __init__(
        self,
        ctx: NodeContext,
        imu: ImuSection | None = None,
        depth: DepthSection | DepthCalibration | None = None,
        *,
        options: Stim300Options | None = None,
        stamper: Callable[[int, int], int] | None = None,
        name: str | None = None,
    ) -> None:
        super().__init__(ctx, name)
        self.imu_cfg = imu if imu is not None else ImuSection()
        if isinstance(depth, DepthSection):
            depth = DepthCalibration.from_section(depth)
        self.depth_cal = depth if depth is not None else DepthCalibration()
        self.opts = options if options is not None else Stim300Options()
        base = self.opts.config.replace(sample_rate_hz=self.imu_cfg.rate_hz)
        self.decoder = Stim300Decoder(base)
        self.stamper = stamper or ArrivalTimestamper(
            self.imu_cfg.baudrate, self.opts.bits_per_byte, self.opts.latency_ns
        )
        self.gaps = CounterGapDetector()
        self.published = 0
        self.held = 0  # samples decoded before the configuration was known (not published)
        self.dropped_startup = 0  # samples with the start-up STATUS bit (data not yet valid)
        self.reconnects = 0
        self.health_level = HealthLevel.OK
        self.health_message = ""
        self._ser: object | None = None
        self._fd: int | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._lost = asyncio.Event()
        self._ready = asyncio.Event()
        self._config_deadline = 0.0
        self._config_known = not self.opts.request_config
        self._last_rx = 0.0
        self._conn_problem = ""
        self._status_problem: tuple[HealthLevel, str] = (HealthLevel.OK, "")
        self._reported: tuple[HealthLevel, str] | None = None
        self._announced_lost = False
        self._service: asyncio.Queue[bytes] | None = None
        self._data_since_open = False

    # -- lifecycle --------------------------------------------------------------------------
    async def configure(self) -> None:
        self._loop = asyncio.get_running_loop()
        # Load the compiled codec kernels off the loop, so the first read does not stall it.
        await self._loop.run_in_executor(None, _warm_up)
        self._open()

    async def wait_ready(self) -> None:
        """Return after the first valid sample has been published."""
        await self._ready.wait()

    async def run(self) -> None:
        if self._loop is None:
            self._loop = asyncio.get_running_loop()
        backoff = self.opts.reconnect_initial_s
        while True:
            if self._ser is None:
                try:
                    self._open()
                except Stim300PortError as exc:
                    self.log.debug("reconnect failed (%s); next try in %.2f s", exc, backoff)
                    await asyncio.sleep(backoff)
                    backoff = min(backoff * 2.0, self.opts.reconnect_max_s)
                    continue
                self.reconnects += 1
            try:
                await asyncio.wait_for(self._lost.wait(), self.opts.silence_timeout_s / 4)
            except TimeoutError:
                self._check_silence()
                continue
            # The port was lost: back off before reopening, and keep backing off while new
            # connections die before delivering a sample.
            if self._data_since_open:
                backoff = self.opts.reconnect_initial_s
            await asyncio.sleep(backoff)
            backoff = min(backoff * 2.0, self.opts.reconnect_max_s)

    async def stop(self) -> None:
        self._close()

    # -- port handling ----------------------------------------------------------------------
    def _open(self) -> None:
        import serial

        port = self.imu_cfg.port
        try:
            ser = serial.Serial(port, self.imu_cfg.baudrate, timeout=0, write_timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise Stim300PortError(f"cannot open STIM300 port {port}: {exc}") from exc
        assert self._loop is not None
        self._ser = ser
        self._fd = ser.fileno()
        self._lost.clear()
        self._data_since_open = False
        self.decoder.finish()  # bytes of a previous connection are not continued
        self.gaps.reset()
        self._last_rx = self._loop.time()
        self._loop.add_reader(self._fd, self._on_readable)
        if self.opts.request_config:
            self._config_known = False
            self._config_deadline = self._loop.time() + self.opts.config_timeout_s
            self._write(normal_command("C"))
        self.log.info("STIM300 port %s open at %d bit/s", port, self.imu_cfg.baudrate)

    def _close(self) -> None:
        ser, self._ser = self._ser, None
        if self._fd is not None and self._loop is not None:
            self._loop.remove_reader(self._fd)
        self._fd = None
        if ser is not None:
            with contextlib.suppress(Exception):
                ser.close()  # type: ignore[attr-defined]

    def _write(self, data: bytes) -> None:
        if self._ser is None:
            raise Stim300PortError("STIM300 port is not open")
        try:
            self._ser.write(data)  # type: ignore[attr-defined]
        except Exception as exc:  # a vanished port: handled like a read error
            self._port_lost(f"write failed: {exc}")

    def _port_lost(self, reason: str) -> None:
        self._close()
        self._conn_problem = f"port {self.imu_cfg.port} lost: {reason}"
        self._update_health()
        self._announce_lost(reason)
        self._lost.set()

    def _announce_lost(self, reason: str) -> None:
        if not self._announced_lost:
            self._announced_lost = True
            self.ctx.bus.publish(
                EVENTS,
                Event(
                    t_ns=self.ctx.clock.now_ns(), source="drivers", name="imu_lost", reason=reason
                ),
            )

    def _check_silence(self) -> None:
        if self._ser is None or self._service is not None or self._loop is None:
            return
        quiet = self._loop.time() - self._last_rx
        if quiet > self.opts.silence_timeout_s and not self._conn_problem:
            self._conn_problem = f"no valid datagram for {quiet * 1e3:.0f} ms"
            self._update_health()
            self._announce_lost(self._conn_problem)

    def _on_readable(self) -> None:
        ser = self._ser
        if ser is None:
            return
        t_rx = self.ctx.clock.now_ns()
        try:
            data = ser.read(max(ser.in_waiting, 1))  # type: ignore[attr-defined]
        except Exception as exc:  # SerialException/OSError: the port vanished
            self._port_lost(str(exc))
            return
        if not data:
            return
        if self._service is not None:
            self._service.put_nowait(data)
            return
        self.ingest(data, t_rx)

    # -- decoding and publishing ------------------------------------------------------------
    def ingest(self, data: bytes, t_rx_ns: int) -> int:
        """Decode ``data`` received at ``t_rx_ns`` and publish the samples; the seam for
        other byte sources (a sync board forwarding raw datagrams). Returns samples published."""
        dec = self.decoder
        batch = dec.feed_batch(data)
        for sp in dec.pop_specials():
            if sp.error:
                self.log.warning("STIM300 %s datagram not understood: %s", sp.kind.value, sp.error)
            elif sp.kind.value == "configuration":
                self._config_known = True
                self.log.info(
                    "STIM300 configuration: datagram 0x%02X, %s Hz, %s g",
                    dec.config.datagram_id or 0,
                    dec.config.sample_rate_hz,
                    dec.config.ranges,
                )
            else:
                self.log.info("STIM300 %s: %s", sp.kind.value, sp.decoded)
        k = len(batch)
        if k == 0:
            return 0
        loop = self._loop
        now = loop.time() if loop is not None else 0.0
        if not self._config_known:
            if loop is not None and now < self._config_deadline:
                self.held += k
                self._last_rx = now
                return 0
            self._config_known = True
            self.log.warning(
                "no STIM300 configuration datagram within %.2f s; decoding with %s",
                self.opts.config_timeout_s,
                dec.config,
            )
        try:
            omega, accel, temp = imu_arrays(batch)
        except ValueError as exc:
            self._status_problem = (HealthLevel.FAILED, str(exc))
            self._update_health()
            return 0
        cfg = dec.config
        if cfg.datagram_id is not None and bool((batch.datagram_id != cfg.datagram_id).any()):
            self.log.debug("datagrams other than the configured 0x%02X", cfg.datagram_id)
        status = batch.status_or
        any_status = bool(status.any())
        samples = batch.samples() if any_status else None
        has_aux = ((batch.flags & HAS_AUX) != 0).tolist()
        aux_v = batch.aux_v
        depth = self.depth_cal.depth_m_array(aux_v).tolist()
        aux_list = aux_v.tolist()
        offsets = batch.offset.tolist()
        counters = batch.counter.tolist()
        statuses = status.tolist()
        temps = temp.tolist()
        end = dec.stream_offset
        stamp = self.stamper
        gaps = self.gaps
        bus = self.ctx.bus
        n = 0
        for i in range(k):
            st = statuses[i]
            if st:
                if st & 0x40:
                    self.dropped_startup += 1
                    continue
                assert samples is not None
                self._status_changed(samples[i])
            elif self._status_problem[0] is not HealthLevel.OK:
                self._status_problem = (HealthLevel.OK, "")
                self._update_health()
            t_ns = stamp(t_rx_ns, end - offsets[i])
            if gaps.update(counters[i]):
                self.log.debug("STIM300 counter gap before counter %d", counters[i])
            bus.publish(
                IMU,
                ImuSample(
                    t_ns=t_ns,
                    omega_rad_s=omega[i],
                    accel_m_s2=accel[i],
                    counter=counters[i],
                    temperature_c=temps[i],
                    status=st,
                ),
            )
            if has_aux[i]:
                bus.publish(DEPTH, DepthSample(t_ns=t_ns, depth_m=depth[i], voltage_v=aux_list[i]))
            n += 1
        if n:
            self._data_since_open = True
            self.published += n
            self._last_rx = now
            if self._conn_problem:
                self._conn_problem = ""
                self._update_health()
                if self._announced_lost:
                    self._announced_lost = False
                    bus.publish(
                        EVENTS,
                        Event(
                            t_ns=t_rx_ns,
                            source="drivers",
                            name="imu_restored",
                            reason=self.imu_cfg.port,
                        ),
                    )
            if self._reported is None:
                self._update_health()
            self._ready.set()
        return n

    def _status_changed(self, s: Sample) -> None:
        level, text = status_health(s.statuses())
        if (level, text) != self._status_problem:
            self._status_problem = (level, text)
            self._update_health()

    def _update_health(self) -> None:
        if self._conn_problem:
            state = (HealthLevel.DEGRADED, self._conn_problem)
        elif self._status_problem[0] is not HealthLevel.OK:
            state = self._status_problem
        else:
            cfg = self.decoder.config
            did = f"0x{cfg.datagram_id:02X}" if cfg.datagram_id is not None else "datagrams"
            state = (HealthLevel.OK, f"streaming {did} at {cfg.sample_rate_hz} Hz")
        if state != self._reported:
            self._reported = state
            self.health_level, self.health_message = state
            self.report(*state)

    # -- service mode -----------------------------------------------------------------------
    async def service_mode(self, commands: list[str], timeout_s: float = 2.0) -> str:
        """Run service-mode commands and return the unit's text (sec. 1.2).

        Flushes the input, sends ``SERVICEMODE``, waits for the ``>`` prompt, sends each
        command and collects its reply up to the next prompt, then leaves with ``x N`` and
        waits for "SYSTEM RETURNING TO NORMAL MODE". Binary decoding pauses meanwhile.
        """
        if self._ser is None:
            raise Stim300PortError("STIM300 port is not open")
        self._service = asyncio.Queue()
        text = bytearray()

        async def until(marker: bytes) -> None:
            deadline = asyncio.get_running_loop().time() + timeout_s
            while not _has_marker(text, marker):
                left = deadline - asyncio.get_running_loop().time()
                if left <= 0:
                    raise ServiceModeError(f"no {marker!r} from the unit within {timeout_s} s")
                try:
                    assert self._service is not None
                    text.extend(await asyncio.wait_for(self._service.get(), left))
                except TimeoutError:
                    continue

        try:
            with contextlib.suppress(Exception):
                self._ser.reset_input_buffer()  # type: ignore[attr-defined]
            self._write(SERVICE_MODE_ENTER)
            await until(b">")
            replies = [bytes(text)]
            for cmd in commands:
                text.clear()
                self._write(cmd.encode("ascii") + b"\r")
                await until(b">")
                replies.append(bytes(text))
            text.clear()
            self._write(SERVICE_MODE_EXIT)
            await until(SERVICE_MODE_EXIT_LINE)
            tail = bytes(text).split(SERVICE_MODE_EXIT_LINE, 1)[1].lstrip(b".\r\n")
        finally:
            self._service = None
            self.decoder.finish()
            if self._loop is not None:
                self._last_rx = self._loop.time()
        if tail:
            self.ingest(tail, self.ctx.clock.now_ns())
        return b"".join(replies).decode("ascii", errors="replace")


def stim300_nodes(cfg: Config, ctx: NodeContext) -> list[Node]:
    """``NODE_FACTORIES`` entry: the STIM300 node on ``sensors.imu.port`` when the daemon
    reads real sensors (``daemon.source = "hardware"``); none otherwise."""
    if cfg.daemon.daemon.source != "hardware" or cfg.sensors.imu.via != "serial":
        return []
    return [Stim300Node(ctx, cfg.sensors.imu, cfg.sensors.depth)]

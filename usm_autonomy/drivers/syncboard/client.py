"""Asyncio UDP client of the Teensy sync board (thesis section 5.1.1, fig. 5.4).

The thin shell around the pure modules of this package: every datagram from the board is
decoded (``protocol.decode``; one frame per datagram, a datagram that is not a valid frame is
counted by error kind and skipped, never raised), checked against the sequence tracker and the
reboot detector (``link_monitor``) and handed to a :class:`SyncBoardListener`. A task sends
NTP-style TIME_SYNC_REQUESTs (a burst after start-up and after every reboot, then a steady
rate); each reply gives one exchange for ``ClockSyncEstimator``, whose model (offset, drift,
outlier rejection by the error bounds of each exchange) maps board time to host time::

    rtt = (t4 - t1) - (t3 - t2),   offset = ((t1 + t4) - (t2 + t3)) / 2      (host - board)

Host time is the node clock (``Clock.now_ns``): t1 is read just before the request is sent,
t4 as the first thing when a datagram is delivered. Commands (trigger ratio, lights, the
camera-offset routine) wait for the board's ACK and are resent when it does not come.

A board reboot (new boot id, or board clock/pulse counter jumping back) resets the sequence
tracker and the estimator and is reported; frames of the previous boot still in flight (UDP
reorders) are dropped for a grace period so they cannot corrupt the new clock model. A second
task watches for silence: no valid frame for ``silence_timeout_s`` calls ``on_silence``, the
next frame ``on_recovered``.

The client talks to its socket through :class:`BoardTransport` (send, close); ``start`` opens
a UDP endpoint with ``loop.create_datagram_endpoint`` (a local address, or an existing socket,
e.g. one of two UDP sockets connected to each other); ``attach`` takes any other transport.
Nothing here blocks the event loop.
"""

from __future__ import annotations

import asyncio
import logging
import socket
from dataclasses import dataclass, field
from typing import Any, Protocol

from usm_autonomy.core.clock import Clock
from usm_autonomy.drivers.syncboard import protocol as p
from usm_autonomy.drivers.syncboard.clock_sync import (
    ClockModel,
    ClockSyncError,
    ClockSyncEstimator,
)
from usm_autonomy.drivers.syncboard.link_monitor import RebootDetector, SequenceTracker
from usm_autonomy.drivers.syncboard.settings import SyncBoardClientSection
from usm_autonomy.drivers.syncboard.topics import SyncBoardStatus

__all__ = [
    "SyncBoardClientError",
    "CommandRejected",
    "CommandTimeout",
    "BoardTransport",
    "UdpBoardTransport",
    "SyncBoardListener",
    "RebootInfo",
    "ClientCounters",
    "SyncBoardClient",
]

_NS_PER_S = 1_000_000_000
_U32 = 1 << 32
_REFIT_PERIOD_NS = 500_000_000  # steady-state refits of the model (~1.6 ms CPU at 1024)
_MAX_PENDING_SYNC = 4096
_FENCE_TIME_US = 1_000_000  # an old-boot frame is this far ahead of the new boot's clock
_FENCE_SEQ = 1024
_HOST_TYPES = (
    p.TimeSyncRequest,
    p.SetTriggerRatio,
    p.SetLight,
    p.StartOffsetCalibration,
    p.StopOffsetCalibration,
    p.GetStatus,
)


class SyncBoardClientError(ValueError):
    """A command value outside what the board accepts, or a client used before ``start``."""


class CommandRejected(SyncBoardClientError):
    """The board answered a command with an ACK result other than OK."""

    def __init__(self, message: str, result: int) -> None:
        super().__init__(message)
        self.result = result


class CommandTimeout(TimeoutError):
    """No ACK for a command after all its retries."""


class BoardTransport(Protocol):
    """What the client needs of its datagram socket."""

    def send(self, data: bytes) -> None: ...

    def close(self) -> None: ...


class UdpBoardTransport:
    """An asyncio datagram transport with the board's address (None: a connected socket)."""

    def __init__(
        self, transport: asyncio.DatagramTransport, board_addr: tuple[str, int] | None
    ) -> None:
        self.transport = transport
        self.board_addr = board_addr

    def send(self, data: bytes) -> None:
        if self.board_addr is None:
            self.transport.sendto(data)
        else:
            self.transport.sendto(data, self.board_addr)

    def close(self) -> None:
        self.transport.close()

    @property
    def local_address(self) -> Any:
        return self.transport.get_extra_info("sockname")


class SyncBoardListener:
    """Callbacks of :class:`SyncBoardClient`, all on the event loop; the defaults do nothing.

    ``t_rx_ns`` is the host arrival time; ``t_host_ns`` a board time mapped to the host clock,
    None while the clock model is not valid.
    """

    def on_boot(self, msg: p.Boot, t_rx_ns: int) -> None:
        """A BOOT frame (the first frame of every board start)."""

    def on_imu(self, msg: p.ImuDatagram, t_host_ns: int | None, t_rx_ns: int) -> None:
        """A STIM300 datagram stamped at its TOV pulse."""

    def on_trigger(self, msg: p.Trigger, t_host_ns: int | None, t_rx_ns: int) -> None:
        """A camera trigger report."""

    def on_leak(self, msg: p.LeakAlarm, t_rx_ns: int) -> None:
        """A leak alarm (on every debounced change, repeated every second while wet)."""

    def on_status(self, msg: p.Status, t_rx_ns: int) -> None:
        """The board's heartbeat."""

    def on_reboot(self, info: RebootInfo) -> None:
        """The board restarted; tracker and estimator have been reset."""

    def on_sync_state(self, synced: bool, model: ClockModel | None) -> None:
        """The clock model became valid (after enough exchanges) or was reset."""

    def on_silence(self, silence_ns: int) -> None:
        """No valid frame for the silence timeout."""

    def on_recovered(self, silence_ns: int) -> None:
        """A valid frame after a silence of ``silence_ns``."""


@dataclass(frozen=True, slots=True)
class RebootInfo:
    t_ns: int  # host arrival of the frame that revealed it
    old_boot_id: int | None
    new_boot_id: int | None  # None when seen in the counters before the new BOOT/STATUS
    cause: str
    reboots: int


@dataclass(slots=True)
class ClientCounters:
    datagrams: int = 0
    frames: int = 0  # valid frames accepted
    corrupted: int = 0  # datagrams that were not a valid board frame
    corrupted_by_kind: dict[str, int] = field(default_factory=dict)
    stale_after_reboot: int = 0
    sync_requests: int = 0
    sync_replies: int = 0
    sync_rejected: int = 0
    sync_expired: int = 0
    commands_sent: int = 0
    command_retries: int = 0
    acks_unmatched: int = 0
    transport_errors: int = 0
    listener_errors: int = 0
    silences: int = 0


class _Endpoint(asyncio.DatagramProtocol):
    """Stamps the arrival and hands the datagram to the client."""

    def __init__(self, client: SyncBoardClient) -> None:
        self.client = client

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.client.datagram_received(data, self.client.clock.now_ns())

    def error_received(self, exc: Exception) -> None:
        self.client.counters.transport_errors += 1
        self.client.log.debug("sync-board socket error: %s", exc)


@dataclass(slots=True)
class _Fence:
    """Drops frames of the previous boot for a while after a reboot."""

    until_ns: int
    old_boot_id: int | None
    old_highest_seq: int | None


def _ack_name(result: int) -> str:
    try:
        return p.AckResult(result).name
    except ValueError:
        return f"unknown ({result})"


def _board_time(msg: p.Message) -> tuple[int | None, int | None]:
    """(board time [us], pulse count) of a board message, when it carries them."""
    if isinstance(msg, p.ImuDatagram | p.Trigger | p.Status):
        return msg.t_board_us, msg.pulse_count
    if isinstance(msg, p.Boot | p.LeakAlarm):
        return msg.t_board_us, None
    if isinstance(msg, p.TimeSyncReply):
        return msg.t3_board_us, None
    return None, None


class SyncBoardClient:
    """The host end of the sync-board link; see the module docstring."""

    def __init__(
        self,
        clock: Clock,
        board_addr: tuple[str, int] | None,
        settings: SyncBoardClientSection | None = None,
        listener: SyncBoardListener | None = None,
        log: logging.Logger | None = None,
    ) -> None:
        self.clock = clock
        self.board_addr = board_addr
        self.settings = s = settings if settings is not None else SyncBoardClientSection()
        if s.min_sync_exchanges > s.sync_window:
            raise SyncBoardClientError(
                f"min_sync_exchanges ({s.min_sync_exchanges}) exceeds sync_window ({s.sync_window})"
            )
        self.listener = listener if listener is not None else SyncBoardListener()
        self.log = log if log is not None else logging.getLogger("usm_autonomy.syncboard")
        self.estimator = ClockSyncEstimator(
            window=s.sync_window,
            min_samples=s.min_sync_exchanges,
            exchanges_per_segment=s.sync_segment,
        )
        self.tracker = SequenceTracker()
        self.reboot_detector = RebootDetector()
        self.counters = ClientCounters()
        self.model: ClockModel | None = None
        self.last_status: p.Status | None = None
        self.last_boot: p.Boot | None = None
        self.last_rtt_ns = 0
        self.transport: BoardTransport | None = None
        self._seq = 0
        self._request_id = 0
        self._pending_sync: dict[int, int] = {}
        self._acks: dict[int, asyncio.Future[p.Ack]] = {}
        self._tasks: list[asyncio.Task[None]] = []
        self._synced = asyncio.Event()
        self._alive_event = asyncio.Event()
        self._last_fit_ns = 0
        self._new_exchanges = 0
        self._last_rx_ns = 0
        self._lost = False
        self._burst_left = s.sync_burst
        self._fence: _Fence | None = None
        self._run_max_t_us: int | None = None

    # -- lifecycle ----------------------------------------------------------------------------
    async def start(
        self, *, local_addr: tuple[str, int] | None = None, sock: socket.socket | None = None
    ) -> UdpBoardTransport:
        """Open the UDP endpoint (``local_addr``, default from the settings, or an existing
        ``sock``) and start the time-sync and silence tasks."""
        if self.transport is not None:
            raise SyncBoardClientError("sync-board client already started")
        loop = asyncio.get_running_loop()
        board_addr = None
        if sock is None and self.board_addr is not None:
            board_addr = await self._resolve(self.board_addr)
        if sock is not None:
            dt, _ = await loop.create_datagram_endpoint(lambda: _Endpoint(self), sock=sock)
        else:
            addr = local_addr or (self.settings.local_host, self.settings.local_port)
            try:
                dt, _ = await loop.create_datagram_endpoint(
                    lambda: _Endpoint(self), local_addr=addr
                )
            except OSError as exc:
                raise OSError(
                    exc.errno, f"cannot bind the sync-board socket to {addr[0]}:{addr[1]}: {exc}"
                ) from exc
        transport = UdpBoardTransport(dt, board_addr)
        self.attach(transport)
        return transport

    async def _resolve(self, addr: tuple[str, int]) -> tuple[str, int]:
        """The board's numeric address (resolved once, so no send ever waits on DNS)."""
        loop = asyncio.get_running_loop()
        try:
            infos = await loop.getaddrinfo(
                addr[0], addr[1], family=socket.AF_INET, type=socket.SOCK_DGRAM
            )
        except OSError as exc:
            raise SyncBoardClientError(f"cannot resolve the sync board {addr[0]!r}: {exc}") from exc
        host, port = infos[0][4][:2]
        return str(host), int(port)

    def attach(self, transport: BoardTransport) -> None:
        """Use ``transport`` (whose receiver calls ``datagram_received``) and start the tasks."""
        if self.transport is not None:
            raise SyncBoardClientError("sync-board client already has a transport")
        self.transport = transport
        self._last_rx_ns = self.clock.now_ns()
        loop = asyncio.get_running_loop()
        self._tasks = [
            loop.create_task(self._sync_loop(), name="syncboard:sync"),
            loop.create_task(self._watchdog(), name="syncboard:watchdog"),
        ]

    async def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            try:
                await t
            except asyncio.CancelledError:
                pass
        self._tasks = []
        for fut in self._acks.values():
            if not fut.done():
                fut.cancel()
        self._acks.clear()
        if self.transport is not None:
            self.transport.close()
            self.transport = None

    # -- clock --------------------------------------------------------------------------------
    @property
    def synced(self) -> bool:
        """True while the clock model is valid (enough exchanges since start or reboot)."""
        return self._synced.is_set()

    async def wait_synced(self) -> ClockModel:
        await self._synced.wait()
        assert self.model is not None
        return self.model

    def board_to_host_ns(self, t_board_us: int) -> int | None:
        """Host time [ns] of a board time [us]; None while the model is not valid."""
        m = self.model
        if m is None or not self._synced.is_set():
            return None
        return m.board_to_host_ns(t_board_us)

    @property
    def link_lost(self) -> bool:
        return self._lost

    def silence_ns(self, now_ns: int | None = None) -> int:
        """Time since the last valid frame (since start before the first)."""
        now = self.clock.now_ns() if now_ns is None else now_ns
        return max(now - self._last_rx_ns, 0)

    # -- commands -----------------------------------------------------------------------------
    async def set_trigger_ratio(self, ratio: int) -> p.Ack:
        """Trigger the cameras on every ``ratio``-th IMU sample (0 = off)."""
        if not isinstance(ratio, int) or not 0 <= ratio <= 1000:
            raise SyncBoardClientError(f"trigger ratio must be an integer 0..1000, got {ratio!r}")
        return await self.command(p.SetTriggerRatio(ratio))

    async def set_light(self, channel: int, level_permille: int) -> p.Ack:
        """Light ``channel`` (0 or 1) to ``level_permille`` (0..1000) of full brightness."""
        if channel not in (0, 1):
            raise SyncBoardClientError(f"light channel must be 0 or 1, got {channel!r}")
        if not isinstance(level_permille, int) or not 0 <= level_permille <= 1000:
            raise SyncBoardClientError(
                f"light level must be an integer 0..1000 permille, got {level_permille!r}"
            )
        return await self.command(p.SetLight(channel, level_permille))

    async def start_offset_calibration(self, period_ms: int = 2000, count: int = 15) -> p.Ack:
        """Start the camera-offset routine of section 5.1.1 (a trigger every period)."""
        if not isinstance(period_ms, int) or not 100 <= period_ms <= 60000:
            raise SyncBoardClientError(f"period_ms must be 100..60000, got {period_ms!r}")
        if not isinstance(count, int) or not 1 <= count <= 1000:
            raise SyncBoardClientError(f"count must be 1..1000, got {count!r}")
        return await self.command(p.StartOffsetCalibration(period_ms, count))

    async def stop_offset_calibration(self) -> p.Ack:
        return await self.command(p.StopOffsetCalibration())

    def request_status(self) -> None:
        """Ask for a STATUS now (not acknowledged: the STATUS is the answer)."""
        self._send(p.GetStatus())

    async def command(self, msg: p.HostCommand) -> p.Ack:
        """Send an acknowledged command; resend it after ``command_timeout_s`` without ACK.

        Raises :class:`CommandRejected` for an ACK other than OK and :class:`CommandTimeout`
        when no ACK came after ``command_retries`` resends."""
        if isinstance(msg, p.TimeSyncRequest | p.GetStatus):
            raise SyncBoardClientError(f"{type(msg).__name__} is not acknowledged by the board")
        s = self.settings
        fut: asyncio.Future[p.Ack] = asyncio.get_running_loop().create_future()
        seqs: list[int] = []
        try:
            for attempt in range(s.command_retries + 1):
                if attempt:
                    self.counters.command_retries += 1
                seq = self._send(msg)
                seqs.append(seq)
                self._acks[seq] = fut
                self.counters.commands_sent += 1
                try:
                    ack = await asyncio.wait_for(asyncio.shield(fut), s.command_timeout_s)
                except TimeoutError:
                    continue
                if ack.result != p.AckResult.OK:
                    raise CommandRejected(
                        f"sync board rejected {type(msg).__name__}: ACK result "
                        f"{_ack_name(ack.result)}",
                        ack.result,
                    )
                return ack
        finally:
            for seq in seqs:
                if self._acks.get(seq) is fut:
                    del self._acks[seq]
            if not fut.done():
                fut.cancel()
        raise CommandTimeout(
            f"no ACK from the sync board for {type(msg).__name__} after "
            f"{s.command_retries + 1} tries"
        )

    def _send(self, msg: p.HostCommand) -> int:
        if self.transport is None:
            raise SyncBoardClientError("sync-board client is not started")
        seq = self._seq
        self._seq = (seq + 1) % _U32
        self.transport.send(p.encode(msg, seq))
        return seq

    # -- time sync ----------------------------------------------------------------------------
    async def _sync_loop(self) -> None:
        s = self.settings
        steady_ns = round(_NS_PER_S / s.sync_rate_hz)
        burst_ns = round(_NS_PER_S / s.sync_burst_rate_hz)
        timeout_ns = round(s.sync_request_timeout_s * _NS_PER_S)
        while True:
            now = self.clock.now_ns()
            self._expire_requests(now - timeout_ns)
            self._send_sync_request()
            if self._burst_left > 0:
                self._burst_left -= 1
                await self.clock.sleep(burst_ns)
            else:
                await self.clock.sleep(steady_ns)

    def _send_sync_request(self) -> None:
        rid = self._request_id
        self._request_id = (rid + 1) % _U32
        if len(self._pending_sync) >= _MAX_PENDING_SYNC:
            self._pending_sync.pop(next(iter(self._pending_sync)))
            self.counters.sync_expired += 1
        t1 = self.clock.now_ns()
        self._pending_sync[rid] = t1
        self.counters.sync_requests += 1
        self._send(p.TimeSyncRequest(rid, t1))

    def _expire_requests(self, older_than_ns: int) -> None:
        pend = self._pending_sync
        while pend:
            rid = next(iter(pend))
            if pend[rid] >= older_than_ns:
                break
            del pend[rid]
            self.counters.sync_expired += 1

    def _on_sync_reply(self, msg: p.TimeSyncReply, t4_ns: int) -> None:
        c = self.counters
        t1 = self._pending_sync.pop(msg.request_id, None)
        if t1 is None or t1 != msg.t1_host_ns:
            c.sync_rejected += 1  # unknown, expired or duplicated request
            return
        try:
            self.estimator.add_times(t1, msg.t2_board_us, msg.t3_board_us, t4_ns)
        except ClockSyncError as exc:
            c.sync_rejected += 1
            self.log.debug("time-sync reply rejected: %s", exc)
            return
        c.sync_replies += 1
        self.last_rtt_ns = (t4_ns - t1) - 1000 * (msg.t3_board_us - msg.t2_board_us)
        self._new_exchanges += 1
        if not self.estimator.ready:
            return
        if self._synced.is_set() and t4_ns - self._last_fit_ns < _REFIT_PERIOD_NS:
            return
        try:
            self.model = self.estimator.estimate()
        except ClockSyncError as exc:
            self.log.debug("clock model not fitted: %s", exc)
            return
        self._last_fit_ns = t4_ns
        self._new_exchanges = 0
        if not self._synced.is_set():
            self._synced.set()
            self.log.info(
                "sync-board clock synchronised: offset %.3f ms, rtt min %.3f ms, %d exchanges",
                self.model.offset_ns / 1e6,
                self.model.rtt_min_ns / 1e6,
                self.model.n_used,
            )
            self._notify(self.listener.on_sync_state, True, self.model)

    # -- receiving ----------------------------------------------------------------------------
    def datagram_received(self, data: bytes, t_rx_ns: int) -> None:
        """One datagram from the board, received at host time ``t_rx_ns``. Never raises."""
        c = self.counters
        c.datagrams += 1
        try:
            frame = p.decode(data)
        except p.ProtocolError as exc:
            self._corrupted(type(exc).__name__)
            return
        msg = frame.message
        if isinstance(msg, _HOST_TYPES):
            self._corrupted("HostTypeFromBoard")
            return
        if self._from_previous_boot(frame, t_rx_ns):
            c.stale_after_reboot += 1
            return
        self._check_reboot(msg, t_rx_ns)
        self.tracker.observe(frame.seq)
        t_us, _ = _board_time(msg)
        if t_us is not None and (self._run_max_t_us is None or t_us > self._run_max_t_us):
            self._run_max_t_us = t_us
        c.frames += 1
        self._alive(t_rx_ns)
        self._dispatch(msg, t_rx_ns)

    def _corrupted(self, kind: str) -> None:
        c = self.counters
        c.corrupted += 1
        c.corrupted_by_kind[kind] = c.corrupted_by_kind.get(kind, 0) + 1

    def _dispatch(self, msg: p.Message, t_rx_ns: int) -> None:
        lst = self.listener
        if isinstance(msg, p.ImuDatagram):
            self._notify(lst.on_imu, msg, self.board_to_host_ns(msg.t_board_us), t_rx_ns)
        elif isinstance(msg, p.TimeSyncReply):
            self._on_sync_reply(msg, t_rx_ns)
        elif isinstance(msg, p.Trigger):
            self._notify(lst.on_trigger, msg, self.board_to_host_ns(msg.t_board_us), t_rx_ns)
        elif isinstance(msg, p.Ack):
            fut = self._acks.get(msg.acked_seq)
            if fut is None:
                self.counters.acks_unmatched += 1
            elif not fut.done():
                fut.set_result(msg)
        elif isinstance(msg, p.Status):
            self.last_status = msg
            self._notify(lst.on_status, msg, t_rx_ns)
        elif isinstance(msg, p.LeakAlarm):
            self._notify(lst.on_leak, msg, t_rx_ns)
        elif isinstance(msg, p.Boot):
            self.last_boot = msg
            self._notify(lst.on_boot, msg, t_rx_ns)

    def _notify(self, fn: Any, *args: Any) -> None:
        try:
            fn(*args)
        except Exception:  # a listener bug must not stop the link
            self.counters.listener_errors += 1
            self.log.exception("sync-board listener %s raised", getattr(fn, "__name__", fn))

    # -- link health --------------------------------------------------------------------------
    def _alive(self, t_rx_ns: int) -> None:
        prev = self._last_rx_ns
        self._last_rx_ns = t_rx_ns
        if self._lost:
            self._lost = False
            self._alive_event.set()
            self._notify(self.listener.on_recovered, max(t_rx_ns - prev, 0))

    async def _watchdog(self) -> None:
        timeout_ns = round(self.settings.silence_timeout_s * _NS_PER_S)
        while True:
            if self._lost:
                self._alive_event.clear()
                await self._alive_event.wait()
                continue
            deadline = self._last_rx_ns + timeout_ns
            now = self.clock.now_ns()
            if now >= deadline:
                self._lost = True
                self.counters.silences += 1
                self._notify(self.listener.on_silence, now - self._last_rx_ns)
                continue
            await self.clock.sleep_until(deadline)

    def _check_reboot(self, msg: p.Message, t_rx_ns: int) -> None:
        det = self.reboot_detector
        old_id = det.boot_id
        cause = ""
        new_id: int | None = None
        if isinstance(msg, p.Boot | p.Status):
            new_id = msg.boot_id
            if det.observe_boot_id(msg.boot_id):
                cause = f"new boot id 0x{msg.boot_id:08x}"
        t_us, pulse = _board_time(msg)
        if t_us is not None and det.observe_counters(t_us, pulse) and not cause:
            cause = f"board clock went back to {t_us} us"
            if not isinstance(msg, p.Boot | p.Status):
                new_id = None
        if cause:
            self._on_reboot(RebootInfo(t_rx_ns, old_id, new_id, cause, det.reboots), t_us)

    def _on_reboot(self, info: RebootInfo, t_us: int | None) -> None:
        self._fence = _Fence(
            until_ns=info.t_ns + round(self.settings.reboot_grace_s * _NS_PER_S),
            old_boot_id=info.old_boot_id,
            old_highest_seq=self.tracker.highest,
        )
        self._run_max_t_us = t_us
        self.tracker.reset()
        self.estimator.reset()
        was_synced = self._synced.is_set()
        self._synced.clear()
        self.model = None
        self._burst_left = self.settings.sync_burst
        self.log.warning("sync board rebooted (%s); clock sync restarts", info.cause)
        self._notify(self.listener.on_reboot, info)
        if was_synced:
            self._notify(self.listener.on_sync_state, False, None)

    def _from_previous_boot(self, frame: p.Frame, t_rx_ns: int) -> bool:
        """A frame sent before the reboot that arrived after it was detected."""
        f = self._fence
        if f is None:
            return False
        if t_rx_ns > f.until_ns:
            self._fence = None
            return False
        msg = frame.message
        if isinstance(msg, p.Boot | p.Status) and msg.boot_id == f.old_boot_id:
            return True
        t_us, _ = _board_time(msg)
        if t_us is not None:
            return self._run_max_t_us is not None and t_us > self._run_max_t_us + _FENCE_TIME_US
        highest = self.tracker.highest
        return (
            f.old_highest_seq is not None
            and highest is not None
            and frame.seq > highest + _FENCE_SEQ
        )

    # -- monitoring ---------------------------------------------------------------------------
    def snapshot(self, t_ns: int) -> SyncBoardStatus:
        """Clock model and link counters now, for ``drivers/syncboard_status``."""
        m = self.model if self._synced.is_set() else None
        offset = 0
        if m is not None:
            b = m.host_to_board_us(t_ns)
            offset = m.board_to_host_ns(b) - 1000 * b
        tc = self.tracker.counters
        c = self.counters
        st = self.last_status
        boot_id = self.reboot_detector.boot_id
        return SyncBoardStatus(
            t_ns=t_ns,
            synced=m is not None,
            boot_id=boot_id if boot_id is not None else 0,
            link_up=not self._lost,
            offset_ns=offset,
            drift_ppm=m.drift_ppm if m is not None else 0.0,
            drift_fitted=m.drift_fitted if m is not None else False,
            rtt_last_ns=self.last_rtt_ns,
            rtt_min_ns=m.rtt_min_ns if m is not None else 0,
            sync_residual_rms_ns=m.residual_rms_ns if m is not None else 0.0,
            sync_exchanges=self.estimator.n_exchanges,
            sync_requests=c.sync_requests,
            sync_replies=c.sync_replies,
            sync_rejected=c.sync_rejected,
            frames=c.frames,
            lost=tc.lost,
            late=tc.late,
            duplicates=tc.duplicates,
            stale=tc.stale,
            corrupted=c.corrupted,
            stale_after_reboot=c.stale_after_reboot,
            reboots=self.reboot_detector.reboots,
            silences=c.silences,
            silence_ns=self.silence_ns(t_ns),
            trigger_ratio=st.trigger_ratio if st is not None else 0,
            leak_mask=st.leak_mask if st is not None else 0,
            board_events_dropped=st.events_dropped if st is not None else 0,
            board_datagrams_flagged=st.datagrams_flagged if st is not None else 0,
            board_host_frames_rejected=st.host_frames_rejected if st is not None else 0,
            board_imu_alive=bool(st.state_flags & p.StateFlags.IMU_ALIVE) if st else False,
            board_calibrating=bool(st.state_flags & p.StateFlags.CALIBRATING) if st else False,
        )

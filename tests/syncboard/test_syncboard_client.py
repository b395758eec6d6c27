"""SyncBoardClient over a real pair of connected UDP sockets on 127.0.0.1, with a small Python
board on the other end: decoding and corrupted datagrams, sequence accounting, clock sync,
reboots and the frames of the previous boot, commands with ACK/retry, silence and recovery."""

from __future__ import annotations

import asyncio
import socket
import time
import zlib
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field

import pytest

from usm_autonomy.core.clock import RealClock
from usm_autonomy.drivers.syncboard import protocol as p
from usm_autonomy.drivers.syncboard.client import (
    CommandRejected,
    CommandTimeout,
    RebootInfo,
    SyncBoardClient,
    SyncBoardClientError,
    SyncBoardListener,
)
from usm_autonomy.drivers.syncboard.clock_sync import ClockModel
from usm_autonomy.drivers.syncboard.settings import SyncBoardClientSection

OFFSET_US = 123_456_789  # board clock = host monotonic / 1000 - OFFSET_US


@dataclass
class Recorder(SyncBoardListener):
    imu: list[tuple[p.ImuDatagram, int | None]] = field(default_factory=list)
    triggers: list[p.Trigger] = field(default_factory=list)
    leaks: list[p.LeakAlarm] = field(default_factory=list)
    statuses: list[p.Status] = field(default_factory=list)
    boots: list[p.Boot] = field(default_factory=list)
    reboots: list[RebootInfo] = field(default_factory=list)
    sync: list[bool] = field(default_factory=list)
    silences: list[int] = field(default_factory=list)
    recoveries: list[int] = field(default_factory=list)

    def on_boot(self, msg: p.Boot, t_rx_ns: int) -> None:
        self.boots.append(msg)

    def on_imu(self, msg: p.ImuDatagram, t_host_ns: int | None, t_rx_ns: int) -> None:
        self.imu.append((msg, t_host_ns))

    def on_trigger(self, msg: p.Trigger, t_host_ns: int | None, t_rx_ns: int) -> None:
        self.triggers.append(msg)

    def on_leak(self, msg: p.LeakAlarm, t_rx_ns: int) -> None:
        self.leaks.append(msg)

    def on_status(self, msg: p.Status, t_rx_ns: int) -> None:
        self.statuses.append(msg)

    def on_reboot(self, info: RebootInfo) -> None:
        self.reboots.append(info)

    def on_sync_state(self, synced: bool, model: ClockModel | None) -> None:
        self.sync.append(synced)

    def on_silence(self, silence_ns: int) -> None:
        self.silences.append(silence_ns)

    def on_recovered(self, silence_ns: int) -> None:
        self.recoveries.append(silence_ns)


class PyBoard:
    """The board end of the socket pair: answers time sync and commands like the firmware,
    and sends whatever frames a test asks for."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        sock.setblocking(False)
        self.seq = 0
        self.answer_sync = True
        self.ack_result = p.AckResult.OK
        self.ack_commands = True
        self.offset_us = OFFSET_US
        self.received: list[p.Frame] = []
        self._task: asyncio.Task[None] | None = None

    def now_us(self) -> int:
        return time.monotonic_ns() // 1000 - self.offset_us

    def send(self, msg: p.Message, seq: int | None = None) -> None:
        if seq is None:
            seq, self.seq = self.seq, self.seq + 1
        self.sock.send(p.encode(msg, seq))

    def send_raw(self, data: bytes) -> None:
        self.sock.send(data)

    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._serve())

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass

    async def _serve(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            data = await loop.sock_recv(self.sock, 2048)
            frame = p.decode(data)
            self.received.append(frame)
            m = frame.message
            if isinstance(m, p.TimeSyncRequest):
                if self.answer_sync:
                    t2 = self.now_us()
                    self.send(p.TimeSyncReply(m.request_id, m.t1_host_ns, t2, self.now_us()))
            elif self.ack_commands and not isinstance(m, p.GetStatus):
                self.send(p.Ack(frame.seq, int(m.TYPE), int(self.ack_result)))


@dataclass
class Link:
    client: SyncBoardClient
    board: PyBoard
    rec: Recorder
    clock: RealClock


async def until(pred: Callable[[], bool], timeout: float = 3.0) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise TimeoutError("condition not reached")
        await asyncio.sleep(0.005)


def udp_pair() -> tuple[socket.socket, socket.socket]:
    """Two UDP sockets on 127.0.0.1 connected to each other."""
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    a.bind(("127.0.0.1", 0))
    b.bind(("127.0.0.1", 0))
    a.connect(b.getsockname())
    b.connect(a.getsockname())
    return a, b


@pytest.fixture
async def link() -> AsyncIterator[Link]:
    a, b = udp_pair()
    rec = Recorder()
    clock = RealClock()
    settings = SyncBoardClientSection(
        sync_burst=16,
        min_sync_exchanges=8,
        silence_timeout_s=0.1,
        command_timeout_s=0.05,
        command_retries=2,
    )
    client = SyncBoardClient(clock, None, settings, listener=rec)
    await client.start(sock=a)
    board = PyBoard(b)
    board.start()
    try:
        yield Link(client, board, rec, clock)
    finally:
        await board.stop()
        await client.close()
        b.close()


def status(boot_id: int, t_us: int, pulse: int = 0, **kw: int) -> p.Status:
    fields = dict(
        t_board_us=t_us,
        boot_id=boot_id,
        pulse_count=pulse,
        triggers_fired=0,
        datagrams_forwarded=0,
        datagrams_flagged=0,
        host_frames_rejected=0,
        uart_bytes_discarded=0,
        events_dropped=0,
        trigger_ratio=6,
        light_level_permille=(0, 0),
        leak_mask=0,
        state_flags=int(p.StateFlags.IMU_ALIVE),
    )
    fields.update(kw)
    return p.Status(**fields)  # type: ignore[arg-type]


def boot(boot_id: int, t_us: int) -> p.Boot:
    return p.Boot(boot_id, 1, 0, 0, int(p.ResetCause.POWER_ON), t_us, 6, 125)


async def test_clock_sync_maps_board_time_to_host(link: Link) -> None:
    model = await asyncio.wait_for(link.client.wait_synced(), 3)
    assert link.rec.sync == [True]
    assert model.n_used >= 8
    # host (RealClock) = monotonic + its epoch offset; board = monotonic/1000 - OFFSET_US
    epoch = link.clock.now_ns() - time.monotonic_ns()
    b = link.board.now_us()
    true_host = (b + OFFSET_US) * 1000 + epoch
    mapped = link.client.board_to_host_ns(b)
    assert mapped is not None
    assert abs(mapped - true_host) < 1_000_000  # no jitter on a socket pair; loop delays only
    assert abs(model.host_to_board_us(true_host) - b) < 1_000
    st = link.client.snapshot(link.clock.now_ns())
    assert st.synced and st.sync_replies >= 8 and st.sync_rejected == 0
    # an IMU datagram now arrives with its pulse time on the host clock
    link.board.send(p.ImuDatagram(b, 1, 400, int(p.ImuFlags.STIM_VALID), b"\x93" + bytes(37)))
    await until(lambda: len(link.rec.imu) == 1)
    msg, t_host = link.rec.imu[0]
    assert msg.pulse_count == 1 and t_host == link.client.board_to_host_ns(b)


async def test_corrupted_datagrams_are_counted_and_skipped(link: Link) -> None:
    good = p.encode(status(7, link.board.now_us()), 0)
    bad_crc = bytearray(good)
    bad_crc[12] ^= 0x55
    wrong_version = bytearray(good)
    wrong_version[2] = 2
    wrong_version[-4:] = zlib.crc32(bytes(wrong_version[:-4])).to_bytes(4, "little")
    unknown = bytearray(p.encode(p.Ack(0, 1, 0), 0))
    unknown[3] = 0xBF
    unknown[-4:] = zlib.crc32(bytes(unknown[:-4])).to_bytes(4, "little")
    datagrams = [
        b"",
        b"\x00",
        b"garbage that is not a frame",
        bytes(bad_crc),
        good[:-1],
        good + b"\x00",
        bytes(wrong_version),
        bytes(unknown),
        p.encode(p.SetTriggerRatio(3), 9),  # a host -> board type from the board
    ]
    for d in datagrams:
        link.board.send_raw(d)
    link.board.send_raw(good)
    await until(lambda: len(link.rec.statuses) == 1)
    c = link.client.counters
    assert c.corrupted == len(datagrams)
    assert c.frames >= 1 and link.rec.statuses[0].boot_id == 7
    kinds = c.corrupted_by_kind
    assert kinds["ShortFrameError"] == 3  # b"", one byte, truncated
    assert kinds["BadMagicError"] == 1
    assert kinds["CrcError"] == 1
    assert kinds["LengthError"] == 1
    assert kinds["VersionError"] == 1
    assert kinds["UnknownTypeError"] == 1
    assert kinds["HostTypeFromBoard"] == 1
    assert sum(kinds.values()) == c.corrupted


async def test_loss_reorder_and_duplication_are_counted(link: Link) -> None:
    await link.client.wait_synced()
    base = link.board.seq
    t = link.board.now_us()
    for k, s in enumerate([0, 1, 3, 2, 2, 6, 7]):
        link.board.send(p.ImuDatagram(t + 8000 * k, k + 1, 400, 0, b""), seq=base + s)
    link.board.seq = base + 8
    await until(lambda: len(link.rec.imu) == 7)
    c = link.client.tracker.counters
    assert c.lost == 2  # 4 and 5 (3 came late and was taken back)
    assert c.late == 1
    assert c.duplicates == 1


async def test_reboot_resets_estimator_and_drops_frames_of_the_old_boot(link: Link) -> None:
    client, board, rec = link.client, link.board, link.rec
    board.send(boot(0x1111, board.now_us()), seq=0)
    board.seq = 1
    await client.wait_synced()
    for k in range(5):
        board.send(status(0x1111, board.now_us(), pulse=1000 + k))
    await until(lambda: len(rec.statuses) == 5)
    old_t = board.now_us()
    assert client.reboot_detector.boot_id == 0x1111
    # the board restarts: its clock starts at 0, its sequence at 0
    board.offset_us = time.monotonic_ns() // 1000
    board.seq = 0
    board.send(boot(0x2222, board.now_us()))
    await until(lambda: len(rec.reboots) == 1)
    info = rec.reboots[0]
    assert info.old_boot_id == 0x1111 and info.new_boot_id == 0x2222
    assert "boot id" in info.cause
    assert rec.sync[:2] == [True, False]
    assert client.tracker.first == 0  # a new run of sequence numbers
    # frames sent by the old boot and delivered late are not taken for the new one
    board.send(status(0x1111, old_t, pulse=1006), seq=900)
    board.send(p.ImuDatagram(old_t, 1007, 400, 0, b""), seq=901)
    board.send(p.TimeSyncReply(10**6, 0, old_t, old_t), seq=902)
    await until(lambda: client.counters.stale_after_reboot == 3)
    assert client.reboot_detector.reboots == 1
    assert (client.tracker.highest or 0) < 900 and client.tracker.counters.resets == 0
    # the new boot synchronises again with its own clock
    await asyncio.wait_for(client.wait_synced(), 3)
    assert rec.sync == [True, False, True]
    assert client.model is not None and client.model.n_used >= 8
    epoch = link.clock.now_ns() - time.monotonic_ns()
    b = board.now_us()
    mapped = client.board_to_host_ns(b)
    assert mapped is not None
    assert abs(mapped - ((b + board.offset_us) * 1000 + epoch)) < 1_000_000


async def test_reboot_seen_in_the_counters_before_the_boot_frame(link: Link) -> None:
    client, board, rec = link.client, link.board, link.rec
    board.send(status(0x3333, board.now_us(), pulse=6000))
    await until(lambda: len(rec.statuses) == 1)
    board.offset_us = time.monotonic_ns() // 1000 - 5_000  # restarted 5 ms ago
    board.seq = 4
    board.send(p.ImuDatagram(5_000, 1, 400, 0, b""), seq=3)  # clock and pulses went back
    await until(lambda: len(rec.reboots) == 1)
    assert rec.reboots[0].new_boot_id is None and "went back" in rec.reboots[0].cause
    board.send(boot(0x4444, 4_000), seq=0)  # the BOOT overtaken on the way: no second reboot
    await until(lambda: len(rec.boots) == 1)
    assert client.reboot_detector.reboots == 1 and client.reboot_detector.boot_id == 0x4444


async def test_commands_are_acknowledged_rejected_or_time_out(link: Link) -> None:
    client, board = link.client, link.board
    ack = await client.set_trigger_ratio(4)
    assert ack.result == p.AckResult.OK and ack.acked_type == p.MsgType.SET_TRIGGER_RATIO
    assert any(isinstance(f.message, p.SetTriggerRatio) and f.message.ratio == 4
               for f in board.received)  # fmt: skip
    await client.set_light(1, 500)
    await client.start_offset_calibration(200, 3)
    await client.stop_offset_calibration()
    sent = [type(f.message) for f in board.received if not isinstance(f.message, p.TimeSyncRequest)]
    assert sent == [p.SetTriggerRatio, p.SetLight, p.StartOffsetCalibration,
                    p.StopOffsetCalibration]  # fmt: skip
    board.ack_result = p.AckResult.BAD_VALUE
    with pytest.raises(CommandRejected, match="BAD_VALUE") as exc:
        await client.set_light(0, 10)
    assert exc.value.result == p.AckResult.BAD_VALUE
    board.ack_commands = False
    retries0 = client.counters.command_retries
    with pytest.raises(CommandTimeout, match="after 3 tries"):
        await client.set_trigger_ratio(2)
    assert client.counters.command_retries - retries0 == 2
    for bad in (
        lambda: client.set_trigger_ratio(1001),
        lambda: client.set_trigger_ratio(-1),
        lambda: client.set_light(2, 10),
        lambda: client.set_light(0, 1001),
        lambda: client.start_offset_calibration(50, 3),
        lambda: client.start_offset_calibration(2000, 0),
    ):
        with pytest.raises(SyncBoardClientError):
            await bad()


async def test_silence_and_recovery(link: Link) -> None:
    client, board, rec = link.client, link.board, link.rec
    await client.wait_synced()
    board.answer_sync = False  # the board goes quiet
    await until(lambda: len(rec.silences) == 1)
    assert client.link_lost and rec.silences[0] >= 100_000_000
    assert client.snapshot(link.clock.now_ns()).link_up is False
    board.answer_sync = True
    await until(lambda: len(rec.recoveries) == 1)
    assert not client.link_lost and rec.recoveries[0] >= 100_000_000
    assert client.counters.silences == 1


async def test_client_refuses_inconsistent_settings() -> None:
    with pytest.raises(SyncBoardClientError, match="min_sync_exchanges"):
        SyncBoardClient(
            RealClock(), None, SyncBoardClientSection(sync_window=16, min_sync_exchanges=32)
        )
    c = SyncBoardClient(RealClock(), None)
    with pytest.raises(SyncBoardClientError, match="not started"):
        c.request_status()
    assert c.board_to_host_ns(0) is None and not c.synced


async def test_bind_failure_names_the_address() -> None:
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    port = taken.getsockname()[1]
    try:
        c = SyncBoardClient(RealClock(), ("127.0.0.1", 5700))
        with pytest.raises(OSError, match=f"cannot bind the sync-board socket to 127.0.0.1:{port}"):
            await c.start(local_addr=("127.0.0.1", port))
        assert c.transport is None
    finally:
        taken.close()

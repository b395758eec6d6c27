"""Integration: the sync-board emulator (the firmware core on UDP loopback) against the host's
protocol, clock-sync, camera and link-monitor modules, over real UDP datagrams."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path
from typing import Any, TypeVar

import pytest

from usm_autonomy.drivers.syncboard import protocol as p
from usm_autonomy.drivers.syncboard.clock_sync import ClockSyncEstimator
from usm_autonomy.drivers.syncboard.link_monitor import RebootDetector, SequenceTracker

VEC_93 = bytes.fromhex(
    "93006000fff00019000000001893ffba5e07fbe70000bfb1fdcfab3fe76d001001f4d2a0cffa"
)
VEC_AF_CRLF = bytes.fromhex(
    "af000124fffad600035b00ffe7a6ffdd36081c5200ff7e70feba0c3ffa1d0023a023c023a0002319230a231c00"
    "239523b6239500ffef0200e101fac64942c60d0a"
)


def _crc32_mpeg2(data: bytes) -> int:
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte << 24
        for _ in range(8):
            crc = ((crc << 1) ^ 0x04C11DB7) if crc & 0x80000000 else (crc << 1)
            crc &= 0xFFFFFFFF
    return crc


def stim_crc_ok(raw: bytes) -> bool:
    covered = {0x93: 34, 0xAF: 59}[raw[0]]
    padded = raw[:covered] + bytes((4 - covered % 4) % 4)
    return _crc32_mpeg2(padded) == int.from_bytes(raw[covered : covered + 4], "big")


M = TypeVar("M")


class HostSide(asyncio.DatagramProtocol):
    """The host end of the link: stamps t4 on arrival and decodes every datagram."""

    def __init__(self) -> None:
        self.queue: asyncio.Queue[tuple[int, p.Frame]] = asyncio.Queue()
        self.undecodable = 0

    def datagram_received(self, data: bytes, addr: tuple[str | object, int]) -> None:
        t4 = time.monotonic_ns()
        try:
            frame = p.decode(data)
        except p.ProtocolError:
            self.undecodable += 1
            return
        self.queue.put_nowait((t4, frame))


class EmulatedBoard:
    def __init__(
        self,
        proc: asyncio.subprocess.Process,
        transport: asyncio.DatagramTransport,
        host: HostSide,
        ready: dict[str, Any],
    ) -> None:
        self.proc = proc
        self.transport = transport
        self.host = host
        self.ready = ready
        self.addr = ("127.0.0.1", int(ready["board_port"]))
        self.log: list[tuple[int, p.Frame]] = []
        self._seq = 0

    def send(self, msg: p.Message) -> int:
        seq = self._seq
        self._seq += 1
        self.transport.sendto(p.encode(msg, seq), self.addr)
        return seq

    async def wait_for(
        self, pred: Callable[[p.Frame], bool], timeout: float = 5.0
    ) -> tuple[int, p.Frame]:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("no matching frame from the emulator")
            t4, frame = await asyncio.wait_for(self.host.queue.get(), left)
            self.log.append((t4, frame))
            if pred(frame):
                return t4, frame

    async def wait_count(self, cls: type[Any], n: int, timeout: float = 5.0) -> None:
        while self.count(cls) < n:
            await self.wait_for(lambda f: isinstance(f.message, cls), timeout)

    def messages(self, cls: type[M]) -> list[M]:
        return [f.message for _, f in self.log if isinstance(f.message, cls)]

    def count(self, cls: type[Any]) -> int:
        return len(self.messages(cls))

    async def command(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write((line + "\n").encode())
        await self.proc.stdin.drain()

    async def stdout_event(self, name: str, timeout: float = 5.0) -> dict[str, Any]:
        assert self.proc.stdout is not None
        while True:
            line = await asyncio.wait_for(self.proc.stdout.readline(), timeout)
            if not line:
                raise EOFError("emulator closed stdout")
            ev: dict[str, Any] = json.loads(line)
            if ev["event"] == name:
                return ev

    async def ack_for(self, seq: int) -> p.Ack:
        _, f = await self.wait_for(
            lambda f: isinstance(f.message, p.Ack) and f.message.acked_seq == seq
        )
        assert isinstance(f.message, p.Ack)
        return f.message


StartBoard = Callable[..., Awaitable[EmulatedBoard]]


@pytest.fixture
async def start_board(emulator_bin: Path) -> AsyncIterator[StartBoard]:
    boards: list[EmulatedBoard] = []

    async def start(*args: str) -> EmulatedBoard:
        loop = asyncio.get_running_loop()
        transport, host = await loop.create_datagram_endpoint(HostSide, local_addr=("127.0.0.1", 0))
        port = transport.get_extra_info("sockname")[1]
        proc = await asyncio.create_subprocess_exec(
            str(emulator_bin),
            "--host-port",
            str(port),
            "--board-port",
            "0",
            *args,
            stdin=asyncio.subprocess.PIPE,
            stdout=asyncio.subprocess.PIPE,
        )
        assert proc.stdout is not None
        ready = json.loads(await asyncio.wait_for(proc.stdout.readline(), 10))
        assert ready["event"] == "ready"
        board = EmulatedBoard(proc, transport, host, ready)
        boards.append(board)
        return board

    yield start
    for b in boards:
        if b.proc.returncode is None:
            b.proc.kill()
            await b.proc.wait()
        b.transport.close()


async def test_imu_forwarding_and_triggers_every_6th_sample(start_board: StartBoard) -> None:
    board = await start_board("--jitter-ms", "2", "--drift-ppm", "15", "--seed", "11")
    await board.wait_count(p.Trigger, 5)
    await board.wait_count(p.ImuDatagram, 40)
    boots = [f for _, f in board.log if isinstance(f.message, p.Boot)]
    assert len(boots) == 1 and boots[0].seq == 0
    boot = board.messages(p.Boot)[0]
    assert boot.boot_id == board.ready["boot_id"]
    assert boot.trigger_ratio == 6 and boot.imu_rate_hz == 125

    imu = sorted(board.messages(p.ImuDatagram), key=lambda m: m.pulse_count)
    pulses = [m.pulse_count for m in imu]
    assert pulses == list(range(1, len(imu) + 1))  # no loss on loopback
    for m in imu:
        assert len(m.raw) == 38 and m.raw[0] == 0x93 and stim_crc_ok(m.raw)
        assert m.flags & p.ImuFlags.STIM_VALID
        assert not m.flags & (p.ImuFlags.RISE_MISSING | p.ImuFlags.EMPTY | p.ImuFlags.OVERFLOW)
        assert 300 < m.tov_low_us < 1000  # 38 bytes at 921600 bit/s
        assert bool(m.flags & p.ImuFlags.TRIGGERED) == (m.pulse_count % 6 == 0)
    # the board clock advances 8 ms (x (1 + 15 ppm)) per sample at 125 Hz
    steps = [b.t_board_us - a.t_board_us for a, b in zip(imu, imu[1:], strict=False)]
    assert all(abs(s - 8000) <= 2 for s in steps)

    trig = sorted(board.messages(p.Trigger), key=lambda m: m.trigger_seq)
    assert [t.trigger_seq for t in trig] == list(range(len(trig)))
    by_pulse = {m.pulse_count: m for m in imu}
    for t in trig:
        assert t.source == p.TriggerSource.IMU and t.trigger_ratio == 6
        assert t.pulse_count % 6 == 0
        if t.pulse_count in by_pulse:
            assert t.t_board_us == by_pulse[t.pulse_count].t_board_us

    # change the ratio at run time
    seq = board.send(p.SetTriggerRatio(4))
    ack = await board.ack_for(seq)
    assert ack.result == p.AckResult.OK and ack.acked_type == p.MsgType.SET_TRIGGER_RATIO
    n_before = board.count(p.Trigger)
    await board.wait_count(p.Trigger, n_before + 4)
    late = sorted(board.messages(p.Trigger), key=lambda m: m.trigger_seq)[-3:]
    assert all(t.trigger_ratio == 4 for t in late)
    assert [b.pulse_count - a.pulse_count for a, b in zip(late, late[1:], strict=False)] == [4, 4]

    seq = board.send(p.SetTriggerRatio(5000))
    assert (await board.ack_for(seq)).result == p.AckResult.BAD_VALUE
    await board.command("quit")
    assert await board.proc.wait() == 0


async def test_clock_sync_within_0_1_ms_with_2_ms_jitter(start_board: StartBoard) -> None:
    board = await start_board(
        "--jitter-ms", "2", "--drift-ppm", "25", "--clock-offset-ms", "-2500.25", "--seed", "5"
    )
    ready = board.ready
    h0, b0 = int(ready["clock_host_ref_ns"]), int(ready["clock_board_ref_us"])
    drift = float(ready["clock_drift_ppm"])

    def true_host_ns(b_us: int) -> float:
        return h0 + (b_us - b0) * 1000 / (1 + drift * 1e-6)

    est = ClockSyncEstimator(window=512)
    sent: dict[int, int] = {}
    for i in range(400):  # ~1 s of exchanges: the offset is fitted as constant
        t1 = time.monotonic_ns()
        sent[i] = t1
        board.send(p.TimeSyncRequest(i, t1))
        await asyncio.sleep(0.0025)
    replies = 0
    while replies < len(sent):
        t4, f = await board.wait_for(lambda f: isinstance(f.message, p.TimeSyncReply))
        m = f.message
        assert isinstance(m, p.TimeSyncReply)
        assert sent[m.request_id] == m.t1_host_ns
        est.add_times(m.t1_host_ns, m.t2_board_us, m.t3_board_us, t4)
        replies += 1
    model = est.estimate()
    last = max(m.t3_board_us for m in board.messages(p.TimeSyncReply))
    first = min(m.t2_board_us for m in board.messages(p.TimeSyncReply))
    for b in (first, last):
        err_ns = model.board_to_host_ns(b) - true_host_ns(b)
        assert abs(err_ns) < 100_000, f"clock sync error {err_ns / 1e3:.1f} us at board {b}"
    # IMU timestamps mapped to the host clock land where the emulator ticked them
    imu = board.messages(p.ImuDatagram)
    assert imu
    for m in imu[-5:]:
        assert abs(model.board_to_host_ns(m.t_board_us) - true_host_ns(m.t_board_us)) < 100_000


async def test_leak_alarm_light_and_status(start_board: StartBoard) -> None:
    board = await start_board("--status-period-ms", "200")
    await board.command("leak 1")
    _, f = await board.wait_for(lambda f: isinstance(f.message, p.LeakAlarm))
    leak = f.message
    assert isinstance(leak, p.LeakAlarm) and leak.active == 1 and leak.leak_mask == 1
    _, f = await board.wait_for(
        lambda f: (
            isinstance(f.message, p.Status) and bool(f.message.state_flags & p.StateFlags.LEAK)
        )
    )
    await board.command("leak 0")
    _, f = await board.wait_for(
        lambda f: isinstance(f.message, p.LeakAlarm) and f.message.active == 0
    )
    assert isinstance(f.message, p.LeakAlarm) and f.message.leak_mask == 0

    seq = board.send(p.SetLight(1, 500))
    assert (await board.ack_for(seq)).result == p.AckResult.OK
    seq = board.send(p.SetLight(3, 500))
    assert (await board.ack_for(seq)).result == p.AckResult.BAD_VALUE
    board.send(p.GetStatus())
    _, f = await board.wait_for(
        lambda f: isinstance(f.message, p.Status) and f.message.light_level_permille == (0, 500)
    )
    st = f.message
    assert isinstance(st, p.Status)
    assert st.boot_id == board.ready["boot_id"] and st.trigger_ratio == 6
    assert st.state_flags & p.StateFlags.IMU_ALIVE and not st.state_flags & p.StateFlags.LEAK
    # a frame with a broken CRC is refused silently and counted
    bad = bytearray(p.encode(p.SetTriggerRatio(2), 99))
    bad[-1] ^= 0xFF
    board.transport.sendto(bytes(bad), board.addr)
    board.send(p.GetStatus())
    _, f = await board.wait_for(
        lambda f: isinstance(f.message, p.Status) and f.message.host_frames_rejected == 1
    )
    assert isinstance(f.message, p.Status) and f.message.trigger_ratio == 6


async def test_offset_calibration_routine(start_board: StartBoard) -> None:
    board = await start_board()
    await board.wait_count(p.Trigger, 1)
    seq = board.send(p.StartOffsetCalibration(period_ms=200, count=3))
    assert (await board.ack_for(seq)).result == p.AckResult.OK
    for _ in range(3):
        await board.wait_for(
            lambda f: (
                isinstance(f.message, p.Trigger)
                and f.message.source == p.TriggerSource.OFFSET_CALIBRATION
            )
        )
    _, f = await board.wait_for(
        lambda f: (
            isinstance(f.message, p.Status) and not f.message.state_flags & p.StateFlags.CALIBRATING
        )
    )
    await board.wait_for(
        lambda f: isinstance(f.message, p.Trigger) and f.message.source == p.TriggerSource.IMU
    )
    trig = sorted(board.messages(p.Trigger), key=lambda m: m.trigger_seq)
    cal = [t for t in trig if t.source == p.TriggerSource.OFFSET_CALIBRATION]
    assert len(cal) == 3
    gaps = [b.t_board_us - a.t_board_us for a, b in zip(cal, cal[1:], strict=False)]
    assert all(200_000 <= g < 230_000 for g in gaps)
    imu_during = [
        t
        for t in trig
        if t.source == p.TriggerSource.IMU
        and cal[0].t_board_us <= t.t_board_us <= cal[-1].t_board_us
    ]
    assert imu_during == []
    assert [t.trigger_seq for t in trig] == list(range(len(trig)))


async def test_reboot_is_detected_and_sequence_restarts(start_board: StartBoard) -> None:
    board = await start_board("--boot-id", "4660")
    detector = RebootDetector()
    tracker = SequenceTracker()
    await board.wait_count(p.ImuDatagram, 20)
    for _, f in board.log:
        tracker.observe(f.seq)
        if isinstance(f.message, p.Boot):
            assert not detector.observe_boot_id(f.message.boot_id)
        if isinstance(f.message, p.ImuDatagram):
            detector.observe_counters(f.message.t_board_us, f.message.pulse_count)
    assert detector.boot_id == 4660
    await board.command("reboot")
    ev = await board.stdout_event("reboot")
    _, f = await board.wait_for(lambda f: isinstance(f.message, p.Boot))
    assert f.seq == 0
    assert isinstance(f.message, p.Boot) and f.message.boot_id == ev["boot_id"] != 4660
    assert f.message.reset_cause == p.ResetCause.EMULATOR
    assert detector.observe_boot_id(f.message.boot_id)
    assert detector.reboots == 1
    tracker.reset()
    _, f = await board.wait_for(lambda f: isinstance(f.message, p.ImuDatagram))
    assert isinstance(f.message, p.ImuDatagram) and f.message.pulse_count < 10


async def test_injected_loss_is_counted(start_board: StartBoard) -> None:
    board = await start_board("--drop-prob", "0.1", "--seed", "3")
    await board.wait_count(p.ImuDatagram, 80)
    await board.command("quit")
    ev = await board.stdout_event("exit")
    assert await board.proc.wait() == 0
    await asyncio.sleep(0.05)
    while not board.host.queue.empty():
        board.log.append(board.host.queue.get_nowait())
    tracker = SequenceTracker()
    for _, f in board.log:
        tracker.observe(f.seq)
    c = tracker.counters
    unique = c.received - c.duplicates
    sent, dropped = int(ev["frames_sent"]), int(ev["frames_dropped"])
    assert dropped > 0
    assert unique + dropped == sent
    assert 0 < c.lost <= dropped


async def test_stim_source_file_is_replayed(start_board: StartBoard, tmp_path: Path) -> None:
    cap = tmp_path / "capture.bin"
    cap.write_bytes(b"\x00\x55junk" + VEC_93 + VEC_AF_CRLF + VEC_93[:20])
    board = await start_board("--stim-source", str(cap))
    assert board.ready["stim_source"] == "file"
    await board.wait_count(p.ImuDatagram, 6)
    imu = sorted(board.messages(p.ImuDatagram), key=lambda m: m.pulse_count)
    assert [m.raw for m in imu[:4]] == [VEC_93, VEC_AF_CRLF[:63], VEC_93, VEC_AF_CRLF[:63]]
    assert all(m.flags & p.ImuFlags.STIM_VALID for m in imu)


async def test_stim_source_pty_is_forwarded(start_board: StartBoard) -> None:
    master, slave = os.openpty()
    try:
        board = await start_board("--stim-source", os.ttyname(slave))
        assert board.ready["stim_source"] == "stream"
        for _ in range(5):
            os.write(master, VEC_93)
            await asyncio.sleep(0.01)
        await board.wait_count(p.ImuDatagram, 5)
        imu = board.messages(p.ImuDatagram)
        assert all(m.raw == VEC_93 for m in imu)
        assert sorted(m.pulse_count for m in imu) == [1, 2, 3, 4, 5]
    finally:
        os.close(master)
        os.close(slave)


def test_bad_options_are_refused(emulator_bin: Path) -> None:
    r = subprocess.run(
        [str(emulator_bin), "--imu-rate-hz", "0"], capture_output=True, text=True, timeout=10
    )
    assert r.returncode == 2 and "bad value '0' for --imu-rate-hz" in r.stderr
    r = subprocess.run(
        [str(emulator_bin), "--stim-source", "/nonexistent/x"],
        capture_output=True,
        text=True,
        timeout=10,
    )
    assert r.returncode == 2 and "cannot open STIM300 source" in r.stderr
    r = subprocess.run(
        [str(emulator_bin), "--bogus", "1"], capture_output=True, text=True, timeout=10
    )
    assert r.returncode == 2 and "unknown option --bogus" in r.stderr

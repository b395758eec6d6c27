"""sd_notify against a real AF_UNIX datagram socket, the watchdog policy, the unit file."""

from __future__ import annotations

import asyncio
import dataclasses
import os
import shutil
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from iohelpers import make_ctx, read_messages, stop_task

from usm_autonomy.config.loader import load_config
from usm_autonomy.config.schema import ClockSection
from usm_autonomy.core import messages as m
from usm_autonomy.core import topics as T
from usm_autonomy.io import build_io_nodes, config_document, io_nodes
from usm_autonomy.io.recorder import RecorderNode
from usm_autonomy.io.sdnotify import Notifier, NotifyError, SystemdNode, watchdog_period_s
from usm_autonomy.io.settings import IoSection, RecordingSection, SystemdSection
from usm_autonomy.mission.daemon import Daemon
from usm_autonomy.mission.hsm import MissionStateMachine

REPO = Path(__file__).resolve().parents[2]
UNIT = REPO / "configs/systemd/usm-autonomy.service"


@pytest.fixture
def manager(tmp_path: Path) -> Iterator[tuple[str, socket.socket]]:
    """A fake service manager: a datagram socket the daemon notifies."""
    path = str(tmp_path / "notify.sock")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(path)
    srv.setblocking(False)
    try:
        yield path, srv
    finally:
        srv.close()


def _recv_all(srv: socket.socket) -> list[str]:
    out = []
    while True:
        try:
            out.append(srv.recv(4096).decode())
        except BlockingIOError:
            return out


def test_notifier_datagrams(manager: tuple[str, socket.socket]) -> None:
    path, srv = manager
    n = Notifier(path)
    assert n.ready("mission IDLE") and n.watchdog() and n.status("x") and n.stopping()
    assert _recv_all(srv) == [
        "READY=1\nSTATUS=mission IDLE",
        "WATCHDOG=1",
        "STATUS=x",
        "STOPPING=1",
    ]
    # a manager that stops reading: the queue fills and sends fail at once, never block
    with pytest.raises(NotifyError, match="failed"):
        for _ in range(10_000):
            n.watchdog()
    assert len(_recv_all(srv)) >= 1
    assert not Notifier("").send(READY=1)  # no manager: nothing sent, no error
    with pytest.raises(NotifyError, match="absolute path"):
        Notifier("relative/sock")
    gone = Notifier(path + ".missing")
    with pytest.raises(NotifyError, match="failed"):
        gone.ready()


def test_notifier_abstract_namespace() -> None:
    name = f"usm-test-{os.getpid()}"
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind("\0" + name)
    try:
        Notifier("@" + name).watchdog()
        assert srv.recv(100) == b"WATCHDOG=1"
    finally:
        srv.close()


def test_watchdog_period_from_environment() -> None:
    assert watchdog_period_s({"WATCHDOG_USEC": "5000000"}) == 2.5
    assert watchdog_period_s({}) is None
    assert watchdog_period_s({"WATCHDOG_USEC": "1000", "WATCHDOG_PID": "1"}) is None
    me = str(os.getpid())
    assert watchdog_period_s({"WATCHDOG_USEC": "1000", "WATCHDOG_PID": me}) == 0.0005
    with pytest.raises(ValueError, match="integer"):
        watchdog_period_s({"WATCHDOG_USEC": "soon"})


async def test_ready_after_idle_and_watchdog_only_while_control_on_time(
    manager: tuple[str, socket.socket],
) -> None:
    path, srv = manager
    got: list[str] = []

    async def collect() -> None:  # the fake manager reads promptly, like systemd
        loop = asyncio.get_running_loop()
        while True:
            got.append((await loop.sock_recv(srv, 4096)).decode())

    collector = asyncio.create_task(collect())
    ctx, _ = make_ctx()
    hsm = MissionStateMachine()
    node = SystemdNode(
        ctx,
        hsm,
        SystemdSection(control_timeout_s=0.15),
        Notifier(path),
        env={"WATCHDOG_USEC": "60000"},
    )
    task = asyncio.create_task(node.run())
    stop = asyncio.Event()

    async def lag() -> None:
        while not stop.is_set():
            ctx.bus.publish(T.LOOP_LAG, m.LoopLag(0, 0.1, 0.5, 1.0, 10))
            await asyncio.sleep(0.05)

    def since(mark: int) -> list[str]:
        return got[mark:]

    lagger = asyncio.create_task(lag())
    await asyncio.sleep(0.2)
    assert not any("READY" in d for d in got)  # still booting
    for trig in ("hardware_ok", "sensors_ok", "slam_initialised", "boot_complete"):
        await hsm.fire(trig)
    await asyncio.sleep(0.25)
    ready = got.index("READY=1\nSTATUS=mission IDLE")
    assert got[ready + 1 :].count("WATCHDOG=1") >= 2
    mark = len(got)
    await hsm.fire("start_mission")  # DP: the controller must now be publishing
    await asyncio.sleep(0.25)
    assert "STATUS=watchdog withheld: no control command in DP" in since(mark)
    mark = len(got)
    await asyncio.sleep(0.15)
    assert "WATCHDOG=1" not in since(mark)

    async def control() -> None:
        while not stop.is_set():
            ctx.bus.publish(T.CMD_VELOCITY, m.VelocityCommand(0, np.zeros(6), np.zeros(9)))
            await asyncio.sleep(0.02)

    ctl = asyncio.create_task(control())
    await asyncio.sleep(0.3)
    assert since(mark).count("WATCHDOG=1") >= 2
    assert any("watchdog resumed" in d for d in since(mark))
    await stop_task(ctl)
    mark = len(got)
    await asyncio.sleep(0.4)  # control stopped: the pings stop
    late = [i for i, d in enumerate(since(mark)) if "control loop late" in d]
    assert late and "WATCHDOG=1" not in since(mark)[late[0] :]
    stop.set()
    await stop_task(lagger)
    await stop_task(task)
    await node.stop()
    await asyncio.sleep(0.05)
    await stop_task(collector)
    assert got[-1] == "STOPPING=1\nSTATUS=stopping in DP"
    assert node.send_errors == 0


async def test_daemon_boot_with_io_nodes_sends_ready_and_records_boot(
    tmp_path: Path,
    manager: tuple[str, socket.socket],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    path, srv = manager
    monkeypatch.setenv("NOTIFY_SOCKET", path)
    cfg = load_config()
    cfg = dataclasses.replace(
        cfg, daemon=cfg.daemon.model_copy(update={"clock": ClockSection(kind="sim", sim_rate=1.0)})
    )
    io = IoSection(recording=RecordingSection(enabled=True, directory=str(tmp_path / "rec")))
    made: list[object] = []

    class IoDaemon(Daemon):
        def _build(self, ctx):  # type: ignore[no-untyped-def]
            nodes = super()._build(ctx)
            extra = build_io_nodes(io, "usm1", ctx, self.hsm, config_doc=config_document(self.cfg))
            made.extend(extra)
            return nodes + extra

    summary = await IoDaemon(cfg, builtin_nodes=False).run(duration_s=1.2)
    assert summary.states[-1] == "IDLE"
    assert [type(n).__name__ for n in made] == ["RecorderNode", "SystemdNode"]
    got = _recv_all(srv)
    assert any(d.startswith("READY=1") for d in got) and got[-1].startswith("STOPPING=1")
    rec = next(n for n in made if isinstance(n, RecorderNode))
    states = [d for _, _, d in read_messages(rec.writer.stats.files[0], ["mission/state"])]
    assert b'"state":"IDLE"' in states[-1] and len(states) >= 4
    # the default io section (no [io] table yet) adds nothing but the notifier
    monkeypatch.delenv("NOTIFY_SOCKET")
    ctx, _ = make_ctx()
    assert io_nodes(cfg, ctx, MissionStateMachine()) == []


def test_unit_file_settings() -> None:
    text = UNIT.read_text()
    lines = {
        ln.split("=", 1)[0]: ln.split("=", 1)[1]
        for ln in text.splitlines()
        if "=" in ln and not ln.startswith("#")
    }
    assert lines["Type"] == "notify" and lines["Restart"] == "on-failure"
    assert lines["WatchdogSec"] and lines["ProtectSystem"] == "strict"
    assert lines["NoNewPrivileges"] == "yes" and lines["DevicePolicy"] == "closed"
    assert "char-ttyUSB rw" in text and "MemoryDenyWriteExecute" not in lines
    assert "PrivateDevices" not in lines


@pytest.mark.skipif(
    shutil.which("systemd-analyze") is None,
    reason="systemd-analyze not installed (apt package systemd)",
)
def test_systemd_analyze_verify(tmp_path: Path) -> None:
    exe = Path(sys.executable).with_name("usm-autonomy")
    if not exe.exists():
        pytest.skip("the usm-autonomy console script is not installed in this environment")
    unit = tmp_path / "usm-autonomy.service"
    unit.write_text(UNIT.read_text().replace("/opt/usm-autonomy/.venv/bin/usm-autonomy", str(exe)))
    r = subprocess.run(
        ["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stderr
    assert "usm-autonomy.service" not in r.stderr, r.stderr  # no warnings about our unit

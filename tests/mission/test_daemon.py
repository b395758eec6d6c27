from __future__ import annotations

import asyncio
import signal
import subprocess
import time
from pathlib import Path

import pytest

from usm_autonomy.config.loader import Config, load_config
from usm_autonomy.core.clock import SimClock
from usm_autonomy.core.node import Node, RestartPolicy
from usm_autonomy.core.topics import MISSION_STATE
from usm_autonomy.mission import daemon as daemon_mod
from usm_autonomy.mission.daemon import Daemon


@pytest.fixture
def cfg(repo: Path) -> Config:
    return load_config(repo / "configs" / "daemon.toml")


@pytest.fixture
def factories():
    saved = dict(daemon_mod.NODE_FACTORIES)
    daemon_mod.NODE_FACTORIES.clear()
    yield daemon_mod.NODE_FACTORIES
    daemon_mod.NODE_FACTORIES.clear()
    daemon_mod.NODE_FACTORIES.update(saved)


async def test_boots_to_idle_and_stops_after_duration(cfg: Config, factories) -> None:
    d = Daemon(cfg, clock=SimClock(0), builtin_nodes=False)
    summary = await asyncio.wait_for(d.run(duration_s=0.5), 10)
    assert summary.exit_code == 0
    assert summary.states == ["BOOT_HARDWARE", "BOOT_SENSORS", "BOOT_SLAM", "BOOT_READY", "IDLE"]
    assert summary.reason == "duration reached"
    assert d.bus is not None and d.bus.closed


class SlowSensor(Node):
    """A sensor whose first sample never arrives (stands in for a silent device)."""

    name = "slow_sensor"
    boot_step = "sensors"
    stopped = False

    async def wait_ready(self) -> None:
        await asyncio.Event().wait()

    async def run(self) -> None:
        await asyncio.Event().wait()

    async def stop(self) -> None:
        SlowSensor.stopped = True


async def test_stop_during_boot_is_clean(cfg: Config, factories) -> None:
    factories["test"] = lambda c, ctx: [SlowSensor(ctx)]
    d = Daemon(cfg, clock=SimClock(0), builtin_nodes=False)
    run = asyncio.create_task(d.run())
    for _ in range(200):
        await asyncio.sleep(0.01)
        if d.hsm.state == "BOOT_SENSORS":
            break
    assert d.hsm.state == "BOOT_SENSORS"
    d.request_stop("test")
    summary = await asyncio.wait_for(run, 10)
    assert summary.exit_code == 0 and SlowSensor.stopped
    assert summary.states[-1] == "BOOT_SENSORS"


class Crashy(Node):
    name = "crashy"
    restart_policy = RestartPolicy(max_restarts=1, backoff_s=0.001)

    async def run(self) -> None:
        raise RuntimeError("driver exploded")


async def test_failing_node_escalates_to_abort(cfg: Config, factories) -> None:
    factories["test"] = lambda c, ctx: [Crashy(ctx)]
    d = Daemon(cfg, clock=SimClock(0), builtin_nodes=False)
    run = asyncio.create_task(d.run())
    for _ in range(300):
        await asyncio.sleep(0.01)
        if d.hsm.state == "ABORT":
            break
    d.request_stop("test")
    summary = await asyncio.wait_for(run, 10)
    assert "ABORT" in summary.states
    refused_or_fault = [r for r in d.hsm.history if r.trigger == "fault"]
    assert refused_or_fault and refused_or_fault[0].accepted


async def test_boot_step_failure_aborts_with_reason(cfg: Config, factories) -> None:
    class BadDriver(Node):
        name = "bad_driver"
        boot_step = "hardware"

        async def configure(self) -> None:
            raise OSError("/dev/ttyUSB0: no such device")

    factories["test"] = lambda c, ctx: [BadDriver(ctx)]
    d = Daemon(cfg, clock=SimClock(0), builtin_nodes=False)
    summary = await asyncio.wait_for(d.run(duration_s=0.3), 10)
    assert summary.states[-1] == "ABORT"
    failed = [r for r in d.hsm.history if r.trigger == "boot_failed"]
    assert failed and "no such device" in failed[0].reason


async def test_state_changes_are_published(cfg: Config, factories) -> None:
    seen: list[str] = []

    class Watcher(Node):
        name = "watcher"

        async def run(self) -> None:
            async for m in self.ctx.bus.subscribe(MISSION_STATE):
                seen.append(m.state)

    factories["test"] = lambda c, ctx: [Watcher(ctx)]
    await asyncio.wait_for(
        Daemon(cfg, clock=SimClock(0), builtin_nodes=False).run(duration_s=0.5), 10
    )
    # the watcher starts in the READY step, so it sees the final transition to IDLE
    assert seen[-1:] == ["IDLE"]


def test_cli_run_boots_to_idle_and_exits_zero(usm_cmd, cli_env) -> None:
    p = subprocess.run(
        [*usm_cmd, "run", "--duration", "1.5", "--log-format", "json"],
        capture_output=True,
        text=True,
        env=cli_env,
        timeout=60,
    )
    assert p.returncode == 0, p.stderr
    assert '"state": "IDLE"' in p.stderr
    assert "daemon stopped (duration reached)" in p.stderr
    assert p.stderr.lstrip().startswith("<")  # journald priority prefixes


@pytest.mark.parametrize("delay_s", [0.3, 1.0])
def test_cli_sigterm_exits_cleanly(usm_cmd, cli_env, delay_s: float) -> None:
    p = subprocess.Popen(
        [*usm_cmd, "run", "--log-format", "json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=cli_env,
    )
    assert p.stderr is not None
    # SIGTERM before the interpreter reaches our code kills it (-15): wait for the first log
    # line (start-up has begun), then terminate during boot (0.3 s) or later (1.0 s).
    first = p.stderr.readline()
    time.sleep(delay_s)
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=30)
    err = first + err
    assert p.returncode == 0, err
    assert "signal SIGTERM" in err or "terminated during start-up" in err


def test_cli_run_refuses_invalid_config(tmp_path: Path, usm_cmd, cli_env) -> None:
    bad = tmp_path / "daemon.toml"
    bad.write_text("[daemon]\nworkers = 0\n")
    p = subprocess.run(
        [*usm_cmd, "run", "--config", str(bad)],
        capture_output=True,
        text=True,
        env=cli_env,
        timeout=60,
    )
    assert p.returncode == 2 and "daemon.workers" in p.stderr

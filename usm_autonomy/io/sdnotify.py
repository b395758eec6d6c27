"""systemd readiness and watchdog (``Type=notify``, ``WatchdogSec=``) without libsystemd.

The protocol (sd_notify(3)): one ``AF_UNIX`` datagram of ``KEY=value`` lines to the socket in
``$NOTIFY_SOCKET`` (a leading ``@`` means the abstract namespace). ``Notifier`` sends it and,
unlike the old ``sdnotify`` package, reports failures instead of swallowing them.

``SystemdNode`` sends ``READY=1`` once the mission state machine first reaches IDLE (the boot
steps have then brought up the drivers, the Zenoh session and every node), ``STATUS=`` lines
with the mission state, ``STOPPING=1`` on shutdown, and ``WATCHDOG=1`` every half
``WATCHDOG_USEC`` *only while the daemon is healthy in the sense that matters*: the loop-lag
monitor reports fresh figures below ``max_loop_lag_ms`` and, while the vehicle is in DP or MOVE
(where the controller runs), the newest control command is younger than
``control_timeout_s``. A wedged or late control loop therefore stops the pings and systemd
restarts the daemon (``Restart=on-failure``), instead of a timer pinging a stuck process.
"""

from __future__ import annotations

import asyncio
import os
import socket
import time
from collections.abc import Mapping

from usm_autonomy.core import topics as T
from usm_autonomy.core.node import Node, NodeContext
from usm_autonomy.io.settings import SystemdSection
from usm_autonomy.mission.hsm import MissionStateMachine

__all__ = ["NotifyError", "Notifier", "watchdog_period_s", "SystemdNode"]

_CONTROL_STATES = ("DP", "MOVE")


class NotifyError(OSError):
    """The notification could not be sent (bad socket path, manager gone)."""


class Notifier:
    """Sends sd_notify datagrams to ``socket_path`` (default: ``$NOTIFY_SOCKET``).

    A socket is opened per message (a few per watchdog period), so nothing is left open.
    """

    def __init__(self, socket_path: str | None = None) -> None:
        path = socket_path if socket_path is not None else os.environ.get("NOTIFY_SOCKET", "")
        self.path = path
        self._addr: str | bytes = ("\0" + path[1:]) if path.startswith("@") else path
        if path and not path.startswith(("/", "@")):
            raise NotifyError(f"NOTIFY_SOCKET must be an absolute path or @name, got {path!r}")

    @property
    def enabled(self) -> bool:
        return bool(self.path)

    def send(self, **fields: str | int) -> bool:
        """Send ``KEY=value`` lines; False when no socket is configured."""
        if not self.path:
            return False
        msg = "\n".join(f"{k}={v}" for k, v in fields.items())
        if "\0" in msg:
            raise ValueError("sd_notify fields must not contain NUL bytes")
        try:
            with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
                # never wait on a busy manager: a full queue is an error, not a stall
                sock.sendto(msg.encode(), socket.MSG_DONTWAIT, self._addr)
        except OSError as exc:
            raise NotifyError(exc.errno, f"sd_notify to {self.path!r} failed: {exc}") from None
        return True

    def ready(self, status: str = "") -> bool:
        return self.send(READY=1, **({"STATUS": status} if status else {}))

    def status(self, text: str) -> bool:
        return self.send(STATUS=text)

    def watchdog(self) -> bool:
        return self.send(WATCHDOG=1)

    def stopping(self, status: str = "") -> bool:
        return self.send(STOPPING=1, **({"STATUS": status} if status else {}))


def watchdog_period_s(env: Mapping[str, str] | None = None) -> float | None:
    """Half of ``WATCHDOG_USEC`` [s], or None when the watchdog is off or for another PID."""
    e = os.environ if env is None else env
    usec = e.get("WATCHDOG_USEC", "")
    if not usec:
        return None
    pid = e.get("WATCHDOG_PID", "")
    if pid and pid != str(os.getpid()):
        return None
    try:
        value = int(usec)
    except ValueError:
        raise ValueError(f"WATCHDOG_USEC must be an integer, got {usec!r}") from None
    if value <= 0:
        return None
    return value / 2e6


class SystemdNode(Node):
    """READY / STATUS / WATCHDOG / STOPPING for the unit (see the module docstring)."""

    name = "systemd"
    boot_step = "hardware"

    def __init__(
        self,
        ctx: NodeContext,
        hsm: MissionStateMachine,
        settings: SystemdSection | None = None,
        notifier: Notifier | None = None,
        env: Mapping[str, str] | None = None,
    ) -> None:
        super().__init__(ctx)
        self.hsm = hsm
        self.s = settings or SystemdSection()
        self.notifier = notifier or Notifier()
        self.period_s = watchdog_period_s(env)
        self._lag = ctx.bus.subscribe(T.LOOP_LAG)
        self._cmd = ctx.bus.subscribe(T.CMD_VELOCITY)
        self._lag_rx: float | None = None
        self._lag_p99 = 0.0
        self._cmd_rx: float | None = None
        self._ready = asyncio.Event()
        self.ready_sent = False
        self.pings = 0
        self.send_errors = 0
        self.withheld = ""
        hsm.add_listener(self._on_state)

    def _on_state(self, previous: str, state: str, trigger: str) -> None:
        if state == "IDLE":
            self._ready.set()
        if self.ready_sent:
            try:
                self.notifier.status(f"mission {state} (after {trigger})")
            except NotifyError as exc:
                self.send_errors += 1
                self.log.warning("%s", exc)

    def healthy(self, now: float) -> str:
        """'' when the watchdog may be pinged, else why not."""
        stale = max(3.0, 4 * self.period_s) if self.period_s else 3.0
        if self._lag_rx is None or now - self._lag_rx > stale:
            return "no fresh loop-lag report"
        if self._lag_p99 > self.s.max_loop_lag_ms:
            return f"event-loop lag p99 {self._lag_p99:.0f} ms > {self.s.max_loop_lag_ms:g} ms"
        if self.hsm.state in _CONTROL_STATES:
            if self._cmd_rx is None:
                return f"no control command in {self.hsm.state}"
            age = now - self._cmd_rx
            if age > self.s.control_timeout_s:
                return f"control loop late: last command {age * 1e3:.0f} ms ago"
        return ""

    async def _watch_inputs(self) -> None:
        async def lag() -> None:
            async for m in self._lag:
                self._lag_rx = time.monotonic()
                self._lag_p99 = m.p99_ms

        async def cmd() -> None:
            async for _ in self._cmd:
                self._cmd_rx = time.monotonic()

        async with asyncio.TaskGroup() as tg:
            tg.create_task(lag())
            tg.create_task(cmd())

    async def run(self) -> None:
        if not self.notifier.enabled:
            return
        inputs = asyncio.get_running_loop().create_task(self._watch_inputs())
        try:
            if self.hsm.state == "IDLE":
                self._ready.set()
            self.notifier.status(f"booting ({self.hsm.state})")
            await self._ready.wait()
            self.notifier.ready(f"mission {self.hsm.state}")
            self.ready_sent = True
            period = self.period_s
            if period is None:
                await asyncio.Event().wait()  # nothing more to do until cancelled
                return
            while True:
                await asyncio.sleep(period)
                why = self.healthy(time.monotonic())
                try:
                    if not why:
                        self.notifier.watchdog()
                        self.pings += 1
                        if self.withheld:
                            self.withheld = ""
                            self.notifier.status(f"mission {self.hsm.state}; watchdog resumed")
                    elif why != self.withheld:
                        self.withheld = why
                        self.log.warning("watchdog withheld: %s", why)
                        self.notifier.status(f"watchdog withheld: {why}")
                except NotifyError as exc:  # the manager is busy or gone: keep trying
                    self.send_errors += 1
                    if self.send_errors <= 3:
                        self.log.warning("%s", exc)
        finally:
            inputs.cancel()
            await asyncio.gather(inputs, return_exceptions=True)

    async def stop(self) -> None:
        if self.notifier.enabled:
            try:
                self.notifier.stopping(f"stopping in {self.hsm.state}")
            except NotifyError as exc:
                self.log.warning("%s", exc)

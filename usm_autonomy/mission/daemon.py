"""Daemon wiring: build the bus, clock and nodes from the config, boot, run, shut down.

Boot follows the nested BOOT states of figure 3.2: nodes declare the step that brings them up
(``Node.boot_step``); at each step the daemon configures and starts those nodes and awaits their
``wait_ready`` under ``boot.step_timeout_s``, then fires the step's trigger. A failing step
fires ``boot_failed`` (-> ABORT). SIGINT/SIGTERM or the duration end the run; shutdown cancels
every task, stops nodes in reverse order and closes the bus, and the exit code is 0.
"""

from __future__ import annotations

import asyncio
import logging
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from usm_autonomy.config.loader import Config
from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import NS_PER_S, Clock, RealClock, SimClock
from usm_autonomy.core.looplag import LoopLagMonitor
from usm_autonomy.core.messages import Event, HealthLevel, MissionState
from usm_autonomy.core.node import Node, NodeContext, RestartPolicy, Supervisor, WorkerPool
from usm_autonomy.core.topics import EVENTS, HEALTH, MISSION_STATE
from usm_autonomy.mission.hsm import MissionStateMachine

__all__ = ["MissionNode", "Daemon", "RunSummary", "NodeFactory", "NODE_FACTORIES"]

log = logging.getLogger("usm_autonomy.daemon")
logging.getLogger("transitions").setLevel(logging.WARNING)  # its per-callback INFO is noise

BOOT_STEPS: list[tuple[str, str, str]] = [
    # (node boot_step, trigger fired when the step is done, what the step waits for)
    ("hardware", "hardware_ok", "drivers configured"),
    ("sensors", "sensors_ok", "first data from every sensor"),
    ("slam", "slam_initialised", "SLAM tracking"),
    ("ready", "boot_complete", "remaining nodes started"),
]

NodeFactory = Callable[[Config, NodeContext], list[Node]]
#: Extra factories contributing nodes, by name (tests and plug-ins register theirs here).
NODE_FACTORIES: dict[str, NodeFactory] = {}

#: The subsystems' own factories, imported only when the daemon builds its nodes:
#: (name, "module:function", sources it runs with).
BUILTIN_FACTORIES: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("syncboard", "usm_autonomy.drivers.syncboard.node:syncboard_nodes", ("hardware",)),
    ("stim300", "usm_autonomy.drivers.stim300.driver:stim300_nodes", ("hardware",)),
    ("gige", "usm_autonomy.drivers.gige.node:gige_nodes", ("hardware",)),
    ("sim", "usm_autonomy.sim.node:sim_nodes", ("sim",)),
    ("mission", "usm_autonomy.mission.pipe_inspection:mission_nodes", ("sim",)),
    ("exploration", "usm_autonomy.mission.exploration_mission:exploration_nodes", ("sim",)),
    ("slam", "usm_autonomy.slam.node:slam_nodes", ("sim", "hardware", "replay")),
    ("semantic", "usm_autonomy.perception.semantic_node:semantic_nodes",
     ("sim", "hardware", "replay")),
    ("planning", "usm_autonomy.planning.node:planning_nodes", ("sim", "hardware", "replay")),
    ("control", "usm_autonomy.control.node:control_nodes", ("sim", "hardware", "replay")),
    ("report", "usm_autonomy.mission.report:report_nodes", ("sim", "hardware")),
)


def _builtin(cfg: Config) -> dict[str, NodeFactory]:
    import importlib

    out: dict[str, NodeFactory] = {}
    for name, target, sources in BUILTIN_FACTORIES:
        if cfg.daemon.daemon.source not in sources:
            continue
        mod, fn = target.split(":")
        out[name] = getattr(importlib.import_module(mod), fn)
    return out


class MissionNode(Node):
    """Owns the state machine: maps module events to triggers, publishes state changes."""

    name = "mission"
    restart_policy = RestartPolicy(max_restarts=10)

    def __init__(self, ctx: NodeContext, hsm: MissionStateMachine) -> None:
        super().__init__(ctx)
        self.hsm = hsm
        self.visited: list[str] = [hsm.state]
        hsm.add_listener(self._on_change)
        self._events = ctx.bus.subscribe(EVENTS)
        self._health = ctx.bus.subscribe(HEALTH)
        self.health: dict[str, HealthLevel] = {}

    def _on_change(self, previous: str, state: str, trigger: str) -> None:
        self.visited.append(state)
        self.ctx.bus.publish(
            MISSION_STATE, MissionState(self.ctx.clock.now_ns(), state, previous, trigger)
        )

    async def run(self) -> None:
        async def events() -> None:
            async for ev in self._events:
                res = await self.hsm.fire_event(ev.source, ev.name, ev.reason)
                if res is None:
                    self.log.debug("event %s/%s has no mission transition", ev.source, ev.name)

        async def health() -> None:
            async for h in self._health:
                prev = self.health.get(h.source)
                self.health[h.source] = h.level
                if prev != h.level:
                    self.log.info("health %s: %s %s", h.source, h.level.name, h.message)

        async with asyncio.TaskGroup() as tg:
            tg.create_task(events())
            tg.create_task(health())


@dataclass
class RunSummary:
    exit_code: int = 0
    states: list[str] = field(default_factory=list)
    idle_after_s: float | None = None
    loop_lag_p99_ms: float | None = None
    reason: str = ""


class Daemon:
    """One daemon instance: ``await Daemon(cfg).run(duration_s)``."""

    def __init__(
        self, cfg: Config, clock: Clock | None = None, builtin_nodes: bool = True
    ) -> None:
        self.cfg = cfg
        self.builtin_nodes = builtin_nodes
        d = cfg.daemon
        if clock is None:
            clock = SimClock(0) if d.clock.kind == "sim" else RealClock()
        self.clock = clock
        self.stop_event = asyncio.Event()
        self.hsm = MissionStateMachine()
        self.bus: Bus | None = None
        self.supervisor: Supervisor | None = None
        self.mission: MissionNode | None = None
        self.looplag: LoopLagMonitor | None = None
        self.summary = RunSummary()
        self._pacer: asyncio.Task[None] | None = None

    def request_stop(self, reason: str = "") -> None:
        if not self.stop_event.is_set():
            self.summary.reason = reason
            log.info("stop requested%s", f": {reason}" if reason else "")
            self.stop_event.set()

    def _stop_when_complete(self, previous: str, state: str, trigger: str) -> None:
        if state == "IDLE" and trigger == "mission_complete":
            self.request_stop("mission complete")

    async def _escalate(self, node: Node, exc: BaseException) -> None:
        assert self.bus is not None
        self.bus.publish(
            EVENTS,
            Event(self.clock.now_ns(), "supervisor", "node_failed", f"{node.name}: {exc}"),
        )

    def _build(self, ctx: NodeContext) -> list[Node]:
        d = self.cfg.daemon
        self.looplag = LoopLagMonitor(
            ctx,
            period_s=d.loop_lag.period_ms / 1e3,
            report_s=d.loop_lag.report_s,
            warn_p99_ms=d.loop_lag.warn_p99_ms,
        )
        self.mission = MissionNode(ctx, self.hsm)
        if self.cfg.mission.exit_when_done:
            self.hsm.add_listener(self._stop_when_complete)
        nodes: list[Node] = [self.looplag, self.mission]
        if self.builtin_nodes:  # Zenoh bridge, commands, recorder, systemd (need the HSM)
            from usm_autonomy.io import io_nodes

            nodes.extend(io_nodes(self.cfg, ctx, self.hsm))
        builtin = _builtin(self.cfg) if self.builtin_nodes else {}
        for name, factory in {**builtin, **NODE_FACTORIES}.items():
            made = factory(self.cfg, ctx)
            log.info("%s contributes nodes: %s", name, ", ".join(n.name for n in made) or "none")
            nodes.extend(made)
        return nodes

    def _start_sim_time(self) -> None:
        """Simulated time starts once the (simulated) hardware is up: compiling or loading the
        renderer must not eat into the mission or into ``--duration``."""
        if isinstance(self.clock, SimClock) and self._pacer is None:
            rate = self.cfg.daemon.clock.sim_rate or None
            self._pacer = asyncio.get_running_loop().create_task(
                self.clock.run(rate=rate), name="sim-clock"
            )

    async def _boot(self, nodes: list[Node], t0: float) -> None:
        assert self.supervisor is not None
        timeout = self.cfg.daemon.boot.step_timeout_s
        for step, trigger, waits_for in BOOT_STEPS:
            started = set(self.supervisor.started)
            step_nodes = [n for n in nodes if n.boot_step == step and n.name not in started]
            if not step_nodes and step != "ready":
                log.info("boot %s: no node in this step, nothing to wait for (%s)", step, waits_for)
            try:
                for n in step_nodes:
                    await asyncio.wait_for(n.configure(), timeout)
                    self.supervisor.start(n)
                for n in step_nodes:
                    await asyncio.wait_for(n.wait_ready(), timeout)
            except Exception as exc:
                self._start_sim_time()
                what = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                log.error("boot step %s failed (%s): %s", step, waits_for, what)
                await self.hsm.fire("boot_failed", reason=f"{step}: {what}", source="daemon")
                return
            if step == "hardware":
                self._start_sim_time()
            res = await self.hsm.fire(trigger, source="daemon")
            if not res.accepted:
                log.error("boot step %s: %s", step, res.reason)
                return
        self.summary.idle_after_s = time.perf_counter() - t0
        log.info("daemon IDLE %.2f s after start", self.summary.idle_after_s)

    async def run(self, duration_s: float | None = None, t0: float | None = None) -> RunSummary:
        """Boot, run until stopped or ``duration_s`` of vehicle-clock time, shut down."""
        t0 = time.perf_counter() if t0 is None else t0
        loop = asyncio.get_running_loop()
        d = self.cfg.daemon
        self.bus = Bus()
        workers = WorkerPool(d.daemon.workers)
        ctx = NodeContext(self.bus, self.clock, workers, logging.getLogger("usm_autonomy"))
        self.supervisor = Supervisor(ctx, escalate=self._escalate)
        installed: list[signal.Signals] = []
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, self.request_stop, f"signal {sig.name}")
                installed.append(sig)
            except (NotImplementedError, RuntimeError, ValueError):
                pass  # not the main thread (tests); stop with request_stop()
        log.info(
            "usm-autonomy daemon starting: vehicle %s, source %s, clock %s%s",
            d.daemon.vehicle_name,
            d.daemon.source,
            self.clock.kind,
            f" x{d.clock.sim_rate:g}" if self.clock.kind == "sim" else "",
        )
        boot: asyncio.Task[None] | None = None
        try:
            nodes = self._build(ctx)
            for n in nodes:
                self.supervisor.add(n)
            for core_node in nodes[:2]:  # loop-lag monitor and mission: up before boot
                await core_node.configure()
                self.supervisor.start(core_node)
            if d.daemon.source == "sim" and not any(n.name.startswith("sim") for n in nodes):
                log.warning(
                    "source 'sim': the built-in simulator is not part of this build yet; "
                    "running the core nodes only (%s)",
                    ", ".join(n.name for n in nodes),
                )
            boot = loop.create_task(self._boot(nodes, t0), name="boot")
            waiters: list[asyncio.Task[object]] = [
                loop.create_task(self.stop_event.wait(), name="stop-wait")
            ]
            if duration_s is not None:
                waiters.append(
                    loop.create_task(self.clock.sleep(int(duration_s * NS_PER_S)), name="duration")
                )
            done, _ = await asyncio.wait(waiters, return_when=asyncio.FIRST_COMPLETED)
            if waiters[-1] in done and duration_s is not None:
                log.info("duration %.3g s reached", duration_s)
                self.summary.reason = self.summary.reason or "duration reached"
            for w in waiters:
                w.cancel()
        finally:
            if boot is not None and not boot.done():
                boot.cancel()
                await asyncio.gather(boot, return_exceptions=True)
            await self.supervisor.stop_all()
            if self._pacer is not None:
                self._pacer.cancel()
                await asyncio.gather(self._pacer, return_exceptions=True)
            self.bus.close()
            workers.shutdown()
            for sig in installed:
                loop.remove_signal_handler(sig)
        self.summary.states = list(self.mission.visited) if self.mission else []
        if self.looplag is not None and self.looplag.last is not None:
            self.summary.loop_lag_p99_ms = self.looplag.last.p99_ms
        log.info(
            "daemon stopped (%s); states visited: %s",
            self.summary.reason or "stopped",
            " -> ".join(self.summary.states),
        )
        return self.summary

"""Node lifecycle, supervision and the CPU worker pool.

A node is the thin async shell around a pure core: ``configure`` (validate, open resources),
``run`` (the long-running body: subscribe, call the core, publish) and ``stop`` (close
resources). The ``Supervisor`` runs every node's ``run`` as a task; a node that raises is
reported on the health topic, restarted with back-off per its ``RestartPolicy`` and, once the
policy is exhausted, escalated (the daemon turns that into a ``fault`` event of the mission
state machine). Heavy computation goes through ``WorkerPool.run`` so the loop never blocks.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any, ParamSpec, TypeVar

from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import Clock
from usm_autonomy.core.messages import Health, HealthLevel
from usm_autonomy.core.topics import HEALTH

__all__ = ["RestartPolicy", "NodeContext", "Node", "Supervisor", "WorkerPool", "NodeStatus"]

P = ParamSpec("P")
R = TypeVar("R")


class WorkerPool:
    """A small thread pool for CPU work (Numba ``nogil`` kernels, onnxruntime, OMPL)."""

    def __init__(self, max_workers: int = 2) -> None:
        self._executor = concurrent.futures.ThreadPoolExecutor(
            max_workers=max_workers, thread_name_prefix="usm-worker"
        )
        self.max_workers = max_workers

    async def run(self, fn: Callable[P, R], *args: P.args, **kwargs: P.kwargs) -> R:
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._executor, lambda: fn(*args, **kwargs))

    def shutdown(self) -> None:
        self._executor.shutdown(wait=True, cancel_futures=True)


@dataclass(frozen=True, slots=True)
class RestartPolicy:
    """How the supervisor treats a node whose ``run`` raised."""

    max_restarts: int = 3  # restarts allowed before escalation
    backoff_s: float = 0.5  # first back-off; doubles per restart
    backoff_max_s: float = 10.0


@dataclass(slots=True)
class NodeContext:
    """What a node gets from the daemon: the bus, the clock, the worker pool and a logger."""

    bus: Bus
    clock: Clock
    workers: WorkerPool
    log: logging.Logger = field(default_factory=lambda: logging.getLogger("usm_autonomy"))


class Node:
    """Base class of every daemon node. Override the three lifecycle coroutines."""

    name: str = "node"
    restart_policy: RestartPolicy = RestartPolicy()
    #: boot step that brings this node up: "hardware", "sensors", "slam" or "ready"
    boot_step: str = "ready"

    def __init__(self, ctx: NodeContext, name: str | None = None) -> None:
        if name is not None:
            self.name = name
        self.ctx = ctx
        self.log = ctx.log.getChild(self.name)

    async def configure(self) -> None:
        """Validate settings and open resources; raising here fails the boot step."""

    async def wait_ready(self) -> None:
        """Return once the node is usable (first sensor data, SLAM tracking, ...).

        Awaited by the daemon during the node's boot step, under the step timeout.
        """

    async def run(self) -> None:
        """The node's body; returning ends the node normally."""

    async def stop(self) -> None:
        """Release resources; called once after ``run`` has been cancelled or has returned."""

    def report(self, level: HealthLevel, message: str = "", restarts: int = 0) -> None:
        """Publish this node's health."""
        self.ctx.bus.publish(
            HEALTH,
            Health(
                t_ns=self.ctx.clock.now_ns(),
                source=self.name,
                level=level,
                message=message,
                restarts=restarts,
            ),
        )


@dataclass(slots=True)
class NodeStatus:
    name: str
    level: HealthLevel = HealthLevel.OK
    restarts: int = 0
    running: bool = False
    last_error: str = ""


EscalateFn = Callable[[Node, BaseException], Awaitable[None] | None]


class Supervisor:
    """Starts, watches, restarts and stops a set of nodes."""

    def __init__(self, ctx: NodeContext, escalate: EscalateFn | None = None) -> None:
        self.ctx = ctx
        self._escalate = escalate
        self._nodes: list[Node] = []
        self._tasks: dict[str, asyncio.Task[None]] = {}
        self.status: dict[str, NodeStatus] = {}
        self._log = ctx.log.getChild("supervisor")

    @property
    def nodes(self) -> list[Node]:
        return list(self._nodes)

    @property
    def started(self) -> list[str]:
        """Names of nodes whose supervision task has been started."""
        return list(self._tasks)

    def add(self, node: Node) -> Node:
        if node.name in self.status:
            raise ValueError(f"a node named {node.name!r} is already supervised")
        self._nodes.append(node)
        self.status[node.name] = NodeStatus(node.name)
        return node

    async def configure(self, node: Node) -> None:
        await node.configure()

    def start(self, node: Node) -> None:
        """Start supervising ``node.run`` (call ``configure`` first)."""
        if node.name in self._tasks:
            raise RuntimeError(f"node {node.name!r} already started")
        self._tasks[node.name] = asyncio.get_running_loop().create_task(
            self._supervise(node), name=f"node:{node.name}"
        )

    async def start_all(self) -> None:
        for node in self._nodes:
            if node.name not in self._tasks:
                await node.configure()
                self.start(node)

    async def _supervise(self, node: Node) -> None:
        st = self.status[node.name]
        policy = node.restart_policy
        backoff = policy.backoff_s
        while True:
            st.running = True
            try:
                await node.run()
                st.running = False
                self._log.info("node %s finished", node.name)
                return
            except asyncio.CancelledError:
                st.running = False
                raise
            except Exception as exc:  # a node failure must never take the daemon down
                st.running = False
                st.last_error = f"{type(exc).__name__}: {exc}"
                if st.restarts >= policy.max_restarts:
                    st.level = HealthLevel.FAILED
                    node.report(HealthLevel.FAILED, f"gave up: {st.last_error}", st.restarts)
                    self._log.error(
                        "node %s failed %d times, escalating: %s",
                        node.name,
                        st.restarts + 1,
                        st.last_error,
                        exc_info=exc,
                    )
                    if self._escalate is not None:
                        res = self._escalate(node, exc)
                        if res is not None:
                            await res
                    return
                st.restarts += 1
                st.level = HealthLevel.DEGRADED
                node.report(
                    HealthLevel.DEGRADED,
                    f"restart {st.restarts}/{policy.max_restarts} in {backoff:.2f} s after "
                    f"{st.last_error}",
                    st.restarts,
                )
                self._log.warning(
                    "node %s raised %s; restart %d/%d in %.2f s",
                    node.name,
                    st.last_error,
                    st.restarts,
                    policy.max_restarts,
                    backoff,
                )
                await asyncio.sleep(backoff)  # wall-clock back-off, also under the sim clock
                backoff = min(backoff * 2.0, policy.backoff_max_s)

    async def stop_all(self, timeout_s: float = 5.0) -> None:
        """Cancel every node task, wait for them, then call ``stop`` in reverse start order."""
        tasks = list(self._tasks.values())
        for t in tasks:
            t.cancel()
        if tasks:
            done, pending = await asyncio.wait(tasks, timeout=timeout_s)
            for t in pending:
                self._log.error("node task %s did not stop within %.1f s", t.get_name(), timeout_s)
        for node in reversed(self._nodes):
            try:
                await asyncio.wait_for(node.stop(), timeout_s)
            except Exception as exc:
                self._log.error("node %s stop() failed: %s", node.name, exc)
        self._tasks.clear()

    def summary(self) -> dict[str, Any]:
        return {
            n: {"level": s.level.name, "restarts": s.restarts, "running": s.running}
            for n, s in self.status.items()
        }

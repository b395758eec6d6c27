"""Where the planning pipeline runs: a worker thread or a separate planner process.

OMPL's ``solve()`` holds the GIL for as long as BIT* stays in C++ (batch creation, pruning,
rewiring: stretches of 25 ms to several hundred ms were measured between two Python callbacks),
so planning from a thread of the daemon's process lets the event loop stall even when the
search is cut into 10 ms slices. ``PlannerProcess`` therefore runs ``ompl_planner.plan`` in a
child process (spawned, so no inherited locks or threads): the distance field travels through
shared memory (copied in once per map version), requests and results through a pipe, and the
event loop waits on the pipe's file descriptor without blocking. A request that overruns its
budget by ``grace_s`` kills the child (a fresh one starts on the next request) and fails with
a ``timeout``. ``PlannerThread`` is the in-process alternative (same interface) for tools and
tests where loop latency does not matter.
"""

from __future__ import annotations

import asyncio
import math
import multiprocessing as mp
import multiprocessing.connection as mpc
import os
import time
import traceback
from dataclasses import dataclass, replace
from multiprocessing import shared_memory
from typing import Any

import numpy as np
import numpy.typing as npt

from usm_autonomy.mapping.distance_field import DistanceField
from usm_autonomy.mapping.occupancy import GridSpec
from usm_autonomy.planning.ompl_planner import (
    PlannerSettings,
    PlanningError,
    PlanningWorld,
    PlanResult,
    plan,
)
from usm_autonomy.planning.smoothing import CurvatureLimits
from usm_autonomy.planning.validity import BodyModel

__all__ = ["PlanJob", "PlannerThread", "PlannerProcess", "run_job"]


@dataclass(frozen=True)
class PlanJob:
    """Everything ``plan`` needs besides the distance field."""

    start_m: tuple[float, float, float]
    goal_m: tuple[float, float, float]
    settings: PlannerSettings
    limits: CurvatureLimits
    body: BodyModel
    n_observed: int
    start_yaw_rad: float = math.nan
    goal_yaw_rad: float = math.nan


def run_job(field: DistanceField, job: PlanJob) -> PlanResult:
    """The pure pipeline for one job (used by both executors)."""
    world = PlanningWorld(field, job.body, job.n_observed)
    return plan(
        world,
        job.start_m,
        job.goal_m,
        job.settings,
        job.limits,
        job.start_yaw_rad,
        job.goal_yaw_rad,
    )


class PlannerThread:
    """Runs jobs in a thread of this process (the GIL caveat of the module docstring)."""

    def __init__(self, workers: Any | None = None) -> None:
        self._workers = workers

    async def plan(self, field: DistanceField, job: PlanJob) -> PlanResult:
        snapshot = DistanceField(field.spec, field.d_max_m, field.unknown_is_occupied)
        snapshot.dist_m = field.dist_m.copy()  # the map may change while we plan
        if self._workers is not None:
            return await self._workers.run(run_job, snapshot, job)  # type: ignore[no-any-return]
        return await asyncio.get_running_loop().run_in_executor(None, run_job, snapshot, job)

    def close(self) -> None:
        """Nothing to release (the pool belongs to the daemon)."""


def _strip(result: PlanResult) -> PlanResult:
    return replace(result, spline=None)


def _child(conn: mpc.Connection, niceness: int) -> None:  # pragma: no cover - child process
    if niceness > 0:
        # the planner yields the CPU to the daemon's event loop on a loaded (2-core) computer
        os.nice(niceness)
    shm: shared_memory.SharedMemory | None = None
    field: DistanceField | None = None
    key: tuple[Any, ...] | None = None
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            break
        if msg[0] == "stop":
            break
        _, job_id, shm_name, spec_t, d_max, unknown, job = msg
        try:
            k = (shm_name, spec_t, d_max, unknown)
            if key != k:
                if shm is not None:
                    shm.close()
                shm = shared_memory.SharedMemory(name=shm_name)
                spec = GridSpec(*spec_t)
                field = DistanceField(spec, d_max, unknown)
                field.dist_m = np.ndarray(spec.shape, dtype=np.float32, buffer=shm.buf)
                key = k
            assert field is not None
            res = run_job(field, job)
            conn.send(("ok", job_id, _strip(res)))
        except PlanningError as exc:
            conn.send(("planning_error", job_id, exc.code, str(exc), exc.alternative_m))
        except Exception as exc:
            conn.send(("error", job_id, f"{type(exc).__name__}: {exc}", traceback.format_exc()))
    if shm is not None:
        shm.close()


class PlannerProcess:
    """A planner child process fed through shared memory (see the module docstring)."""

    def __init__(
        self, grace_s: float = 2.0, start_timeout_s: float = 30.0, niceness: int = 5
    ) -> None:
        self.grace_s = float(grace_s)
        self.niceness = int(niceness)
        self.start_timeout_s = float(start_timeout_s)
        self._ctx = mp.get_context("spawn")
        self._proc: Any = None
        self._conn: mpc.Connection | None = None
        self._shm: shared_memory.SharedMemory | None = None
        self._shm_shape: tuple[int, int, int] | None = None
        self._copied: tuple[int, int] | None = None  # (id(field), version) last copied
        self._job = 0
        self._lock = asyncio.Lock()
        self.restarts = 0

    def _ensure(self) -> None:
        if self._proc is not None and self._proc.is_alive():
            return
        if self._proc is not None:
            self.restarts += 1
        parent, child = self._ctx.Pipe()
        self._proc = self._ctx.Process(
            target=_child, args=(child, self.niceness), daemon=True, name="usm-planner"
        )
        self._proc.start()
        child.close()
        self._conn = parent
        self._copied = None

    def _share(self, field: DistanceField) -> str:
        shape = field.spec.shape
        if self._shm is None or self._shm_shape != shape:
            if self._shm is not None:
                self._shm.close()
                self._shm.unlink()
            nbytes = int(np.prod(shape)) * 4
            self._shm = shared_memory.SharedMemory(create=True, size=nbytes)
            self._shm_shape = shape
            self._copied = None
        key = (id(field), field.version)
        if self._copied != key:
            view: npt.NDArray[np.float32] = np.ndarray(shape, np.float32, buffer=self._shm.buf)
            view[...] = field.dist_m
            self._copied = key
        return self._shm.name

    async def _recv(self, timeout_s: float) -> Any:
        assert self._conn is not None
        conn = self._conn
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()

        def ready() -> None:
            if not fut.done():
                fut.set_result(None)

        fd = conn.fileno()
        loop.add_reader(fd, ready)
        try:
            await asyncio.wait_for(fut, timeout_s)
        finally:
            loop.remove_reader(fd)
        return conn.recv()

    def _kill(self) -> None:
        if self._proc is not None:
            self._proc.kill()
            self._proc.join(5.0)
        if self._conn is not None:
            self._conn.close()
        self._proc = None
        self._conn = None

    async def plan(self, field: DistanceField, job: PlanJob) -> PlanResult:
        """Plan in the child; raises ``PlanningError`` as ``plan`` does."""
        async with self._lock:
            fresh = self._proc is None or not self._proc.is_alive()
            self._ensure()
            assert self._conn is not None
            name = self._share(field)
            self._job += 1
            spec = field.spec
            spec_t = (spec.origin_m, spec.resolution_m, spec.shape)
            self._conn.send(
                ("plan", self._job, name, spec_t, field.d_max_m, field.unknown_is_occupied, job)
            )
            timeout = job.settings.time_budget_s + self.grace_s
            if fresh:
                timeout += self.start_timeout_s
            t0 = time.perf_counter()
            try:
                msg = await self._recv(timeout)
            except TimeoutError:
                self._kill()
                raise PlanningError(
                    "timeout",
                    f"planner process gave no answer within {time.perf_counter() - t0:.1f} s "
                    f"(budget {job.settings.time_budget_s:.2f} s); it was restarted",
                ) from None
        kind = msg[0]
        if kind == "ok":
            res: PlanResult = msg[2]  # spline None: rebuild with spline_through(knots_m)
            return res
        if kind == "planning_error":
            raise PlanningError(msg[2], msg[3], msg[4])
        raise RuntimeError(f"planner process failed: {msg[2]}\n{msg[3]}")

    def close(self) -> None:
        """Stop the child and release the shared memory."""
        if self._conn is not None and self._proc is not None and self._proc.is_alive():
            try:
                self._conn.send(("stop",))
            except OSError:
                pass
            self._proc.join(2.0)
        self._kill()
        if self._shm is not None:
            self._shm.close()
            self._shm.unlink()
            self._shm = None

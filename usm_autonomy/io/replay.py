"""Session replay: feed a recording onto a fresh bus on the replay clock, re-running nodes.

``replay(source, options)`` builds a bus and a ``ReplayClock`` starting at the first replayed
log time, starts the chosen node groups (names of the daemon's ``BUILTIN_FACTORIES`` and
``NODE_FACTORIES``, e.g. ``slam``, ``planning``) and a recorder writing a new recording, then
publishes every recorded message in log-time order: the clock is advanced to the message's
log time (waking nodes sleeping on the clock), the message is published once every
subscriber has taken the previous one on that topic (``wait_for_room``), and the loop runs
until the new one has been taken. Re-run nodes so see the inputs in recorded order without
queue drops, even when they work on a message in a worker thread. With ``lockstep`` (the
default) the next message also waits until the re-run nodes' worker jobs started by the previous
one have finished and their outputs are taken, so a node that processes a frame in a worker
sees exactly the messages recorded before the next one, whatever the machine's speed: replays
of deterministic nodes are deterministic (``--pipelined`` overlaps feeding and work instead).
With ``rate`` the feed is paced at that real-time factor; without it the replay runs as fast as
the nodes allow.

When nodes are re-run, only the recorded inputs (default ``sensors/*``) are fed, so their own
outputs are not duplicated by the recorded ones; ``topics`` overrides this.
"""

from __future__ import annotations

import asyncio
import logging
import queue
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import NS_PER_S, ReplayClock
from usm_autonomy.core.node import Node, NodeContext, Supervisor, WorkerPool
from usm_autonomy.io.recorder import RecorderNode, topic_selected
from usm_autonomy.io.settings import RecordingSection
from usm_autonomy.io.sources import ReplayItem, Source, SourceError

__all__ = [
    "ReplayOptions",
    "ReplaySummary",
    "ReplayError",
    "replay",
    "settle",
    "wait_for_room",
    "quiesce",
    "build_nodes",
    "default_factories",
    "TrackedWorkerPool",
    "drain_work",
]

log = logging.getLogger("usm_autonomy.io.replay")

#: Topics fed by default when nodes are re-run (their recorded outputs are not replayed).
DEFAULT_INPUT_TOPICS = ("sensors/*",)


class ReplayError(ValueError):
    """Bad replay options (unknown node, empty window, bad rate)."""


@dataclass
class ReplayOptions:
    rate: float | None = None  # real-time factor; None = as fast as possible
    t_from_s: float | None = None  # seconds after the first recorded message
    t_to_s: float | None = None
    topics: Sequence[str] | None = None  # fnmatch patterns; None = the default (see module doc)
    nodes: Sequence[str] = ()
    output_dir: Path | None = None  # None: no new recording
    progress: bool = False
    lockstep: bool = True  # wait for the nodes' worker jobs after every message
    workers: int | None = None  # worker threads; None = the config's daemon.workers (else 2)
    recording: RecordingSection = field(default_factory=lambda: RecordingSection(enabled=True))
    metadata: dict[str, str] = field(default_factory=dict)


@dataclass
class ReplaySummary:
    messages: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    sim_s: float = 0.0
    wall_s: float = 0.0
    files: list[Path] = field(default_factory=list)
    nodes: list[str] = field(default_factory=list)

    @property
    def speed(self) -> float:
        """Replayed vehicle time per wall time (1.0 = real time)."""
        return self.sim_s / self.wall_s if self.wall_s > 0 else float("inf")


async def settle(bus: Bus, max_yields: int = 200, stall_yields: int = 4) -> None:
    """Yield to the loop until no subscriber has unread messages, or the count stops falling."""
    last = -1
    stalled = 0
    for _ in range(max_yields):
        await asyncio.sleep(0)
        queued = sum(s.queued for s in bus.stats())
        if queued == 0:
            return
        if queued >= last >= 0:
            stalled += 1
            if stalled >= stall_yields:
                return
        else:
            stalled = 0
        last = queued


class TrackedWorkerPool(WorkerPool):
    """A worker pool that counts its running jobs (replay's lockstep waits for zero)."""

    def __init__(self, max_workers: int = 2) -> None:
        super().__init__(max_workers)
        self.in_flight = 0

    async def run(self, fn: Any, *args: Any, **kwargs: Any) -> Any:
        self.in_flight += 1
        try:
            return await super().run(fn, *args, **kwargs)
        finally:
            self.in_flight -= 1


async def drain_work(bus: Bus, workers: TrackedWorkerPool, max_s: float = 60.0) -> None:
    """Wait until no worker job runs and the bus has settled (outputs of the jobs taken)."""
    t_end = time.perf_counter() + max_s
    await settle(bus)
    while workers.in_flight and time.perf_counter() < t_end:
        await asyncio.sleep(0.0002)
        if not workers.in_flight:
            await settle(bus)


def _queued(bus: Bus, name: str) -> int:
    for st in bus.stats():
        if st.name == name:
            return st.queued
    return 0


async def wait_for_room(bus: Bus, name: str, floors: dict[str, int], stall_s: float = 1.0) -> None:
    """Wait until every subscriber of topic ``name`` has taken its previous message.

    Back-pressure for nodes that take a message and then work on it for a while (a SLAM frame
    in a worker thread): the next message waits instead of overflowing their queue, so replay
    as fast as possible loses nothing. A subscriber that never reads would stall this forever:
    after ``stall_s`` its backlog becomes the new floor for that topic.
    """
    floor = floors.get(name, 0)
    q = _queued(bus, name)
    if q <= floor:
        return
    t_end = time.perf_counter() + stall_s
    spins = 0
    while q > floor:
        if time.perf_counter() > t_end:
            floors[name] = q
            log.warning("replay: a subscriber of %s stopped reading; not waiting for it", name)
            return
        spins += 1
        await asyncio.sleep(0 if spins < 50 else 0.0005)  # spin briefly, then let workers run
        q = _queued(bus, name)


async def quiesce(bus: Bus, quiet_s: float = 0.3, max_s: float = 30.0) -> None:
    """After the last message: wait until no queue holds anything and nothing was published
    for ``quiet_s`` of wall time (nodes finishing work in threads), at most ``max_s``."""
    t_end = time.perf_counter() + max_s
    last = -1
    t_quiet = time.perf_counter()
    while time.perf_counter() < t_end:
        stats = bus.stats()
        published = sum(st.published for st in stats)
        if published != last or any(st.queued for st in stats):
            last = published
            t_quiet = time.perf_counter()
        elif time.perf_counter() - t_quiet >= quiet_s:
            return
        await asyncio.sleep(0.01)


def build_nodes(
    names: Sequence[str], cfg: Any, ctx: NodeContext, factories: Mapping[str, Any]
) -> list[Node]:
    """Nodes of the named factories; ReplayError naming the known ones for an unknown name."""
    unknown = [n for n in names if n not in factories]
    if unknown:
        known = ", ".join(sorted(factories)) or "none registered"
        raise ReplayError(f"unknown node group(s) {', '.join(unknown)}; known: {known}")
    cfg = as_replay_config(cfg)
    nodes: list[Node] = []
    for n in names:
        nodes.extend(factories[n](cfg, ctx))
    return nodes


def as_replay_config(cfg: Any) -> Any:
    """``cfg`` with ``daemon.source = "replay"``: factories then build their nodes for a replay
    (e.g. SLAM even when the recorded run used the simulator's oracle)."""
    import dataclasses

    d = getattr(cfg, "daemon", None)
    if d is None or not dataclasses.is_dataclass(cfg) or not hasattr(d, "daemon"):
        return cfg
    daemon = d.model_copy(update={"daemon": d.daemon.model_copy(update={"source": "replay"})})
    return dataclasses.replace(cfg, daemon=daemon)


def _lazy_factory(target: str) -> Any:
    def factory(cfg: Any, ctx: NodeContext) -> list[Node]:
        import importlib

        mod, _, fn = target.partition(":")
        made: list[Node] = getattr(importlib.import_module(mod), fn)(cfg, ctx)
        return made

    return factory


def default_factories() -> dict[str, Any]:
    """The daemon's node groups: its built-in subsystems (imported on use) and registered ones."""
    from usm_autonomy.mission import daemon

    out: dict[str, Any] = {
        name: _lazy_factory(target)
        for name, target, _sources in getattr(daemon, "BUILTIN_FACTORIES", ())
    }
    out.update(daemon.NODE_FACTORIES)
    return out


def _config_workers(cfg: Any) -> int:
    """The daemon's worker count of a config (2 without one): re-run nodes get the threads
    they had in the run (native libraries may keep per-thread state)."""
    n = getattr(getattr(getattr(cfg, "daemon", None), "daemon", None), "workers", 2)
    return n if isinstance(n, int) and n >= 1 else 2


_END = object()


def _prefetch(it: Iterator[ReplayItem], q: queue.Queue[Any], stop: threading.Event) -> None:
    """Read the source on a thread (file I/O, decompression, image decoding) in batches."""
    batch: list[ReplayItem] = []
    try:
        for item in it:
            batch.append(item)
            if len(batch) >= 32:
                while not stop.is_set():
                    try:
                        q.put(batch, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
                batch = []
        if batch:
            q.put(batch)
        q.put(_END)
    except Exception as exc:  # forwarded to the loop and raised there
        q.put(exc)


async def _batches(q: queue.Queue[Any]) -> Any:
    try:
        return q.get_nowait()
    except queue.Empty:
        return await asyncio.to_thread(q.get)


async def replay(
    source: Source,
    opts: ReplayOptions,
    *,
    cfg: Any = None,
    factories: Mapping[str, Any] | None = None,
) -> ReplaySummary:
    """Run one replay (see the module docstring); returns counts, duration and files."""
    if opts.rate is not None and not opts.rate > 0:
        raise ReplayError(f"--rate must be > 0, got {opts.rate}")
    if opts.workers is not None and opts.workers < 1:
        raise ReplayError(f"workers must be >= 1, got {opts.workers}")
    t_start = source.start_ns
    t0 = t_start + round((opts.t_from_s or 0.0) * NS_PER_S)
    t1 = source.end_ns if opts.t_to_s is None else t_start + round(opts.t_to_s * NS_PER_S)
    if t1 < t0:
        raise ReplayError(
            f"empty time window: --from {opts.t_from_s} s is after --to {opts.t_to_s} s"
        )
    patterns: Sequence[str] = (
        opts.topics if opts.topics is not None else (DEFAULT_INPUT_TOPICS if opts.nodes else ("*",))
    )
    if factories is None:
        factories = default_factories()
    if opts.nodes and cfg is None:
        from usm_autonomy.config.loader import load_config

        cfg = load_config()

    bus = Bus()
    clock = ReplayClock(t0)
    workers = TrackedWorkerPool(opts.workers or _config_workers(cfg))
    ctx = NodeContext(bus, clock, workers, logging.getLogger("usm_autonomy"))
    sup = Supervisor(ctx)
    summary = ReplaySummary()
    rec: RecorderNode | None = None
    stop = threading.Event()
    q: queue.Queue[Any] = queue.Queue(maxsize=8)
    reader = threading.Thread(
        target=_prefetch,
        args=(source.items(t0, t1), q, stop),
        name="usm-replay-read",
        daemon=True,
    )
    progress = None
    try:
        if opts.output_dir is not None:
            meta = {
                "replay_of": source.description,
                "replayed_nodes": ",".join(opts.nodes),
                **opts.metadata,
            }
            rec = RecorderNode(
                ctx, opts.recording, directory=opts.output_dir, prefix="replay", metadata=meta
            )
            sup.add(rec)
        nodes = build_nodes(opts.nodes, cfg, ctx, factories)
        for n in nodes:
            sup.add(n)
        summary.nodes = [n.name for n in nodes]
        for n in ([rec] if rec is not None else []) + nodes:
            await n.configure()
            sup.start(n)
        await settle(bus)
        if opts.progress:
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            progress = Progress(
                TextColumn("replay"),
                BarColumn(),
                TextColumn("{task.completed:.1f}/{task.total:.1f} s"),
                TextColumn("{task.fields[rate]}"),
                TimeRemainingColumn(),
                transient=True,
            )
            progress.start()
            task = progress.add_task("replay", total=max((t1 - t0) / NS_PER_S, 1e-9), rate="")
        reader.start()
        wall0 = time.perf_counter()
        last_ui = wall0
        floors: dict[str, int] = {}
        while True:
            batch = await _batches(q)
            if batch is _END:
                break
            if isinstance(batch, Exception):
                if isinstance(batch, SourceError):
                    raise batch
                raise SourceError(f"reading the recording failed: {type(batch).__name__}: {batch}")
            for item in batch:
                if not topic_selected(item.topic.name, patterns):
                    continue
                t = max(item.log_time_ns, clock.now_ns())
                if opts.rate is not None:
                    delay = wall0 + (t - t0) / (opts.rate * NS_PER_S) - time.perf_counter()
                    if delay > 0:
                        await asyncio.sleep(delay)
                await wait_for_room(bus, item.topic.name, floors)
                if clock.advance_to(t):
                    await settle(bus)
                bus.publish(item.topic, item.msg)
                summary.messages += 1
                summary.per_topic[item.topic.name] = summary.per_topic.get(item.topic.name, 0) + 1
                if opts.lockstep and nodes:
                    await drain_work(bus, workers)
                else:
                    await settle(bus)
            if progress is not None and time.perf_counter() - last_ui > 0.1:
                last_ui = time.perf_counter()
                done_s = (clock.now_ns() - t0) / NS_PER_S
                spd = done_s / max(last_ui - wall0, 1e-9)
                progress.update(task, completed=done_s, rate=f"x{spd:.1f}")
        await settle(bus)
        if nodes:
            await quiesce(bus)
        summary.wall_s = time.perf_counter() - wall0
        summary.sim_s = (clock.now_ns() - t0) / NS_PER_S
    finally:
        stop.set()
        if progress is not None:
            progress.stop()
        await sup.stop_all()
        bus.close()
        workers.shutdown()
    if rec is not None:
        summary.files = list(rec.writer.stats.files)
        if rec.writer.failed:
            raise SourceError(f"the replay recording failed: {rec.writer.error}")
    return summary

"""MCAP recorder: a bus subscriber like any other node, with the file work on its own thread.

The node subscribes to every bus topic matching ``recording.topics`` (topics that appear later
are picked up within a second) and hands each message, stamped with the vehicle clock at
receipt (the MCAP log time), to a ``RecordingWriter`` thread. The thread encodes messages with
the recording layout (``channels.py``), closes a zstd chunk every ``chunk_s`` seconds or
``chunk_max_mb`` (written and flushed at once, so a crash loses at most the open chunk),
fsyncs on every mission-state change, rotates files by size and age and checks free space.

Failure policy ("keep flying"): a write error (``ENOSPC``, ``EFBIG``, ``EIO``), free space
below ``min_free_mb`` or an unwritable directory stop the recording, the node reports FAILED
health naming the cause and ends normally; the daemon keeps running. A writer that falls behind
drops messages beyond ``queue_max_mb`` and reports DEGRADED.
"""

from __future__ import annotations

import asyncio
import dataclasses
import datetime as _dt
import fnmatch
import logging
import os
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from usm_autonomy import __version__
from usm_autonomy.core.bus import Subscription, Topic
from usm_autonomy.core.messages import HealthLevel
from usm_autonomy.core.node import Node, NodeContext
from usm_autonomy.core.topics import ALL_TOPICS, MISSION_STATE
from usm_autonomy.io.channels import (
    FORMAT_VERSION,
    METADATA_NAME,
    LayoutError,
    RecordingLayout,
)
from usm_autonomy.io.mcapwriter import McapChunkWriter
from usm_autonomy.io.settings import RecordingSection

__all__ = ["RecordingWriter", "RecorderNode", "WriterStats", "topic_selected"]

log = logging.getLogger("usm_autonomy.io.recorder")

_MB = 1_000_000
#: The writer thread polls its queue this often, and is woken early only by this much data or
#: by a sync/stop request: a few wake-ups per second instead of one per message.
_POLL_S = 0.05
_WAKE_BYTES = 4 * _MB


def topic_selected(name: str, patterns: Sequence[str], exclude: Sequence[str] = ()) -> bool:
    """True when the topic name matches one of the patterns and none of ``exclude`` (fnmatch)."""
    if any(fnmatch.fnmatchcase(name, p) for p in exclude):
        return False
    return any(fnmatch.fnmatchcase(name, p) for p in patterns)


def _approx_size(msg: Any) -> int:
    n = 200
    if dataclasses.is_dataclass(msg):
        for f in dataclasses.fields(msg):
            v = getattr(msg, f.name)
            if isinstance(v, np.ndarray):
                n += v.nbytes
    return n


@dataclass
class WriterStats:
    messages: int = 0
    dropped: int = 0
    encode_errors: int = 0
    chunks: int = 0
    raw_chunks: int = 0
    fsyncs: int = 0
    bytes: int = 0
    files: list[Path] = field(default_factory=list)


_SYNC = object()
_STOP = object()


class RecordingWriter:
    """The recorder's file side: a thread that owns the layout, the MCAP writer and the file.

    ``submit`` and ``request_sync`` are thread-safe and never block. ``opener`` opens a new
    segment for binary writing (default: exclusive create); tests use it to inject faults at the
    file boundary.
    """

    def __init__(
        self,
        settings: RecordingSection,
        directory: Path,
        *,
        prefix: str = "usm",
        metadata: dict[str, str] | None = None,
        attachments: Sequence[tuple[str, str, bytes]] = (),
        opener: Callable[[Path], Any] | None = None,
        views: bool = True,
    ) -> None:
        self.s = settings
        self.directory = Path(directory)
        self.prefix = re.sub(r"[^A-Za-z0-9_.-]", "_", prefix) or "usm"  # a file name, no path
        self.metadata = dict(metadata or {})
        self.attachments = list(attachments)
        self._opener = opener or (lambda p: open(p, "xb"))
        self.layout = RecordingLayout(views=views)
        self.stats = WriterStats()
        self.error = ""
        self._q: deque[Any] = deque()
        self._q_bytes = 0
        self._control = False  # a sync or stop request is queued
        self._cv = threading.Condition()
        self._thread: threading.Thread | None = None
        self._failed = threading.Event()
        self._stopped = False
        self._f: Any = None
        self._w: McapChunkWriter | None = None
        self._segment = 0
        self._file_t0 = 0.0
        self._chunk_t0 = 0.0
        self._stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
        self._last_log_ns = 0

    # -- public, any thread ----------------------------------------------------------------
    @property
    def failed(self) -> bool:
        return self._failed.is_set()

    @property
    def current_file(self) -> Path | None:
        return self.stats.files[-1] if self.stats.files and self._w is not None else None

    def start(self) -> None:
        """Open the first segment (in the thread) and start writing."""
        self._thread = threading.Thread(target=self._main, name="usm-recorder", daemon=True)
        self._thread.start()

    def submit(self, topic: Topic[Any], msg: Any, log_time_ns: int) -> bool:
        """Queue one message; False when it was dropped (writer failed, stopped or behind)."""
        if self._failed.is_set() or self._stopped:
            return False
        size = _approx_size(msg)
        with self._cv:
            if self._q_bytes + size > self.s.queue_max_mb * _MB:
                self.stats.dropped += 1
                return False
            self._q.append((topic, msg, log_time_ns, size))
            self._q_bytes += size
            if self._q_bytes >= _WAKE_BYTES:  # else the writer picks it up at its next poll
                self._cv.notify()
        return True

    def request_sync(self) -> None:
        """Close the open chunk, flush and fsync (on mission-state changes)."""
        with self._cv:
            self._q.append(_SYNC)
            self._control = True
            self._cv.notify()

    def close(self, timeout_s: float = 30.0) -> None:
        """Write everything queued, finish the file and stop the thread (blocking)."""
        with self._cv:
            self._stopped = True
            self._q.append(_STOP)
            self._control = True
            self._cv.notify()
        if self._thread is not None:
            self._thread.join(timeout_s)

    # -- the thread ------------------------------------------------------------------------
    def _fail(self, why: str) -> None:
        self.error = why
        self._failed.set()
        log.error("recording stopped: %s", why)
        f, self._f, self._w = self._f, None, None
        if f is not None:
            try:
                f.close()
            except OSError:
                pass  # the data already on disk stays readable with `recording repair`
        with self._cv:
            self._q.clear()
            self._q_bytes = 0

    def _open_segment(self) -> None:
        self.directory.mkdir(parents=True, exist_ok=True)
        self._segment += 1
        path = self.directory / f"{self.prefix}_{self._stamp}_{self._segment:03d}.mcap"
        self._f = self._opener(path)
        self.stats.files.append(path)
        s = self.s
        self._w = McapChunkWriter(
            self._f,
            library=f"usm-autonomy {__version__}",
            compression=s.compression,
            compression_level=s.compression_level,
            min_compression_ratio=s.min_compression_ratio,
        )
        meta = {
            "format_version": str(FORMAT_VERSION),
            "segment": str(self._segment),
            "writer": f"usm-autonomy {__version__}",
            **self.metadata,
        }
        self._w.add_metadata(METADATA_NAME, meta)
        for name, media, data in self.attachments:
            self._w.add_attachment(name, media, data, self._last_log_ns)
        self.layout.reset()
        self._f.flush()
        self._file_t0 = time.monotonic()
        log.info("recording to %s", path)

    def _finish_segment(self, fsync: bool = True) -> None:
        w, f = self._w, self._f
        if w is None or f is None:
            return
        w.finish()
        self.stats.bytes += w.bytes_written
        f.flush()
        if fsync:
            os.fsync(f.fileno())
            self.stats.fsyncs += 1
        f.close()
        self._w = self._f = None

    def _close_chunk(self) -> None:
        assert self._w is not None and self._f is not None
        if self._w.chunk_messages:
            self._w.close_chunk()
            self.stats.chunks += 1
            self.stats.raw_chunks = self._w.raw_chunks
            self._f.flush()
        self._chunk_t0 = time.monotonic()

    def _free_ok(self) -> bool:
        if self.s.min_free_mb <= 0:
            return True
        st = os.statvfs(self.directory)
        free = st.f_bavail * st.f_frsize
        if free < self.s.min_free_mb * _MB:
            self._fail(
                f"free space on {self.directory} is {free / _MB:.1f} MB, below "
                f"min_free_mb = {self.s.min_free_mb:g} MB"
            )
            return False
        return True

    def _add(self, topic: Topic[Any], msg: Any, log_time_ns: int) -> None:
        assert self._w is not None
        try:
            records = self.layout.encode(topic, msg)
        except LayoutError as exc:
            self.stats.encode_errors += 1
            if self.stats.encode_errors <= 10:
                log.warning("not recorded: %s", exc)
            return
        w = self._w
        if w.chunk_messages == 0:
            self._chunk_t0 = time.monotonic()
        for r in records:
            w.add_message(
                w.channel_id(r.channel), log_time_ns, r.publish_time_ns, r.data, r.sequence
            )
        self._last_log_ns = log_time_ns
        self.stats.messages += 1

    def _main(self) -> None:
        try:
            self._open_segment()
            if not self._free_ok():
                return
        except OSError as exc:
            self._fail(f"cannot open a recording in {self.directory}: {exc}")
            return
        s = self.s
        try:
            while True:
                with self._cv:
                    timeout = min(s.chunk_s, _POLL_S)
                    if self._w is not None and self._w.chunk_messages:
                        due = self._chunk_t0 + s.chunk_s - time.monotonic()
                        timeout = max(0.0, min(timeout, due))
                    if self._q_bytes < _WAKE_BYTES and not self._control:
                        self._cv.wait(timeout)
                    self._control = False
                    items = list(self._q)
                    self._q.clear()
                    self._q_bytes = 0
                stop = False
                for it in items:
                    if it is _STOP:
                        stop = True
                        break
                    if it is _SYNC:
                        self._close_chunk()
                        assert self._f is not None
                        os.fsync(self._f.fileno())
                        self.stats.fsyncs += 1
                        continue
                    topic, msg, t_ns, _ = it
                    self._add(topic, msg, t_ns)
                    w = self._w
                    assert w is not None
                    if w.chunk_bytes >= s.chunk_max_mb * _MB:
                        self._close_chunk()
                if stop:
                    self._finish_segment()
                    return
                w = self._w
                assert w is not None
                now = time.monotonic()
                if w.chunk_messages and now - self._chunk_t0 >= s.chunk_s:
                    self._close_chunk()
                    if not self._free_ok():
                        return
                if (
                    w.bytes_written + w.chunk_bytes >= s.rotate_mb * _MB
                    or now - self._file_t0 >= s.rotate_s
                ):
                    self._finish_segment()
                    self._open_segment()
        except OSError as exc:
            path = self.stats.files[-1] if self.stats.files else self.directory
            self._fail(f"write to {path} failed: {exc}")


class RecorderNode(Node):
    """Records the selected bus topics; see the module docstring."""

    name = "recorder"
    boot_step = "hardware"  # up before the drivers so boot is recorded too

    def __init__(
        self,
        ctx: NodeContext,
        settings: RecordingSection,
        *,
        directory: Path | None = None,
        prefix: str = "usm",
        metadata: dict[str, str] | None = None,
        attachments: Sequence[tuple[str, str, bytes]] = (),
        opener: Callable[[Path], Any] | None = None,
        rescan_s: float = 1.0,
        name: str | None = None,
    ) -> None:
        super().__init__(ctx, name)
        self.settings = settings
        meta = {"clock": ctx.clock.kind, **(metadata or {})}
        self.writer = RecordingWriter(
            settings,
            Path(directory) if directory is not None else Path(settings.directory),
            prefix=prefix,
            metadata=meta,
            attachments=attachments,
            opener=opener,
        )
        self.rescan_s = rescan_s
        self._subs: dict[str, Subscription[Any]] = {}
        self._tasks: list[asyncio.Task[None]] = []
        self._reported_drops = 0

    async def configure(self) -> None:
        self.writer.start()
        self._subscribe_new()

    def _subscribe_new(self) -> list[Topic[Any]]:
        new: list[Topic[Any]] = []
        bus = self.ctx.bus
        seen = {t.name for t in ALL_TOPICS}
        candidates = list(ALL_TOPICS) + [t for t in bus.topics() if t.name not in seen]
        for t in candidates:
            s = self.settings
            if t.name in self._subs or not topic_selected(t.name, s.topics, s.exclude):
                continue
            self._subs[t.name] = bus.subscribe(t)
            new.append(t)
        return new

    async def _pump(self, topic: Topic[Any], sub: Subscription[Any]) -> None:
        w = self.writer
        clock = self.ctx.clock
        sync = self.settings.fsync_on_state_change and topic is MISSION_STATE
        async for msg in sub:
            w.submit(topic, msg, clock.now_ns())
            if sync:
                w.request_sync()
            if sub.pending:
                await asyncio.sleep(0)  # let other topics' messages interleave in bus order

    def _start_pumps(self, topics: Sequence[Topic[Any]]) -> None:
        loop = asyncio.get_running_loop()
        for t in topics:
            self._tasks.append(
                loop.create_task(self._pump(t, self._subs[t.name]), name=f"rec:{t.name}")
            )

    async def run(self) -> None:
        self._start_pumps([self._subs[n].topic for n in self._subs])
        if not self.writer.failed:
            self.report(HealthLevel.OK, f"recording {len(self._subs)} topics")
        try:
            while not self.writer.failed:
                await asyncio.sleep(self.rescan_s)
                self._start_pumps(self._subscribe_new())
                drops = self.writer.stats.dropped
                if drops > self._reported_drops:
                    self._reported_drops = drops
                    self.report(HealthLevel.DEGRADED, f"recorder behind: {drops} messages dropped")
            self.report(HealthLevel.FAILED, f"recording stopped: {self.writer.error}")
        finally:
            for t in self._tasks:
                t.cancel()
            await asyncio.gather(*self._tasks, return_exceptions=True)
            self._tasks.clear()
            for sub in self._subs.values():
                sub.close()

    async def stop(self) -> None:
        for t in self._tasks:
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        # Messages received but not yet pumped are still worth writing.
        for sub in self._subs.values():
            for msg in sub.drain():
                self.writer.submit(sub.topic, msg, self.ctx.clock.now_ns())
        await asyncio.to_thread(self.writer.close)
        st = self.writer.stats
        self.log.info(
            "recorded %d messages in %d chunks to %s (%d dropped, %d encode errors)",
            st.messages,
            st.chunks,
            ", ".join(str(p) for p in st.files) or "nothing",
            st.dropped,
            st.encode_errors,
        )

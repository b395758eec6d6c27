"""The stereo camera node: two camera sources in, ``StereoFrame`` on ``sensors/stereo`` out.

Per camera: a reader task takes frames from its ``CameraSource``, gives each a trigger
sequence number (``frame_sequence``), feeds the camera-offset routine of section 5.1.1
(``syncboard.camera_offset.CameraOffsetCalibrator``: trigger reports and frames matched by
arrival within 1 s, median of 10) and offers it to the ``StereoPairer``. A watchdog tick
declares a camera lost when it has been silent for ``loss_timeout_s`` (100 ms): health DEGRADED,
``Event(source="drivers", name="camera_lost")`` on ``mission/events``. If frames resume on the
same session within ``resume_wait_s`` (a stall) the loss simply ends; otherwise, or at once
when the control channel fails, the camera is restarted with exponential back-off.
``camera_restored`` and health OK follow when it is back.
All camera I/O is asynchronous or in the camera's receiver thread, so the loop never blocks.

Trigger times: with hardware triggering (Line0) the node follows the sync board's reports on
``drivers/camera_trigger``; with software triggering it records its own; ``record_trigger``
takes them from anywhere else. Frame time ``t_ns``: the trigger time when it is known, else
the camera timestamp put on the vehicle clock with the estimated camera offset, else the
arrival time.
"""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the schema imports this package's config: no runtime import back
    from usm_autonomy.config.loader import Config
    from usm_autonomy.config.schema import CameraSection
from usm_autonomy.core.messages import Event, HealthLevel, StereoFrame
from usm_autonomy.core.node import Node, NodeContext, RestartPolicy
from usm_autonomy.core.topics import EVENTS, STEREO
from usm_autonomy.drivers.gige.camera import (
    CameraConfigError,
    CameraFrame,
    CameraLost,
    CameraSettings,
    CameraSource,
    GigECamera,
)
from usm_autonomy.drivers.gige.config import GigESection
from usm_autonomy.drivers.gige.frame_sequence import SequenceAssigner, TriggerGrid, TriggerLog
from usm_autonomy.drivers.gige.gvcp_codec import GigEError
from usm_autonomy.drivers.gige.link_watch import Backoff, LinkState, LinkWatch
from usm_autonomy.drivers.gige.stereo_pairing import PairResult, Side, StereoPairer
from usm_autonomy.drivers.syncboard.camera_offset import (
    CameraOffsetCalibrator,
    CameraOffsetEstimate,
)
from usm_autonomy.drivers.syncboard.topics import CAMERA_TRIGGER

__all__ = ["StereoCameraStats", "StereoCameraNode", "make_stereo_camera_node"]

_SIDES: tuple[Side, Side] = ("left", "right")
_NS = 1_000_000_000
_Item = tuple[int, CameraFrame]  # (frame time on the vehicle clock, frame)
#: events fed to one camera-offset calibrator before it starts afresh: during normal
#: operation every trigger is ambiguous (many within the window), so the routine can only
#: succeed during the sparse start-up triggering, and this bounds its cost meanwhile
_OFFSET_EVENTS_PER_TRY = 64


@dataclass(slots=True)
class StereoCameraStats:
    frames: dict[str, int] = field(default_factory=lambda: {"left": 0, "right": 0})
    published: int = 0
    right_only_dropped: int = 0  # a right frame without left image cannot be published
    incomplete_dropped: int = 0
    dropped_frames: int = 0  # block-id gaps, both cameras
    unsequenced: int = 0  # frames no trigger could be matched to
    losses: int = 0
    resumes: int = 0  # losses that ended without a reconnect (frames came back)
    reconnects: int = 0
    failed_starts: int = 0
    trigger_errors: int = 0
    triggers: int = 0
    latency_ns: deque[int] = field(default_factory=lambda: deque(maxlen=4096))


class StereoCameraNode(Node):
    """Publishes hardware- (or software-) triggered stereo pairs; see the module docstring."""

    name = "stereo_camera"
    boot_step = "sensors"
    restart_policy = RestartPolicy(max_restarts=5, backoff_s=0.5, backoff_max_s=5.0)

    def __init__(
        self,
        ctx: NodeContext,
        left: CameraSource,
        right: CameraSource,
        config: GigESection | None = None,
        *,
        name: str | None = None,
    ) -> None:
        super().__init__(ctx, name)
        cfg = config or GigESection()
        if cfg.reconnect_backoff_max_s < cfg.reconnect_backoff_s:
            raise ValueError(
                f"reconnect_backoff_max_s ({cfg.reconnect_backoff_max_s}) is below "
                f"reconnect_backoff_s ({cfg.reconnect_backoff_s})"
            )
        self.cfg = cfg
        self.cameras: dict[Side, CameraSource] = {"left": left, "right": right}
        self.stats = StereoCameraStats()
        loss_ns = int(cfg.loss_timeout_s * _NS)
        first_ns = max(loss_ns, int(cfg.first_frame_timeout_s * _NS))
        latency_ns = int(cfg.max_latency_s * _NS)
        self.watch = {s: LinkWatch(loss_ns, first_ns) for s in _SIDES}
        self._backoff = {
            s: Backoff(cfg.reconnect_backoff_s, cfg.reconnect_backoff_max_s) for s in _SIDES
        }
        self._sequencers = {s: SequenceAssigner(latency_ns) for s in _SIDES}
        self._offset_window_ns = int(cfg.offset_window_s * _NS)
        self._calibrators = {s: self._new_calibrator() for s in _SIDES}
        self._offset_events = {s: 0 for s in _SIDES}
        #: camera clock -> vehicle clock, per camera, once the 5.1.1 routine has succeeded
        self.offsets: dict[Side, CameraOffsetEstimate | None] = {s: None for s in _SIDES}
        self.trigger_log = TriggerLog()
        self._grid = TriggerGrid(int(round(_NS / cfg.trigger_rate_hz)), latency_ns // 2)
        pair_wait_s = cfg.pair_wait_s
        if cfg.trigger_source == "Off":  # unsynchronised cameras: a partner is up to 1 period off
            pair_wait_s = max(pair_wait_s, 1.0 / cfg.trigger_rate_hz)
        self.pairer: StereoPairer[_Item] = StereoPairer(int(pair_wait_s * _NS))
        self._tasks: dict[Side, asyncio.Task[None]] = {}
        self._first_pair = asyncio.Event()
        self._failure: BaseException | None = None
        self._failed = asyncio.Event()

    # -- life cycle ------------------------------------------------------------------------
    async def configure(self) -> None:
        """Start both cameras; a camera that cannot be reached is retried in ``run``."""
        results = await asyncio.gather(
            *(self._start_camera(s) for s in _SIDES), return_exceptions=True
        )
        for side, res in zip(_SIDES, results, strict=True):
            if isinstance(res, CameraConfigError):
                raise res
            if isinstance(res, BaseException):
                self.log.warning("%s camera did not start: %s", side, res)
                self.watch[side].lost()
        self._report_health("configured")

    async def wait_ready(self) -> None:
        await self._first_pair.wait()

    async def run(self) -> None:
        self._failure = None  # a restart by the supervisor starts clean
        self._failed.clear()
        for side in _SIDES:
            self._spawn(side, recover=self.watch[side].state in (LinkState.LOST, LinkState.DOWN))
        loop = asyncio.get_running_loop()
        helpers: list[asyncio.Task[object]] = [
            loop.create_task(self._watchdog(), name="gige-watchdog"),
            loop.create_task(self._failed.wait(), name="gige-failed"),
        ]
        if self.cfg.trigger_source == "Software":
            helpers.append(loop.create_task(self._software_trigger(), name="gige-trigger"))
        elif self.cfg.trigger_source == "Line0":
            helpers.append(loop.create_task(self._board_triggers(), name="gige-board-triggers"))
        try:
            await asyncio.wait(helpers, return_when=asyncio.FIRST_COMPLETED)
            for t in helpers:
                exc = t.exception() if t.done() and not t.cancelled() else None
                if exc is not None:
                    raise exc
            if self._failure is not None:
                raise self._failure
        finally:
            for t in [*helpers, *self._tasks.values()]:
                t.cancel()
            await asyncio.gather(*helpers, *self._tasks.values(), return_exceptions=True)
            self._tasks.clear()

    async def stop(self) -> None:
        await asyncio.gather(*(self._stop_camera(s) for s in _SIDES))

    # -- external trigger records (sync board) -----------------------------------------------
    def record_trigger(
        self,
        seq: int,
        t_trigger_ns: int,
        t_arrival_ns: int | None = None,
        *,
        calibrate: bool = True,
    ) -> None:
        """A camera trigger (sequence number, vehicle time); ``calibrate``: also feed it to the
        camera-offset routine (the sync board's start-up triggers of section 5.1.1)."""
        self.trigger_log.record(seq, t_trigger_ns)
        if calibrate:
            arrival = t_trigger_ns if t_arrival_ns is None else t_arrival_ns
            for side in _SIDES:
                self._feed_offset(side, lambda c: c.add_trigger(t_trigger_ns, arrival))

    async def _board_triggers(self) -> object:
        """Hardware triggering: follow the sync board's trigger reports on the bus."""
        async for msg in self.ctx.bus.subscribe(CAMERA_TRIGGER):
            self.record_trigger(
                msg.seq,
                msg.t_ns,
                msg.t_arrival_ns or msg.t_ns,
                calibrate=msg.synced and msg.source == "offset_calibration",
            )
        return None

    # -- camera management -------------------------------------------------------------------
    async def _start_camera(self, side: Side) -> None:
        await asyncio.wait_for(self.cameras[side].start(), self.cfg.start_timeout_s)
        self._sequencers[side].reset()
        self._calibrators[side] = self._new_calibrator()  # a restarted camera clock
        self._offset_events[side] = 0
        self.offsets[side] = None
        self.watch[side].started(self.ctx.clock.now_ns())

    async def _stop_camera(self, side: Side) -> None:
        try:
            await asyncio.wait_for(self.cameras[side].stop(), self.cfg.start_timeout_s)
        except (GigEError, OSError, TimeoutError) as exc:
            self.log.warning("%s camera did not stop cleanly: %s", side, exc)
        self.watch[side].stopped()

    def _new_calibrator(self) -> CameraOffsetCalibrator:
        return CameraOffsetCalibrator(
            window_ns=self._offset_window_ns, n_matches=self.cfg.offset_matches
        )

    def _feed_offset(
        self, side: Side, add: Callable[[CameraOffsetCalibrator], CameraOffsetEstimate | None]
    ) -> None:
        if self.offsets[side] is not None:
            return
        self.offsets[side] = add(self._calibrators[side])
        self._offset_events[side] += 1
        if self.offsets[side] is None and self._offset_events[side] >= _OFFSET_EVENTS_PER_TRY:
            self._calibrators[side] = self._new_calibrator()
            self._offset_events[side] = 0

    def _spawn(self, side: Side, *, recover: bool) -> None:
        old = self._tasks.get(side)
        if old is not None:
            old.cancel()
        task = asyncio.get_running_loop().create_task(
            self._side_main(side, recover), name=f"gige-{side}"
        )
        task.add_done_callback(self._side_done)
        self._tasks[side] = task

    def _side_done(self, task: asyncio.Task[None]) -> None:
        if not task.cancelled() and task.exception() is not None and self._failure is None:
            self._failure = task.exception()
            self._failed.set()

    async def _side_main(self, side: Side, recover: bool) -> None:
        cam = self.cameras[side]
        if recover:
            frame = await self._await_resume(side)
            if frame is None:
                await self._reconnect(side)
            else:
                self._on_frame(side, frame)
        while True:
            try:
                frame = await cam.next_frame()
            except CameraLost as exc:
                if self.watch[side].state is not LinkState.LOST:
                    self._declare_lost(side, str(exc))
                await self._reconnect(side)
                continue
            self._on_frame(side, frame)

    async def _await_resume(self, side: Side) -> CameraFrame | None:
        """The first frame if the silent camera's session delivers again within
        ``resume_wait_s`` (then the loss is over without a reconnect), else None."""
        t_lost = self.ctx.clock.now_ns()
        try:
            frame = await asyncio.wait_for(
                self.cameras[side].next_frame(), self.cfg.resume_wait_s or 1e-9
            )
        except (TimeoutError, CameraLost):
            return None
        now = self.ctx.clock.now_ns()
        self.watch[side].resumed(now)
        self.stats.resumes += 1
        self.ctx.bus.publish(
            EVENTS,
            Event(
                now,
                "drivers",
                "camera_restored",
                f"{side} camera: frames resumed after {(now - t_lost) / _NS:.3f} s",
            ),
        )
        self._report_health(f"{side} camera resumed")
        return frame

    async def _reconnect(self, side: Side) -> None:
        await self._stop_camera(side)
        self.watch[side].lost()
        backoff = self._backoff[side]
        while True:
            await asyncio.sleep(backoff.next())
            try:
                await self._start_camera(side)
            except CameraConfigError as exc:
                self.stats.failed_starts += 1
                self.log.error("%s camera refuses its configuration: %s", side, exc)
                continue
            except (GigEError, OSError, TimeoutError) as exc:
                self.stats.failed_starts += 1
                self.log.debug("%s camera reconnect %d failed: %s", side, backoff.attempts, exc)
                continue
            break
        self.stats.reconnects += 1
        self.ctx.bus.publish(
            EVENTS,
            Event(
                self.ctx.clock.now_ns(),
                "drivers",
                "camera_restored",
                f"{side} camera back after {backoff.attempts} tries",
            ),
        )
        backoff.reset()
        self._report_health(f"{side} camera reconnected")

    def _declare_lost(self, side: Side, reason: str) -> None:
        self.watch[side].lost()
        self.stats.losses += 1
        msg = f"{side} camera lost: {reason}"
        self.log.warning(msg)
        self.ctx.bus.publish(EVENTS, Event(self.ctx.clock.now_ns(), "drivers", "camera_lost", msg))
        self._report_health(msg)

    def _report_health(self, message: str) -> None:
        down = [s for s in _SIDES if self.watch[s].state in (LinkState.LOST, LinkState.DOWN)]
        if down:
            self.report(HealthLevel.DEGRADED, f"{message}; down: {', '.join(down)}")
        else:
            self.report(HealthLevel.OK, message)

    async def _watchdog(self) -> object:
        """Check the links at every tick, and exactly when a loss deadline falls due."""
        period_ns = int(self.cfg.check_period_s * _NS)
        while True:
            wait_ns = period_ns
            now = self.ctx.clock.now_ns()
            for side in _SIDES:
                deadline = self.watch[side].deadline_ns()
                if deadline is not None:
                    wait_ns = min(wait_ns, deadline - now + 1_000)  # just past the deadline
            await asyncio.sleep(max(wait_ns, 0) / _NS)
            now = self.ctx.clock.now_ns()
            for side in _SIDES:
                reason = self.watch[side].check(now)
                if reason is not None:
                    self._declare_lost(side, reason)
                    self._spawn(side, recover=True)
            for r in self.pairer.expire(now):
                self._publish(r)

    async def _software_trigger(self) -> object:
        """Trigger both cameras on a fixed grid; a camera whose previous trigger command is
        still unanswered (a dead link times out) is skipped, so it cannot delay the other."""
        clock = self.ctx.clock
        period_ns = int(round(_NS / self.cfg.trigger_rate_hz))
        t_next = clock.now_ns()
        seq = 0
        pending: dict[Side, asyncio.Task[None]] = {}
        try:
            while True:
                t_next += period_ns
                await clock.sleep_until(t_next)
                # a silent camera (LOST) is still triggered: its frames may resume
                up = [s for s in _SIDES if self.watch[s].state is not LinkState.DOWN]
                if not up:
                    continue
                seq += 1
                self.record_trigger(seq, clock.now_ns())
                self.stats.triggers += 1
                for side in up:
                    if side in pending and not pending[side].done():
                        self.stats.trigger_errors += 1  # skipped: the last one still waits
                        continue
                    task = asyncio.get_running_loop().create_task(self.cameras[side].trigger())
                    task.add_done_callback(self._trigger_done)
                    pending[side] = task
        finally:
            for task in pending.values():
                task.cancel()

    def _trigger_done(self, task: asyncio.Task[None]) -> None:
        if not task.cancelled() and task.exception() is not None:
            self.stats.trigger_errors += 1

    # -- frames ------------------------------------------------------------------------------
    def _on_frame(self, side: Side, frame: CameraFrame) -> None:
        now = self.ctx.clock.now_ns()
        watch = self.watch[side]
        if watch.state is LinkState.LOST:
            return  # a straggler of a session already declared lost
        watch.frame(now)
        self.stats.frames[side] += 1
        self.stats.dropped_frames += frame.dropped_before
        t_dev = frame.t_device_ns
        if t_dev is not None:
            self._feed_offset(side, lambda c: c.add_frame(t_dev, frame.t_rx_ns))
        if frame.missing_packets and not self.cfg.deliver_incomplete:
            self.stats.incomplete_dropped += 1
            return
        reference = self.trigger_log if len(self.trigger_log) else self._grid
        m = self._sequencers[side].assign(frame.frame_id, frame.t_rx_ns, reference)
        if m is None:
            self.stats.unsequenced += 1
            return
        if m.t_trigger_ns is not None:
            t_ns = m.t_trigger_ns
        elif (offset := self.offsets[side]) is not None and t_dev is not None:
            t_ns = offset.camera_to_host_ns(t_dev)
        else:
            t_ns = frame.t_rx_ns
        for r in self.pairer.add(side, m.seq, (t_ns, frame), now):
            self._publish(r)

    def _publish(self, r: PairResult[_Item]) -> None:
        if r.left is None:
            self.stats.right_only_dropped += 1
            return
        t_ns, left = r.left
        right = r.right[1] if r.right is not None else None
        self.ctx.bus.publish(
            STEREO,
            StereoFrame(
                t_ns=t_ns,
                seq=r.seq,
                left=left.image,  # type: ignore[arg-type]
                right=right.image if right is not None else None,  # type: ignore[arg-type]
            ),
        )
        self.stats.published += 1
        t_rx = max(left.t_rx_ns, right.t_rx_ns if right is not None else 0)
        self.stats.latency_ns.append(self.ctx.clock.now_ns() - t_rx)
        if r.right is not None:
            self._first_pair.set()


def make_stereo_camera_node(
    ctx: NodeContext, camera: CameraSection, gige: GigESection
) -> StereoCameraNode:
    """The node with two ``GigECamera`` sources configured from the sensors file."""
    settings = CameraSettings(
        width_px=camera.width_px,
        height_px=camera.height_px,
        pixel_format=gige.pixel_format,
        exposure_s=camera.shutter_s,
        trigger_source=gige.trigger_source,
        frame_rate_hz=gige.trigger_rate_hz if gige.trigger_source == "Off" else None,
        packet_size_bytes=gige.packet_size_bytes,
    )
    cams = [
        GigECamera(
            ip,
            settings,
            name=f"{side}_camera",
            local_ip=gige.local_ip,
            gvcp_timeout_s=gige.gvcp_timeout_s,
            gvcp_retries=gige.gvcp_retries,
            rcvbuf_bytes=gige.rcvbuf_bytes,
            clock_ns=ctx.clock.now_ns,
        )
        for side, ip in (("left", gige.left_ip), ("right", gige.right_ip))
    ]
    return StereoCameraNode(ctx, cams[0], cams[1], gige)


def gige_nodes(cfg: Config, ctx: NodeContext) -> list[Node]:
    """Daemon factory: the stereo GigE cameras when the daemon reads real sensors."""
    if cfg.daemon.daemon.source != "hardware":
        return []
    return [make_stereo_camera_node(ctx, cfg.sensors.camera, cfg.sensors.gige)]

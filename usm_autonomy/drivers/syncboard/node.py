"""The sync-board node: IMU samples stamped at their sync pulse, camera triggers, leak alarms.

Thesis section 5.1.1 (fig. 5.4): a serial driver that stamped STIM300 datagrams on arrival
drifted to a ~1 s camera-IMU offset (fig. 5.7); with the Teensy timestamping each datagram at
the STIM300's TOV pulse and its clock synchronised to the host, the offset was constant
(fig. 5.8). This node is that host side on the bus:

- ``sensors/imu``: every forwarded STIM300 datagram decoded with the STIM300 codec
  (``drivers.stim300.codec``), ``t_ns`` = its TOV time mapped to the host clock by the clock
  model, minus ``imu_delay_s``; ``counter`` is the board's pulse counter. ``sensors/depth``
  from the AUX input where the datagram has one. Datagrams that arrive before the clock model
  is valid are counted and dropped (their time is unknown).
- ``drivers/camera_trigger``: each trigger report (``CameraTrigger``) for stereo pairing by
  trigger sequence and for the camera-offset routine.
- ``mission/events``: ``drivers/leak`` when a leak sensor turns wet (the mission state machine
  aborts), ``leak_cleared``, ``syncboard_lost`` after ``silence_timeout_s`` without a frame,
  ``syncboard_restored``, ``syncboard_reboot``.
- ``drivers/syncboard_status``: clock offset, drift, round trips and link counters.

Health: DEGRADED while the board is silent, a leak sensor is wet, the clock model is not
valid (start-up, after a reboot) or the STIM300 reports a problem; OK otherwise. The trigger
ratio and the light levels asked for are re-applied when the board reports other values
(after a reboot it boots with its own defaults).
"""

from __future__ import annotations

import asyncio
import dataclasses
from collections.abc import Coroutine
from typing import Any

from usm_autonomy.config.loader import Config
from usm_autonomy.config.schema import DepthSection, ImuSection, SyncBoardSection
from usm_autonomy.core.messages import DepthSample, Event, HealthLevel, ImuSample
from usm_autonomy.core.node import Node, NodeContext, RestartPolicy
from usm_autonomy.core.topics import DEPTH, EVENTS, IMU
from usm_autonomy.drivers.depth import DepthCalibration
from usm_autonomy.drivers.stim300.codec import Stim300Decoder
from usm_autonomy.drivers.stim300.driver import imu_arrays
from usm_autonomy.drivers.stim300.protocol import HAS_AUX, Stim300Config, status_health
from usm_autonomy.drivers.syncboard import protocol as p
from usm_autonomy.drivers.syncboard.client import (
    CommandRejected,
    CommandTimeout,
    RebootInfo,
    SyncBoardClient,
    SyncBoardClientError,
    SyncBoardListener,
)
from usm_autonomy.drivers.syncboard.clock_sync import ClockModel
from usm_autonomy.drivers.syncboard.settings import SyncBoardClientSection
from usm_autonomy.drivers.syncboard.topics import (
    CAMERA_TRIGGER,
    SYNCBOARD_STATUS,
    CameraTrigger,
    SyncBoardStatus,
)

__all__ = ["SyncBoardNode", "syncboard_nodes"]

_STARTUP = 0x40  # STIM300 STATUS bit 6: start-up, data not yet valid
_RATIO_SETTLE_NS = 100_000_000  # STATUS sent before an ACKed ratio change may still arrive
_SOURCES = {
    int(p.TriggerSource.IMU): "imu",
    int(p.TriggerSource.OFFSET_CALIBRATION): "offset_calibration",
}


def _warm_up_codec() -> None:
    """Load (or compile) the STIM300 codec's Numba kernels, off the event loop."""
    Stim300Decoder().feed_batch(bytes(64))


class SyncBoardNode(Node, SyncBoardListener):
    """The Teensy sync board on UDP; see the module docstring."""

    name = "syncboard"
    boot_step = "hardware"
    restart_policy = RestartPolicy(max_restarts=10)

    def __init__(
        self,
        ctx: NodeContext,
        section: SyncBoardSection | None = None,
        settings: SyncBoardClientSection | None = None,
        *,
        imu: ImuSection | None = None,
        depth: DepthSection | DepthCalibration | None = None,
        stim_config: Stim300Config | None = None,
        name: str | None = None,
    ) -> None:
        super().__init__(ctx, name)
        self.section = section if section is not None else SyncBoardSection()
        self.settings = settings if settings is not None else SyncBoardClientSection()
        imu_cfg = imu if imu is not None else ImuSection()
        if isinstance(depth, DepthSection):
            depth = DepthCalibration.from_section(depth)
        self.depth_cal = depth if depth is not None else DepthCalibration()
        base = stim_config if stim_config is not None else Stim300Config()
        self.decoder = Stim300Decoder(base.replace(sample_rate_hz=imu_cfg.rate_hz))
        self.client = SyncBoardClient(
            ctx.clock,
            (self.section.host, self.section.port),
            self.settings,
            listener=self,
            log=self.log,
        )
        self.trigger_ratio = self.section.trigger_ratio
        self.lights: dict[int, int] = {}
        self.imu_published = 0
        self.imu_unsynced = 0
        self.imu_undecodable = 0
        self.imu_startup = 0
        self.imu_flagged = 0
        self.triggers = 0
        self.leak_mask = 0
        self._delay_ns = round(self.settings.imu_delay_s * 1e9)
        self._stim_problem: tuple[HealthLevel, str] = (HealthLevel.OK, "")
        self._reported: tuple[HealthLevel, str] | None = None
        self._ratio_task: asyncio.Task[None] | None = None
        self._light_task: asyncio.Task[None] | None = None
        self._ratio_acked_ns = 0
        self._background: set[asyncio.Task[None]] = set()

    # -- lifecycle ----------------------------------------------------------------------------
    async def configure(self) -> None:
        await self.ctx.workers.run(_warm_up_codec)
        await self.client.start()
        self._update_health()

    async def wait_ready(self) -> None:
        """Return once the clock model is valid."""
        await self.client.wait_synced()

    async def run(self) -> None:
        period_ns = round(self.settings.status_period_s * 1e9)
        while True:
            self.publish_status()
            await self.ctx.clock.sleep(period_ns)

    async def stop(self) -> None:
        for t in list(self._background):
            t.cancel()
        for t in list(self._background):
            try:
                await t
            except asyncio.CancelledError:
                pass
        await self.client.close()

    # -- commands -----------------------------------------------------------------------------
    async def set_trigger_ratio(self, ratio: int) -> None:
        """Trigger the cameras on every ``ratio``-th IMU sample from now on (kept across
        board reboots)."""
        if not isinstance(ratio, int) or not 0 <= ratio <= 1000:
            raise SyncBoardClientError(f"trigger ratio must be an integer 0..1000, got {ratio!r}")
        self.trigger_ratio = ratio
        await self.client.set_trigger_ratio(ratio)
        self._ratio_acked_ns = self.ctx.clock.now_ns()

    async def set_light(self, channel: int, level_permille: int) -> None:
        """Light ``channel`` (0, 1) to ``level_permille`` (kept across board reboots)."""
        await self.client.set_light(channel, level_permille)
        self.lights[channel] = level_permille

    async def start_offset_calibration(self, period_ms: int = 2000, count: int = 15) -> None:
        """The start-up camera-offset routine (section 5.1.1): ``count`` triggers every
        ``period_ms``, reported on ``drivers/camera_trigger`` with source "offset_calibration"."""
        await self.client.start_offset_calibration(period_ms, count)

    async def stop_offset_calibration(self) -> None:
        await self.client.stop_offset_calibration()

    def _spawn(self, coro: Coroutine[Any, Any, None], what: str) -> asyncio.Task[None]:
        task = asyncio.get_running_loop().create_task(coro, name=f"{self.name}:{what}")
        self._background.add(task)
        task.add_done_callback(self._background.discard)
        return task

    def _push_ratio(self) -> None:
        if self._ratio_task is not None and not self._ratio_task.done():
            return

        async def push() -> None:
            try:
                await self.client.set_trigger_ratio(self.trigger_ratio)
                self._ratio_acked_ns = self.ctx.clock.now_ns()
            except (CommandTimeout, CommandRejected) as exc:
                self.log.warning("trigger ratio %d not applied: %s", self.trigger_ratio, exc)

        self._ratio_task = self._spawn(push(), "ratio")

    def _push_lights(self) -> None:
        if not self.lights or (self._light_task is not None and not self._light_task.done()):
            return

        async def push() -> None:
            for ch, level in list(self.lights.items()):
                try:
                    await self.client.set_light(ch, level)
                except (CommandTimeout, CommandRejected) as exc:
                    self.log.warning("light %d level %d not applied: %s", ch, level, exc)

        self._light_task = self._spawn(push(), "lights")

    # -- listener: board messages -------------------------------------------------------------
    def on_boot(self, msg: p.Boot, t_rx_ns: int) -> None:
        self.log.info(
            "sync board up: boot id 0x%08x, firmware %d.%d, reset cause %d, ratio %d, %d Hz",
            msg.boot_id,
            msg.firmware_major,
            msg.firmware_minor,
            msg.reset_cause,
            msg.trigger_ratio,
            msg.imu_rate_hz,
        )
        if msg.trigger_ratio != self.trigger_ratio:
            self._push_ratio()
        self._push_lights()

    def on_imu(self, msg: p.ImuDatagram, t_host_ns: int | None, t_rx_ns: int) -> None:
        if msg.flags & (p.ImuFlags.RISE_MISSING | p.ImuFlags.OVERFLOW | p.ImuFlags.EVENTS_LOST):
            self.imu_flagged += 1
        if not self.settings.publish_imu:
            return
        if t_host_ns is None:
            self.imu_unsynced += 1
            return
        dec = self.decoder
        batch = dec.feed_batch(msg.raw)
        if dec.pending_bytes:
            dec.finish()  # the bytes of one pulse are one datagram: nothing continues
        dec.pop_specials()
        if len(batch) == 0:
            self.imu_undecodable += 1
            return
        try:
            omega, accel, temp = imu_arrays(batch)
        except ValueError as exc:
            self._set_stim_problem((HealthLevel.FAILED, str(exc)))
            return
        status = int(batch.status_or[0])
        if status & _STARTUP:
            self.imu_startup += 1
            return
        if status:
            self._set_stim_problem(status_health(batch.samples()[0].statuses()))
        elif self._stim_problem[0] is not HealthLevel.OK:
            self._set_stim_problem((HealthLevel.OK, ""))
        t_ns = t_host_ns - self._delay_ns
        bus = self.ctx.bus
        bus.publish(
            IMU,
            ImuSample(
                t_ns=t_ns,
                omega_rad_s=omega[0],
                accel_m_s2=accel[0],
                counter=msg.pulse_count,
                temperature_c=float(temp[0]),
                status=status,
            ),
        )
        if int(batch.flags[0]) & HAS_AUX:
            v = float(batch.aux_v[0])
            depth_m = self.depth_cal.depth_m(v)
            bus.publish(DEPTH, DepthSample(t_ns=t_ns, depth_m=depth_m, voltage_v=v))
        self.imu_published += 1

    def on_trigger(self, msg: p.Trigger, t_host_ns: int | None, t_rx_ns: int) -> None:
        self.triggers += 1
        boot_id = self.client.reboot_detector.boot_id
        self.ctx.bus.publish(
            CAMERA_TRIGGER,
            CameraTrigger(
                t_ns=t_host_ns if t_host_ns is not None else t_rx_ns,
                seq=msg.trigger_seq,
                pulse_count=msg.pulse_count,
                source=_SOURCES.get(msg.source, f"source_{msg.source}"),
                trigger_ratio=msg.trigger_ratio,
                t_board_us=msg.t_board_us,
                t_arrival_ns=t_rx_ns,
                boot_id=boot_id if boot_id is not None else 0,
                synced=t_host_ns is not None,
            ),
        )

    def on_leak(self, msg: p.LeakAlarm, t_rx_ns: int) -> None:
        self._leak(msg.leak_mask if msg.active else 0, t_rx_ns)

    def on_status(self, msg: p.Status, t_rx_ns: int) -> None:
        self._leak(msg.leak_mask, t_rx_ns)
        settled = t_rx_ns - self._ratio_acked_ns > _RATIO_SETTLE_NS
        if msg.trigger_ratio != self.trigger_ratio and settled:
            self._push_ratio()
        if any(msg.light_level_permille[ch] != lv for ch, lv in self.lights.items()):
            self._push_lights()

    def _leak(self, mask: int, t_ns: int) -> None:
        """Event on every sensor turning wet, and when all are dry again."""
        prev, self.leak_mask = self.leak_mask, mask
        if mask & ~prev:
            wet = ", ".join(str(i) for i in range(8) if mask >> i & 1)
            reason = f"leak sensor {wet} wet (mask 0x{mask:02x})"
            self.log.error("sync board: %s", reason)
            self._event("leak", reason, t_ns)
        elif prev and not mask:
            self._event("leak_cleared", "all leak sensors dry", t_ns)
        if mask != prev:
            self._update_health()

    # -- listener: link -----------------------------------------------------------------------
    def on_reboot(self, info: RebootInfo) -> None:
        old = f"0x{info.old_boot_id:08x}" if info.old_boot_id is not None else "unknown"
        self._event("syncboard_reboot", f"boot {old} ended: {info.cause}", info.t_ns)
        self.leak_mask = 0  # the new boot reports its own leak state
        self._update_health()
        self.publish_status()

    def on_sync_state(self, synced: bool, model: ClockModel | None) -> None:
        self._update_health()
        self.publish_status()

    def on_silence(self, silence_ns: int) -> None:
        reason = f"no frame from the sync board for {silence_ns / 1e6:.0f} ms"
        self.log.warning("%s", reason)
        self._update_health()
        self._event("syncboard_lost", reason)
        self.publish_status()

    def on_recovered(self, silence_ns: int) -> None:
        self.log.info("sync board heard again after %.0f ms", silence_ns / 1e6)
        self._update_health()
        self._event("syncboard_restored", f"silent for {silence_ns / 1e6:.0f} ms")

    # -- health and status --------------------------------------------------------------------
    def _event(self, name: str, reason: str, t_ns: int | None = None) -> None:
        t = self.ctx.clock.now_ns() if t_ns is None else t_ns
        self.ctx.bus.publish(EVENTS, Event(t_ns=t, source="drivers", name=name, reason=reason))

    def _set_stim_problem(self, problem: tuple[HealthLevel, str]) -> None:
        if problem != self._stim_problem:
            self._stim_problem = problem
            self._update_health()

    def _health(self) -> tuple[HealthLevel, str]:
        c = self.client
        if c.link_lost:
            timeout_ms = self.settings.silence_timeout_s * 1e3
            return HealthLevel.DEGRADED, f"sync board silent (> {timeout_ms:.0f} ms)"
        if self.leak_mask:
            return HealthLevel.DEGRADED, f"leak sensors wet (mask 0x{self.leak_mask:02x})"
        if not c.synced:
            return HealthLevel.DEGRADED, "clock not synchronised with the sync board"
        if self._stim_problem[0] is not HealthLevel.OK:
            return self._stim_problem
        return HealthLevel.OK, "sync board streaming, clock synchronised"

    def _update_health(self) -> None:
        state = self._health()
        if state != self._reported:
            self._reported = state
            self.report(*state)

    @property
    def health(self) -> tuple[HealthLevel, str]:
        """The last reported (level, message)."""
        return self._reported if self._reported is not None else self._health()

    def status(self) -> SyncBoardStatus:
        """The current ``drivers/syncboard_status`` message."""
        snap = self.client.snapshot(self.ctx.clock.now_ns())
        return dataclasses.replace(
            snap,
            imu_published=self.imu_published,
            imu_unsynced=self.imu_unsynced,
            imu_undecodable=self.imu_undecodable,
            triggers=self.triggers,
            leak_mask=self.leak_mask,
        )

    def publish_status(self) -> None:
        self.ctx.bus.publish(SYNCBOARD_STATUS, self.status())


def syncboard_nodes(cfg: Config, ctx: NodeContext) -> list[Node]:
    """``NODE_FACTORIES`` entry: the sync-board node on ``sensors.syncboard`` when the daemon
    reads real sensors (``daemon.source = "hardware"``); none otherwise. The client keys of
    ``SyncBoardClientSection`` take their defaults until the schema carries them."""
    if cfg.daemon.daemon.source != "hardware":
        return []
    s = cfg.sensors
    client = s.syncboard.client
    if s.imu.via != "syncboard":  # the STIM300 node reads the serial port itself
        client = client.model_copy(update={"publish_imu": False})
    return [SyncBoardNode(ctx, s.syncboard, client, imu=s.imu, depth=s.depth)]

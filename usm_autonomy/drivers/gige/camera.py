"""GigE Vision camera source: configure, acquire, hand frames to the event loop.

``GigECamera`` opens the control channel (GVCP, asyncio), takes control privilege, reads the
camera's GenICam XML and configures it by feature name (region, pixel format, exposure,
trigger: hardware trigger on Line0 as in section 5.1.1, software trigger for test peers, or
free running), points stream channel 0 at its own receiver thread, starts acquisition and
keeps the control session alive with a heartbeat. Frames reach the loop through
``call_soon_threadsafe`` and wait in a small bounded queue (oldest dropped and counted);
``next_frame`` raises ``CameraLost`` once the control channel fails. ``CameraSource`` is the
protocol the stereo node needs, so a simulated camera can stand in for the real one.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from usm_autonomy.drivers.gige.frame_sequence import BlockIdTracker
from usm_autonomy.drivers.gige.genicam import GenICamError, NodeMap
from usm_autonomy.drivers.gige.gvcp import GvcpClient, GvcpLinkError, GvcpPort, GvcpStats
from usm_autonomy.drivers.gige.gvcp_codec import (
    Bootstrap,
    DeviceInfo,
    GigEError,
    ipv4_to_int,
    parse_xml_url,
    unpack_xml,
)
from usm_autonomy.drivers.gige.gvsp import (
    PIXEL_FORMATS,
    AssembledFrame,
    packet_data_bytes,
    pixel_format_by_name,
)
from usm_autonomy.drivers.gige.stream import GvspReceiver

__all__ = [
    "TriggerSource",
    "CameraConfigError",
    "CameraLost",
    "CameraSettings",
    "CameraFrame",
    "CameraStats",
    "CameraSource",
    "GigECamera",
]

TriggerSource = Literal["Line0", "Software", "Off"]
log = logging.getLogger("usm_autonomy.drivers.gige")


class CameraConfigError(GigEError, ValueError):
    """Settings the camera cannot take (bad value, missing feature, read-back mismatch)."""


class CameraLost(GigEError):
    """The camera stopped: control channel lost, heartbeat failed, or it was stopped."""


@dataclass(frozen=True, slots=True)
class CameraSettings:
    """What ``GigECamera`` configures at every (re)start."""

    width_px: int = 644
    height_px: int = 482
    offset_x_px: int = 0
    offset_y_px: int = 0
    pixel_format: str = "Mono8"
    exposure_s: float | None = 0.005  # None: leave the camera's exposure alone
    trigger_source: TriggerSource = "Line0"  # "Off": free running at frame_rate_hz
    frame_rate_hz: float | None = None  # free-running rate (trigger_source "Off" only)
    packet_size_bytes: int = 1400  # GVSP packet size incl. IP/UDP headers (<= link MTU)

    def __post_init__(self) -> None:
        if self.width_px <= 0 or self.height_px <= 0:
            raise CameraConfigError(
                f"image size must be positive, got {self.width_px} x {self.height_px}"
            )
        if self.offset_x_px < 0 or self.offset_y_px < 0:
            raise CameraConfigError("image offsets must be >= 0")
        pixel_format_by_name(self.pixel_format)  # raises ValueError when unsupported
        if self.exposure_s is not None and not 0.0 < self.exposure_s <= 10.0:
            raise CameraConfigError(f"exposure_s must be in (0, 10] s, got {self.exposure_s}")
        if self.trigger_source not in ("Line0", "Software", "Off"):
            raise CameraConfigError(
                f"trigger_source must be 'Line0', 'Software' or 'Off', got {self.trigger_source!r}"
            )
        if self.frame_rate_hz is not None and not 0.0 < self.frame_rate_hz <= 1000.0:
            raise CameraConfigError(f"frame_rate_hz must be in (0, 1000], got {self.frame_rate_hz}")
        if not 576 <= self.packet_size_bytes <= 65500:
            raise CameraConfigError(
                f"packet_size_bytes must be in 576..65500, got {self.packet_size_bytes}"
            )


@dataclass(frozen=True, slots=True)
class CameraFrame:
    """One image as a camera source delivers it."""

    camera: str
    frame_id: int  # unwrapped block id: advances once per exposure
    block_id: int  # raw GVSP block id
    t_rx_ns: int  # vehicle-clock time the last packet arrived
    t_device_ns: int | None  # camera timestamp in ns of the camera clock (None: no clock)
    image: npt.NDArray[np.generic]
    pixel_format: str = "Mono8"
    missing_packets: int = 0
    dropped_before: int = 0  # frames lost (block-id gap) just before this one
    session: int = 0  # acquisition session: +1 on every (re)start


@dataclass(slots=True)
class CameraStats:
    sessions: int = 0
    frames: int = 0
    incomplete: int = 0
    dropped: int = 0  # block-id gaps
    queue_overflows: int = 0
    heartbeat_failures: int = 0
    rcvbuf_bytes: int = 0
    packet_size_bytes: int = 0
    gvcp: GvcpStats = field(default_factory=GvcpStats)


@runtime_checkable
class CameraSource(Protocol):
    """What the stereo node asks of a camera (real GigE, or a simulated stand-in)."""

    name: str

    async def start(self) -> None: ...

    async def stop(self) -> None: ...

    async def next_frame(self) -> CameraFrame: ...

    async def trigger(self) -> None: ...


class GigECamera:
    """A GigE Vision camera at ``device_ip`` (see the module docstring)."""

    def __init__(
        self,
        device_ip: str,
        settings: CameraSettings | None = None,
        *,
        name: str = "camera",
        local_ip: str = "0.0.0.0",
        gvcp_timeout_s: float = 0.2,
        gvcp_retries: int = 2,
        heartbeat_period_s: float | None = None,
        queue_frames: int = 4,
        rcvbuf_bytes: int = 8 << 20,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        ipv4_to_int(device_ip)  # raises on a malformed address
        if queue_frames < 1:
            raise CameraConfigError(f"queue_frames must be >= 1, got {queue_frames}")
        if heartbeat_period_s is not None and heartbeat_period_s <= 0:
            raise CameraConfigError(f"heartbeat_period_s must be > 0, got {heartbeat_period_s}")
        self.device_ip = device_ip
        self.settings = settings or CameraSettings()
        self.name = name
        self.local_ip = local_ip
        self.gvcp_timeout_s = gvcp_timeout_s
        self.gvcp_retries = gvcp_retries
        self.heartbeat_period_s = heartbeat_period_s
        self.rcvbuf_bytes = rcvbuf_bytes
        self.clock_ns = clock_ns
        self.stats = CameraStats()
        self.info: DeviceInfo | None = None
        self.tick_frequency_hz = 0
        self.nodemap: NodeMap | None = None
        self._nodemaps: dict[bytes, NodeMap] = {}
        self._client: GvcpClient | None = None
        self._receiver: GvspReceiver | None = None
        self._heartbeat: asyncio.Task[None] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._queue: deque[CameraFrame] = deque(maxlen=queue_frames)
        self._waiter: asyncio.Future[None] | None = None
        self._failure: str | None = "not started"
        self._session = 0
        self._tracker = BlockIdTracker()

    # -- life cycle ------------------------------------------------------------------------
    @property
    def running(self) -> bool:
        return self._failure is None

    async def start(self) -> None:
        """Connect, configure and start acquisition; raises GigEError when that fails."""
        if self.running:
            return
        await self._teardown()  # leftovers of a lost session
        self._loop = asyncio.get_running_loop()
        client = GvcpClient(
            self.device_ip,
            local_ip=self.local_ip,
            timeout_s=self.gvcp_timeout_s,
            retries=self.gvcp_retries,
        )
        self.stats.gvcp = client.stats
        await client.open()
        self._client = client
        try:
            await client.take_control()
            await self._read_identity(client)
            nodemap = await self._nodemap_for(client)
            self.nodemap = nodemap
            if nodemap.has("AcquisitionStop"):
                await nodemap.execute("AcquisitionStop")
            await self._configure(nodemap)
            await client.write_register(
                Bootstrap.SCPS0_PACKET_SIZE, self.settings.packet_size_bytes & 0xFFFF
            )
            packet_size = (await client.read_register(Bootstrap.SCPS0_PACKET_SIZE)) & 0xFFFF
            self.stats.packet_size_bytes = packet_size
            host_ip = client.local_address[0]
            self._session += 1
            session = self._session
            receiver = GvspReceiver(
                host_ip,
                packet_data_bytes(packet_size),
                lambda f: self._from_thread(f, session),
                rcvbuf_bytes=self.rcvbuf_bytes,
                clock_ns=self.clock_ns,
                name=self.name,
            )
            self._receiver = receiver
            self.stats.rcvbuf_bytes = receiver.rcvbuf_bytes
            frame_bytes = self._frame_bytes()
            if receiver.rcvbuf_bytes < 2 * frame_bytes:
                log.warning(
                    "%s: stream socket buffer %d B is under two frames (%d B): frame bursts "
                    "may lose packets; raise net.core.rmem_max (sysctl) or the packet size",
                    self.name,
                    receiver.rcvbuf_bytes,
                    frame_bytes,
                )
            receiver.start()
            await client.write_registers(
                [
                    (Bootstrap.SCDA0_DESTINATION, ipv4_to_int(host_ip)),
                    (Bootstrap.SCP0_HOST_PORT, receiver.port),
                ]
            )
            hb_ms = await client.read_register(Bootstrap.HEARTBEAT_TIMEOUT)
            self._tracker.reset()
            self._queue.clear()
            self._failure = None  # frames may arrive before the start command is acknowledged
            await nodemap.execute("AcquisitionStart")
        except (GenICamError, ValueError) as exc:
            self._fail(f"start failed: {exc}")
            await self._teardown()
            raise CameraConfigError(f"{self.name} ({self.device_ip}): {exc}") from exc
        except BaseException as exc:
            self._fail(f"start failed: {exc!r}")
            await self._teardown()
            raise
        self.stats.sessions += 1
        period = self.heartbeat_period_s or min(1.0, max(0.05, hb_ms / 3000.0))
        self._heartbeat = asyncio.get_running_loop().create_task(
            self._heartbeat_loop(period), name=f"gige-heartbeat:{self.name}"
        )

    async def stop(self) -> None:
        """Stop acquisition and release the camera (best effort when it is already gone)."""
        was_running = self.running
        self._fail("stopped")
        if self._heartbeat is not None:
            self._heartbeat.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._heartbeat
            self._heartbeat = None
        client, nodemap = self._client, self.nodemap
        if was_running and client is not None and nodemap is not None:
            with contextlib.suppress(GigEError, OSError):
                await nodemap.execute("AcquisitionStop")
                await client.write_register(Bootstrap.SCP0_HOST_PORT, 0)
                await client.release_control()
        await self._teardown()

    async def next_frame(self) -> CameraFrame:
        """The next frame; raises CameraLost when the camera has stopped or failed."""
        while True:
            if self._queue:
                return self._queue.popleft()
            if self._failure is not None:
                raise CameraLost(f"{self.name}: {self._failure}")
            assert self._loop is not None
            fut: asyncio.Future[None] = self._loop.create_future()
            self._waiter = fut
            try:
                await fut
            finally:
                if self._waiter is fut:
                    self._waiter = None

    async def trigger(self) -> None:
        """Software trigger (trigger_source "Software" only)."""
        if self.settings.trigger_source != "Software":
            raise CameraConfigError(
                f"{self.name}: software trigger needs trigger_source 'Software', "
                f"not {self.settings.trigger_source!r}"
            )
        if self.nodemap is None or not self.running:
            raise CameraLost(f"{self.name}: not running")
        await self.nodemap.execute("TriggerSoftware")

    # -- internals -------------------------------------------------------------------------
    async def _teardown(self) -> None:
        receiver, self._receiver = self._receiver, None
        if receiver is not None:
            await asyncio.to_thread(receiver.stop)
        client, self._client = self._client, None
        if client is not None:
            client.close()

    def _fail(self, reason: str) -> None:
        if self._failure is None:
            self._failure = reason
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(None)

    async def _heartbeat_loop(self, period_s: float) -> None:
        client = self._client
        assert client is not None
        while True:
            await asyncio.sleep(period_s)
            try:
                ok = await client.has_control()
            except (GvcpLinkError, GigEError) as exc:
                self.stats.heartbeat_failures += 1
                self._fail(f"heartbeat failed: {exc}")
                return
            if not ok:
                self.stats.heartbeat_failures += 1
                self._fail("control privilege lost (heartbeat time-out on the camera)")
                return

    def _from_thread(self, frame: AssembledFrame, session: int) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # loop closing
                loop.call_soon_threadsafe(self._deliver, frame, session)

    def _deliver(self, frame: AssembledFrame, session: int) -> None:
        if session != self._session or self._failure is not None:
            return  # a straggler of an earlier session
        upd = self._tracker.update(frame.block_id)
        if upd is None:
            return
        st = self.stats
        st.frames += 1
        st.dropped += upd.dropped
        if not frame.complete:
            st.incomplete += 1
        pf = PIXEL_FORMATS.get(frame.pixel_format)
        t_dev = (
            frame.timestamp_ticks * 1_000_000_000 // self.tick_frequency_hz
            if self.tick_frequency_hz
            else None
        )
        out = CameraFrame(
            camera=self.name,
            frame_id=upd.frame_id,
            block_id=frame.block_id,
            t_rx_ns=frame.t_rx_ns,
            t_device_ns=t_dev,
            image=frame.image() if pf is not None else frame.data,
            pixel_format=pf.name if pf is not None else f"0x{frame.pixel_format:08x}",
            missing_packets=frame.missing_packets,
            dropped_before=upd.dropped,
            session=session,
        )
        if len(self._queue) == self._queue.maxlen:
            st.queue_overflows += 1
        self._queue.append(out)
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(None)

    def _frame_bytes(self) -> int:
        s = self.settings
        return s.width_px * s.height_px * pixel_format_by_name(s.pixel_format).bytes_per_pixel

    async def _read_identity(self, client: GvcpClient) -> None:
        hi, lo = await client.read_registers(
            [Bootstrap.TICK_FREQUENCY_HIGH, Bootstrap.TICK_FREQUENCY_LOW]
        )
        self.tick_frequency_hz = (hi << 32) | lo
        self.info = DeviceInfo(
            ip=self.device_ip,
            mac="",
            spec_version=(0, 0),
            manufacturer=await client.read_string(Bootstrap.MANUFACTURER_NAME, 32),
            model=await client.read_string(Bootstrap.MODEL_NAME, 32),
            device_version=await client.read_string(Bootstrap.DEVICE_VERSION, 32),
            serial=await client.read_string(Bootstrap.SERIAL_NUMBER, 16),
            user_name=await client.read_string(Bootstrap.USER_NAME, 16),
            subnet_mask="",
            gateway="",
        )

    async def _nodemap_for(self, client: GvcpClient) -> NodeMap:
        """The camera's node map: XML read and parsed (off the loop) once per XML URL."""
        url = await client.read_memory(Bootstrap.FIRST_URL, 512)
        port = GvcpPort(client)
        cached = self._nodemaps.get(url)
        if cached is not None:
            return cached.with_port(port)
        loc = parse_xml_url(url)
        if loc.scheme != "local":
            raise CameraConfigError(
                f"{self.name}: the GenICam XML is at {loc.scheme}:{loc.filename}; only XML "
                "stored on the device (Local:) is supported"
            )
        data = unpack_xml(loc.filename, await client.read_memory(loc.address, loc.length))
        nodemap = await asyncio.to_thread(NodeMap.from_xml, data, port)
        self._nodemaps[url] = nodemap
        return nodemap

    async def _configure(self, nm: NodeMap) -> None:
        s = self.settings
        if nm.has("TriggerSelector"):
            await nm.set("TriggerSelector", "FrameStart")
        await nm.set("TriggerMode", "Off")
        await nm.set("PixelFormat", s.pixel_format)
        for feat in ("OffsetX", "OffsetY"):
            if nm.has(feat):
                await nm.set(feat, 0)
        await nm.set("Width", s.width_px)
        await nm.set("Height", s.height_px)
        if s.offset_x_px and nm.has("OffsetX"):
            await nm.set("OffsetX", s.offset_x_px)
        if s.offset_y_px and nm.has("OffsetY"):
            await nm.set("OffsetY", s.offset_y_px)
        if s.exposure_s is not None:
            if nm.has("ExposureAuto"):
                await nm.set("ExposureAuto", "Off")
            feat = "ExposureTime" if nm.has("ExposureTime") else "ExposureTimeAbs"
            await nm.set(feat, s.exposure_s * 1e6)  # SFNC exposure is in microseconds
        if nm.has("AcquisitionMode"):
            await nm.set("AcquisitionMode", "Continuous")
        if s.trigger_source == "Off":
            if s.frame_rate_hz is not None:
                if nm.has("AcquisitionFrameRateEnable"):
                    await nm.set("AcquisitionFrameRateEnable", True)
                await nm.set("AcquisitionFrameRate", s.frame_rate_hz)
        else:
            await nm.set("TriggerMode", "On")
            await nm.set("TriggerSource", s.trigger_source)
            if nm.has("TriggerActivation"):
                await nm.set("TriggerActivation", "RisingEdge")
        got = (await nm.get("Width"), await nm.get("Height"), await nm.get("PixelFormat"))
        want = (s.width_px, s.height_px, s.pixel_format)
        if got != want:
            raise CameraConfigError(f"{self.name}: camera reads back {got}, asked for {want}")

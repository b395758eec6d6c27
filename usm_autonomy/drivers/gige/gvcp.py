"""Asynchronous GVCP client: discovery, register and memory access, control privilege.

One ``GvcpClient`` per device, on a connected asyncio datagram endpoint, so nothing here ever
blocks the event loop. Requests are serialised (GVCP allows one outstanding command per
channel), retried on time-out with the same request id, and wait longer when the device
sends PENDING_ACK. An ICMP "port unreachable" (the camera process or link is gone) fails the
request at once instead of after the retries. ``GvcpPort`` adapts the client to the
GenICam ``RegisterPort`` (READREG/WRITEREG for aligned 32-bit words, READMEM/WRITEMEM
otherwise).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from usm_autonomy.drivers.gige.gvcp_codec import (
    CCP_CONTROL,
    CCP_EXCLUSIVE,
    FLAG_ACK_REQUIRED,
    FLAG_DISCOVERY_BROADCAST_ACK,
    GVCP_PORT,
    READMEM_MAX_BYTES,
    Bootstrap,
    DeviceInfo,
    GigEError,
    GvcpAck,
    GvcpCommand,
    GvcpProtocolError,
    GvcpStatus,
    decode_ack,
    decode_discovery_ack,
    decode_pending_ack,
    decode_readmem_ack,
    decode_readreg_ack,
    encode_command,
    encode_readmem,
    encode_readreg,
    encode_writemem,
    encode_writereg,
)

__all__ = [
    "GvcpLinkError",
    "GvcpTimeout",
    "GvcpStatusError",
    "GvcpStats",
    "GvcpClient",
    "GvcpPort",
    "discover",
]


class GvcpLinkError(GigEError):
    """The device does not answer (time-out) or cannot be reached (ICMP unreachable)."""


class GvcpTimeout(GvcpLinkError, TimeoutError):
    """No acknowledge after every retry."""


class GvcpStatusError(GigEError):
    """The device answered with an error status."""

    def __init__(self, command: str, status: int, detail: str = "") -> None:
        try:
            name = GvcpStatus(status).name
        except ValueError:
            name = f"0x{status:04x}"
        super().__init__(f"{command} failed with status {name}{': ' + detail if detail else ''}")
        self.status = status


@dataclass(slots=True)
class GvcpStats:
    requests: int = 0
    retries: int = 0
    timeouts: int = 0
    pending_acks: int = 0
    stray_acks: int = 0


class _Endpoint(asyncio.DatagramProtocol):
    def __init__(self, client: GvcpClient) -> None:
        self.client = client

    def datagram_received(self, data: bytes, addr: tuple[str | object, ...]) -> None:
        self.client._on_datagram(data)

    def error_received(self, exc: Exception) -> None:
        self.client._on_error(exc)

    def connection_lost(self, exc: Exception | None) -> None:
        self.client._on_error(exc or ConnectionAbortedError("GVCP endpoint closed"))


class GvcpClient:
    """GVCP control channel to one device."""

    def __init__(
        self,
        device_ip: str,
        *,
        local_ip: str = "0.0.0.0",
        port: int = GVCP_PORT,
        timeout_s: float = 0.2,
        retries: int = 2,
    ) -> None:
        if timeout_s <= 0:
            raise ValueError(f"GVCP timeout_s must be > 0, got {timeout_s}")
        if retries < 0:
            raise ValueError(f"GVCP retries must be >= 0, got {retries}")
        self.device_ip = device_ip
        self.local_ip = local_ip
        self.port = port
        self.timeout_s = timeout_s
        self.retries = retries
        self.stats = GvcpStats()
        self._transport: asyncio.DatagramTransport | None = None
        self._lock = asyncio.Lock()
        self._req_id = 0
        self._waiting: tuple[int, asyncio.Future[GvcpAck]] | None = None

    # -- life cycle ------------------------------------------------------------------------
    async def open(self) -> None:
        if self._transport is not None:
            return
        loop = asyncio.get_running_loop()
        transport, _ = await loop.create_datagram_endpoint(
            lambda: _Endpoint(self),
            local_addr=(self.local_ip, 0),
            remote_addr=(self.device_ip, self.port),
        )
        self._transport = transport

    def close(self) -> None:
        t, self._transport = self._transport, None
        if t is not None:
            t.close()

    @property
    def is_open(self) -> bool:
        return self._transport is not None

    @property
    def local_address(self) -> tuple[str, int]:
        """The local (ip, port) the OS picked towards the device (the stream destination)."""
        if self._transport is None:
            raise GigEError("GVCP client is not open")
        host, port = self._transport.get_extra_info("sockname")[:2]
        return str(host), int(port)

    # -- datagram side ---------------------------------------------------------------------
    def _on_datagram(self, data: bytes) -> None:
        try:
            ack = decode_ack(data)
        except GvcpProtocolError:
            self.stats.stray_acks += 1
            return
        w = self._waiting
        if w is None or ack.ack_id != w[0] or w[1].done():
            self.stats.stray_acks += 1
            return
        w[1].set_result(ack)

    def _on_error(self, exc: Exception) -> None:
        w = self._waiting
        if w is not None and not w[1].done():
            w[1].set_exception(
                GvcpLinkError(f"GVCP link to {self.device_ip}:{self.port} failed: {exc}")
            )

    # -- requests --------------------------------------------------------------------------
    def _next_id(self) -> int:
        self._req_id = self._req_id % 0xFFFF + 1
        return self._req_id

    async def request(self, command: GvcpCommand, payload: bytes) -> GvcpAck:
        """Send one command and return its (successful) acknowledge."""
        if self._transport is None:
            raise GigEError(f"GVCP client for {self.device_ip} is not open")
        async with self._lock:
            req_id = self._next_id()
            packet = encode_command(command, req_id, payload, flags=FLAG_ACK_REQUIRED)
            self.stats.requests += 1
            try:
                for attempt in range(self.retries + 1):
                    if attempt:
                        self.stats.retries += 1
                    ack = await self._attempt(packet, req_id)
                    if ack is not None:
                        break
                else:
                    self.stats.timeouts += 1
                    raise GvcpTimeout(
                        f"{command.name} to {self.device_ip}: no acknowledge after "
                        f"{self.retries + 1} tries of {self.timeout_s:.3f} s"
                    )
            finally:
                self._waiting = None
        if ack.status != GvcpStatus.SUCCESS:
            raise GvcpStatusError(command.name, ack.status)
        if ack.answer != command + 1:
            raise GvcpProtocolError(
                f"{command.name}: acknowledge 0x{ack.answer:04x} does not answer it"
            )
        return ack

    async def _attempt(self, packet: bytes, req_id: int) -> GvcpAck | None:
        """Send once; the acknowledge, or None on time-out (PENDING_ACK extends the wait)."""
        loop = asyncio.get_running_loop()
        transport = self._transport
        if transport is None:
            raise GigEError(f"GVCP client for {self.device_ip} was closed")
        fut: asyncio.Future[GvcpAck] = loop.create_future()
        self._waiting = (req_id, fut)
        transport.sendto(packet)
        wait_s = self.timeout_s
        while True:
            try:
                ack = await asyncio.wait_for(fut, wait_s)
            except TimeoutError:
                return None
            if ack.answer != GvcpCommand.PENDING_ACK:
                return ack
            self.stats.pending_acks += 1
            wait_s = decode_pending_ack(ack.payload) + self.timeout_s
            fut = loop.create_future()
            self._waiting = (req_id, fut)

    async def read_register(self, address: int) -> int:
        ack = await self.request(GvcpCommand.READREG, encode_readreg([address]))
        return decode_readreg_ack(ack.payload, 1)[0]

    async def read_registers(self, addresses: Sequence[int]) -> list[int]:
        """One READREG per address: concatenated requests are optional in GigE Vision."""
        return [await self.read_register(a) for a in addresses]

    async def write_register(self, address: int, value: int) -> None:
        await self.request(GvcpCommand.WRITEREG, encode_writereg([(address, value)]))

    async def write_registers(self, pairs: Iterable[tuple[int, int]]) -> None:
        for address, value in pairs:
            await self.write_register(address, value)

    async def read_memory(self, address: int, length: int) -> bytes:
        """Read ``length`` bytes at a 4-byte aligned address (split into READMEM blocks)."""
        out = bytearray()
        while len(out) < length:
            want = min(READMEM_MAX_BYTES, length - len(out))
            count = (want + 3) & ~3
            addr = address + len(out)
            ack = await self.request(GvcpCommand.READMEM, encode_readmem(addr, count))
            out += decode_readmem_ack(ack.payload, addr, count)[:want]
        return bytes(out)

    async def write_memory(self, address: int, data: bytes) -> None:
        for off in range(0, len(data), READMEM_MAX_BYTES):
            chunk = data[off : off + READMEM_MAX_BYTES]
            await self.request(GvcpCommand.WRITEMEM, encode_writemem(address + off, chunk))

    async def read_string(self, address: int, length: int) -> str:
        return (await self.read_memory(address, length)).split(b"\0", 1)[0].decode("latin-1")

    # -- control channel privilege ----------------------------------------------------------
    async def take_control(self, *, exclusive: bool = False) -> None:
        """Acquire control (or exclusive) access; a device held by another host refuses."""
        try:
            await self.write_register(Bootstrap.CCP, CCP_EXCLUSIVE if exclusive else CCP_CONTROL)
        except GvcpStatusError as exc:
            raise GvcpStatusError(
                "take control", exc.status, f"{self.device_ip} is controlled by another host"
            ) from exc

    async def release_control(self) -> None:
        await self.write_register(Bootstrap.CCP, 0)

    async def has_control(self) -> bool:
        """Read CCP (this is also the heartbeat): True while this client holds privilege."""
        return bool((await self.read_register(Bootstrap.CCP)) & (CCP_CONTROL | CCP_EXCLUSIVE))


class GvcpPort:
    """GenICam register port over a GVCP client."""

    def __init__(self, client: GvcpClient) -> None:
        self.client = client

    async def read(self, address: int, length: int) -> bytes:
        if length == 4 and address % 4 == 0:
            return struct.pack(">I", await self.client.read_register(address))
        start = address & ~3
        end = (address + length + 3) & ~3
        data = await self.client.read_memory(start, end - start)
        return data[address - start : address - start + length]

    async def write(self, address: int, data: bytes) -> None:
        if len(data) == 4 and address % 4 == 0:
            await self.client.write_register(address, struct.unpack(">I", data)[0])
            return
        start = address & ~3
        end = (address + len(data) + 3) & ~3
        if start != address or end != address + len(data):
            block = bytearray(await self.client.read_memory(start, end - start))
            block[address - start : address - start + len(data)] = data
            data = bytes(block)
        await self.client.write_memory(start, data)


class _DiscoveryEndpoint(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.found: dict[tuple[str, str], DeviceInfo] = {}
        self.malformed = 0

    def datagram_received(self, data: bytes, addr: tuple[str | object, ...]) -> None:
        try:
            ack = decode_ack(data)
            if ack.answer != GvcpCommand.DISCOVERY_ACK or ack.status != GvcpStatus.SUCCESS:
                return
            info = decode_discovery_ack(ack.payload)
        except GvcpProtocolError:
            self.malformed += 1
            return
        src = str(addr[0])
        if info.ip != src:  # answer where it can be reached (loopback, misconfigured subnets)
            info = dataclasses.replace(info, ip=src)
        self.found[(info.ip, info.serial)] = info

    def error_received(self, exc: Exception) -> None:  # unreachable targets: nothing found
        pass


async def discover(
    addresses: Sequence[str] = ("255.255.255.255",),
    *,
    local_ip: str = "0.0.0.0",
    port: int = GVCP_PORT,
    timeout_s: float = 0.5,
) -> list[DeviceInfo]:
    """Send DISCOVERY to each address (broadcast or unicast) and collect the answers."""
    if timeout_s <= 0:
        raise ValueError(f"discovery timeout_s must be > 0, got {timeout_s}")
    loop = asyncio.get_running_loop()
    transport, proto = await loop.create_datagram_endpoint(
        _DiscoveryEndpoint, local_addr=(local_ip, 0), allow_broadcast=True
    )
    try:
        packet = encode_command(
            GvcpCommand.DISCOVERY, 1, flags=FLAG_ACK_REQUIRED | FLAG_DISCOVERY_BROADCAST_ACK
        )
        for address in addresses:
            with contextlib.suppress(OSError):  # e.g. no route for a broadcast address
                transport.sendto(packet, (address, port))
        await asyncio.sleep(timeout_s)
    finally:
        transport.close()
    return sorted(proto.found.values(), key=lambda d: (d.ip, d.serial))

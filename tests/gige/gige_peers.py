"""Test peers for the GigE tests: real ``arv-fake-gv-camera-0.8`` processes, a synthetic source."""

from __future__ import annotations

import array
import asyncio
import fcntl
import socket
import struct
import subprocess
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path

import numpy as np

from usm_autonomy.drivers.gige.camera import CameraFrame, CameraLost

__all__ = [
    "FAKE_CAMERA",
    "FakeCamera",
    "SyntheticCamera",
    "second_loopback_ipv4",
    "drop_second_loopback",
    "loopback_packet_bytes",
]

FAKE_CAMERA = "arv-fake-gv-camera-0.8"
_SIOCGIFADDR = 0x8915


def _answers(ip: str, timeout_s: float) -> bool:
    """True once the device at ``ip`` acknowledges a GVCP READREG of the version register."""
    deadline = time.monotonic() + timeout_s
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(0.05)
        while time.monotonic() < deadline:
            try:
                s.sendto(struct.pack(">BBHHHI", 0x42, 1, 0x80, 4, 1, 0), (ip, 3956))
                data = s.recv(64)
                if len(data) >= 8 and struct.unpack_from(">H", data, 2)[0] == 0x81:
                    return True
            except OSError:
                time.sleep(0.02)
    return False


class FakeCamera:
    """One ``arv-fake-gv-camera-0.8`` process serving GVCP on ``ip``:3956."""

    def __init__(self, binary: str, ip: str, serial: str, log_dir: Path) -> None:
        self.binary = binary
        self.ip = ip
        self.serial = serial
        self.log_path = log_dir / f"fake-{serial}.log"
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> FakeCamera:
        if self.proc is not None and self.proc.poll() is None:
            return self
        with open(self.log_path, "ab") as log:
            self.proc = subprocess.Popen(
                [self.binary, "-i", self.ip, "-s", self.serial],
                stdout=log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
            )
        if not _answers(self.ip, 5.0):
            self.kill()
            raise RuntimeError(
                f"{FAKE_CAMERA} on {self.ip} did not answer GVCP (is UDP {self.ip}:3956 taken?): "
                f"{self.log_path.read_text(errors='replace')[-500:]}"
            )
        return self

    def kill(self) -> None:
        """SIGKILL: the camera vanishes without a word, like a cut cable or a dead camera."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        self.proc = None


def loopback_packet_bytes() -> int:
    """GVSP packet size for the loopback tests: the rig's 1400 B when this host lets a socket
    buffer a whole frame burst (root, or net.core.rmem_max >= 1 MiB), else 16 KiB packets.

    The fake camera sends a frame as one burst at memory speed; with Debian's default
    rmem_max (208 KiB) and 1400 B packets most frames would lose packets in the kernel.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.setsockopt(socket.SOL_SOCKET, getattr(socket, "SO_RCVBUFFORCE", 33), 8 << 20)
        except OSError:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        got = s.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) // 2
    return 1400 if got >= 1 << 20 else 16384


SECOND_LOOPBACK = "127.0.0.2"


def second_loopback_ipv4() -> str | None:
    """A second loopback-range address for a second fake camera, or None.

    ``arv-fake-gv-camera`` binds only to an address an interface carries, and ``lo`` carries
    just 127.0.0.1, so as root we add 127.0.0.2/8 to ``lo`` (removed again by
    ``drop_second_loopback``). Traffic stays on loopback: no other address is ever used.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        req = array.array("B", struct.pack("256s", b"lo"))
        try:
            fcntl.ioctl(s.fileno(), _SIOCGIFADDR, req)
        except OSError:
            return None
    try:
        out = subprocess.run(["ip", "-4", "addr", "show", "dev", "lo"], capture_output=True,
                             text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    if f"inet {SECOND_LOOPBACK}/" in out:
        return SECOND_LOOPBACK
    added = subprocess.run(["ip", "addr", "add", f"{SECOND_LOOPBACK}/8", "dev", "lo"],
                           capture_output=True)
    return SECOND_LOOPBACK if added.returncode == 0 else None


def drop_second_loopback() -> None:
    subprocess.run(["ip", "addr", "del", f"{SECOND_LOOPBACK}/8", "dev", "lo"],
                   capture_output=True)


class SyntheticCamera:
    """A software-triggered ``CameraSource`` with a switch to make it fall silent.

    Each ``trigger`` yields one frame (block ids count triggers, like a real camera); while
    ``silent`` the camera neither streams nor starts, as if unplugged; while ``stalled`` it
    exposes (block ids advance) but delivers nothing, as if its host stalled.
    """

    def __init__(self, name: str, clock_ns: Callable[[], int], shape: tuple[int, int]) -> None:
        self.name = name
        self.clock_ns = clock_ns
        self.shape = shape
        self.silent = False
        self.stalled = False
        self.starts = 0
        self._running = False
        self._block = 0
        self._delivered = 0
        self._session = 0
        self._queue: deque[CameraFrame] = deque(maxlen=4)
        self._event = asyncio.Event()

    async def start(self) -> None:
        await asyncio.sleep(0)
        if self.silent:
            raise CameraLost(f"{self.name}: no answer")
        self._running = True
        self._block = 0
        self._delivered = 0
        self._session += 1
        self.starts += 1

    async def stop(self) -> None:
        self._running = False
        self._event.set()

    async def trigger(self) -> None:
        if not self._running or self.silent:
            return
        self._block += 1
        if self.stalled:
            return
        img = np.full(self.shape, self._block % 256, dtype=np.uint8)
        now = self.clock_ns()
        dropped = self._block - self._delivered - 1
        self._delivered = self._block
        self._queue.append(
            CameraFrame(
                self.name,
                self._block,
                self._block,
                now,
                now,
                img,
                dropped_before=dropped,
                session=self._session,
            )
        )
        self._event.set()

    async def next_frame(self) -> CameraFrame:
        while True:
            if self._queue:
                return self._queue.popleft()
            if not self._running:
                raise CameraLost(f"{self.name}: stopped")
            self._event.clear()
            await self._event.wait()

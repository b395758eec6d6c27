"""GVSP receiver: one UDP socket and one thread per camera, frames handed to a callback.

Per-packet work stays off the event loop: the thread does ``recv_into`` (which releases the
GIL while it waits) and feeds ``FrameAssembler``; only whole frames cross to the loop, through
the ``on_frame`` callback (the camera wraps it in ``loop.call_soon_threadsafe``). A camera
sends each frame as a back-to-back burst, so the socket receive buffer must hold a whole frame
or packets are dropped by the kernel: the receiver asks for ``rcvbuf_bytes`` (with
SO_RCVBUFFORCE when allowed, else capped by ``net.core.rmem_max``) and reports what it got.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import threading
import time
from collections.abc import Callable

from usm_autonomy.drivers.gige.gvsp import AssembledFrame, AssemblerStats, FrameAssembler

__all__ = ["GvspReceiver"]

_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
_MAX_DATAGRAM = 65536
log = logging.getLogger("usm_autonomy.drivers.gige")


class GvspReceiver:
    """Receive one GVSP stream channel on ``bind_ip`` (port chosen by the OS)."""

    def __init__(
        self,
        bind_ip: str,
        packet_data_bytes: int,
        on_frame: Callable[[AssembledFrame], None],
        *,
        rcvbuf_bytes: int = 8 << 20,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        name: str = "gvsp",
    ) -> None:
        self._assembler = FrameAssembler(packet_data_bytes)
        self._on_frame = on_frame
        self._clock_ns = clock_ns
        self.name = name
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, _SO_RCVBUFFORCE, rcvbuf_bytes)
        except OSError:  # not privileged: the kernel caps the request at rmem_max
            with contextlib.suppress(OSError):
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
        # Linux reports the doubled value (bookkeeping overhead included)
        self.rcvbuf_bytes = self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) // 2
        try:
            self._sock.bind((bind_ip, 0))
        except OSError:
            self._sock.close()
            raise
        self._sock.settimeout(0.25)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.callback_errors = 0

    @property
    def port(self) -> int:
        return int(self._sock.getsockname()[1])

    @property
    def address(self) -> tuple[str, int]:
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def stats(self) -> AssemblerStats:
        return self._assembler.stats

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError(f"{self.name}: receiver already started")
        self._thread = threading.Thread(target=self._run, name=f"gvsp-{self.name}", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 1.0) -> None:
        """Stop the thread and close the socket (blocks up to ``timeout_s``: call off-loop)."""
        self._stop.set()
        if self._thread is not None and self._thread.is_alive():
            host, port = self.address
            wake_to = ("127.0.0.1" if host == "0.0.0.0" else host, port)
            with (
                contextlib.suppress(OSError),
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s,
            ):
                s.sendto(b"", wake_to)  # wake the blocked recv_into
            self._thread.join(timeout_s)
        self._sock.close()

    def _run(self) -> None:
        buf = bytearray(_MAX_DATAGRAM)
        mv = memoryview(buf)
        sock = self._sock
        push = self._assembler.push
        clock_ns = self._clock_ns
        stop = self._stop
        while not stop.is_set():
            try:
                n = sock.recv_into(buf)
            except TimeoutError:
                continue
            except OSError as exc:
                if not stop.is_set():
                    log.warning("%s: stream socket failed: %s", self.name, exc)
                break
            if stop.is_set():
                break
            for frame in push(mv[:n], clock_ns()):
                try:
                    self._on_frame(frame)
                except Exception:  # a consumer bug must not kill the stream thread
                    self.callback_errors += 1
                    log.exception("%s: frame callback failed", self.name)

"""The byte streams a swarm link can be (``link.endpoint``), opened and kept open.

    open_line(endpoint)  a serial device (raw 8N1 at its baud, held exclusively: a device another process
                         holds is ``busy``), a TCP server (loopback unless told; ``:wait`` holds the open
                         until its peer connects; a newer peer replaces the last) or a TCP client
                         (connecting again whenever the connection is lost); UDP received on a port
                         and answered to its sender (``udpin``: a real vehicle's MAVLink)

Each is a ``Line``: ``fds`` to wait on, ``read`` and ``write`` that never block, ``poll`` to accept or
reconnect.  Errors opening one are TransportError, one line naming the endpoint.
"""

from __future__ import annotations

import errno
import fcntl
import os
import select
import socket
import termios
import time
import tty
from collections.abc import Callable

from link.endpoint import Endpoint
from link.transport import TransportError

__all__ = [
    "Line",
    "SerialLine",
    "TcpServerLine",
    "TcpClientLine",
    "UdpInLine",
    "open_line",
    "open_exclusive",
    "probe_serial",
    "bind_socket",
    "READ_BYTES",
    "WAIT_TIMEOUT_S",
    "RECONNECT_S",
]

READ_BYTES = 65_536  # one read: what a line can have waiting between two steps, many times over
WAIT_TIMEOUT_S = 60.0  # tcp:...:wait gives up on its peer after this long
RECONNECT_S = 0.5  # a TCP client tries its server again this often


class Line:
    """An open byte stream: ``fds`` to wait on, ``read`` (b"" when nothing waits), ``write`` (the bytes
    taken; 0 while nothing is connected or the kernel's buffer is full).  ``connected``: a peer is there."""

    def __init__(self, endpoint: Endpoint):
        self.endpoint = endpoint
        self.fd: int | None = None
        self.reconnects = 0  # a peer lost and found again (TCP)

    @property
    def fds(self) -> list[int]:
        return [] if self.fd is None else [self.fd]

    @property
    def connected(self) -> bool:
        return self.fd is not None

    def read(self) -> bytes:
        if self.fd is None:
            return b""
        try:
            data = os.read(self.fd, READ_BYTES)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as e:
            if e.errno == errno.EIO:  # a pty whose other side is not open (yet, or any more)
                return b""
            self._lost()
            return b""
        if not data:
            self._lost()
        return data

    def write(self, data: bytes) -> int:
        if self.fd is None:
            return 0
        try:
            return os.write(self.fd, data)
        except (BlockingIOError, InterruptedError):
            return 0
        except OSError as e:
            if e.errno == errno.EIO:
                return 0
            self._lost()
            return 0

    def _lost(self) -> None:
        """The peer went away (TCP): wait for the next (``poll`` finds it)."""

    def poll(self) -> None:
        """Accept or reconnect, if this kind of line does."""

    def close(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def open_exclusive(dev: str) -> int:
    """``dev`` opened read-write, non-blocking, not as a controlling tty, and locked (flock, as pyserial's
    exclusive=True); TransportError in one line if it is missing, busy, or not a tty."""
    try:
        fd = os.open(dev, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise TransportError(
            f"serial device {dev} does not exist (is the radio plugged in, or `swarm-emu radio` running?)"
        ) from None
    except OSError as e:
        why = (
            "is busy (another process has it open exclusively)"
            if e.errno == errno.EBUSY
            else f"cannot be opened ({e.strerror})"
        )
        raise TransportError(f"serial device {dev} {why}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise TransportError(f"serial device {dev} is busy (another process holds its lock)") from None
    if not os.isatty(fd):
        os.close(fd)
        raise TransportError(f"{dev} is not a serial device (not a tty)")
    return fd


def probe_serial(dev: str) -> None:
    """Whether ``dev`` could be opened as a line now (``open_exclusive``), without keeping it."""
    os.close(open_exclusive(dev))  # (the lock goes with it)


def bind_socket(kind: int, host: str, port: int, what: str) -> socket.socket:
    """A socket of ``kind`` bound to host:port (TCP: listening, SO_REUSEADDR for TIME_WAIT only: a live
    listener still refuses), non-blocking; TransportError naming ``what`` if the port is in use."""
    s = socket.socket(socket.AF_INET, kind)
    try:
        if kind == socket.SOCK_STREAM:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((host, port))
        if kind == socket.SOCK_STREAM:
            s.listen(1)
    except OSError as e:
        s.close()
        why = "is in use" if e.errno == errno.EADDRINUSE else f"cannot be bound ({e.strerror})"
        proto = "TCP" if kind == socket.SOCK_STREAM else "UDP"
        raise TransportError(f"{proto} port {host}:{port} ({what}) {why}") from None
    s.setblocking(False)
    return s


class SerialLine(Line):
    """A serial device, raw 8N1 at its baud, held exclusively (flock, as pyserial's exclusive=True, and
    TIOCEXCL): a second opener is told it is busy."""

    def __init__(self, endpoint: Endpoint):
        super().__init__(endpoint)
        dev, baud = endpoint.serial()
        speed = getattr(termios, f"B{baud}", None)
        if speed is None:
            raise TransportError(
                f"serial:{dev}:{baud}: {baud} is not a baud rate this system's serial driver takes "
                "(e.g. 9600, 57600, 115200, 230400, 460800, 921600)"
            )
        fd = open_exclusive(dev)
        try:
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            attrs[4] = attrs[5] = speed  # ispeed, ospeed
            attrs[2] = (attrs[2] | termios.CLOCAL | termios.CREAD) & ~termios.CRTSCTS
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
            fcntl.ioctl(fd, termios.TIOCEXCL)
        except OSError as e:
            os.close(fd)
            raise TransportError(f"serial device {dev}: cannot be set to raw {baud} baud ({e.strerror})") from None
        self.fd = fd


class TcpServerLine(Line):
    """A TCP server on host:port: one peer at a time (a newer one replaces it).  ``wait``: the open holds
    until the first peer connects."""

    def __init__(self, endpoint: Endpoint, stop: Callable[[], bool] = lambda: False):
        super().__init__(endpoint)
        self.listener = s = bind_socket(socket.SOCK_STREAM, *endpoint.addr(), f"swarm link {endpoint}")
        self._conn: socket.socket | None = None
        if endpoint.wait:
            give_up = time.monotonic() + WAIT_TIMEOUT_S
            while self._conn is None:
                if stop() or time.monotonic() > give_up:
                    self.close()
                    raise TransportError(f"swarm link {endpoint}: no peer connected within {WAIT_TIMEOUT_S:g} s")
                select.select([s], [], [], 0.2)
                self.poll()

    @property
    def fds(self) -> list[int]:
        return [self.listener.fileno()] + ([] if self.fd is None else [self.fd])

    def poll(self) -> None:
        try:
            conn, _ = self.listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return
        if self._conn is not None:
            self.reconnects += 1
            self._conn.close()
        _stream_socket(conn)
        self._conn, self.fd = conn, conn.fileno()

    def _lost(self) -> None:
        if self._conn is not None:
            self._conn.close()
        self._conn, self.fd = None, None

    def close(self) -> None:
        self._lost()
        self.listener.close()


class TcpClientLine(Line):
    """A TCP client of host:port, connecting again (every RECONNECT_S) whenever the connection is lost."""

    def __init__(self, endpoint: Endpoint):
        super().__init__(endpoint)
        self._sock: socket.socket | None = None
        self._next_try = 0.0
        self._pending: socket.socket | None = None
        self.poll()

    @property
    def fds(self) -> list[int]:
        # (a connect in progress is waited on too: it becomes readable when refused)
        return [x.fileno() for x in (self._sock, self._pending) if x is not None]

    def poll(self) -> None:
        if self._sock is not None:
            return
        if self._pending is not None:
            err = self._pending.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if err == 0:
                try:
                    self._pending.getpeername()
                except OSError:
                    return  # still connecting
                self._sock, self._pending = self._pending, None
                self.fd = self._sock.fileno()
                return
            self._pending.close()
            self._pending = None
        now = time.monotonic()
        if now < self._next_try:
            return
        self._next_try = now + RECONNECT_S
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        _stream_socket(s)
        err = s.connect_ex((self.endpoint.host, self.endpoint.port))
        if err in (0, errno.EINPROGRESS):
            self._pending = s
            if err == 0:
                self.poll()
        else:
            s.close()

    def _lost(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self.reconnects += 1
        self._sock, self.fd = None, None

    def close(self) -> None:
        self._lost()
        if self._pending is not None:
            self._pending.close()
            self._pending = None


class UdpInLine(Line):
    """UDP received on host:port (a vehicle's ``udpclient:`` sends there), written back to whoever sent
    last: a datagram read is what ``read`` returns, frames back to back as a stream's would be."""

    def __init__(self, endpoint: Endpoint):
        super().__init__(endpoint)
        self._sock = s = bind_socket(socket.SOCK_DGRAM, *endpoint.addr(), str(endpoint))
        self.fd = s.fileno()
        self.peer: tuple[str, int] | None = None

    @property
    def connected(self) -> bool:
        return self.peer is not None

    def read(self) -> bytes:
        try:
            data, addr = self._sock.recvfrom(READ_BYTES)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            return b""
        if self.peer != addr:
            self.reconnects += self.peer is not None
            self.peer = addr
        return data

    def write(self, data: bytes) -> int:
        if self.peer is None:
            return 0
        try:
            return self._sock.sendto(data, self.peer)
        except OSError:
            return 0

    def close(self) -> None:
        self._sock.close()
        self.fd = None


def _stream_socket(s: socket.socket) -> None:
    s.setblocking(False)
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # a frame goes when the pacer says, not batched


def open_line(endpoint: Endpoint, stop: Callable[[], bool] = lambda: False) -> Line:
    """The stream of ``endpoint`` opened (TransportError, one line, if it cannot be)."""
    if endpoint.kind == "serial":
        return SerialLine(endpoint)
    if endpoint.kind == "tcp":
        return TcpServerLine(endpoint, stop)
    if endpoint.kind == "tcpclient":
        return TcpClientLine(endpoint)
    if endpoint.kind == "udpin":
        return UdpInLine(endpoint)
    raise TransportError(f"swarm link {endpoint}: {endpoint.kind} is not a byte stream (serial, tcp, tcpclient)")

"""A vehicle's swarm link on a byte stream: a serial line (a telemetry radio), a TCP server or client (a
modem's socket), as ArduPilot SITL's ``--serialN`` ports are (``link.endpoint``).

    open_line(endpoint)  the stream, opened (link/lines.py): a serial device, a TCP server or client
    StreamTransport      a Transport whose frame key goes out on the line, paced (``link.pacing.Pacer``),
                         and whose frames come from it (``link.stream.FrameStream``); everything else on
                         its control transport (the run's clock and status stay on Zenoh), as UdpTransport

A stream carries no sender address: every frame on it is filed under the key of the sysid it claims
(a radio network, a modem, a router on the far end forwards everyone's), so only message signing tells
a forgery, as for a comms stack under test over UDP.  Frames of systems outside the swarm are counted
and dropped, except a radio's RADIO_STATUS (message 109), which the pacer takes to back off.  With
``stamp``, each member's frame is kept with the time of the read that completed it (ns of the wall
clock: a stream has no kernel receive time per frame) for measuring what is on the far end.

A service thread of its own (``start``) waits on the line: it reads as bytes come (so a read's time is
when they came, not the vehicle's next step), accepts and reconnects, and writes each queued frame
the moment the pacer allows (so the line is kept busy between steps).  The vehicle's loop only takes
the bytes read (``drain``) and offers frames (``put``).
"""

from __future__ import annotations

import collections
import os
import select
import threading
import time
from collections.abc import Callable

from link.endpoint import Endpoint
from link.lines import READ_BYTES, Line, open_line
from link.pacing import Pacer, bytes_per_s
from link.stream import FrameStream
from link.transport import POLLED_CAPACITY, UNCHECKED, Keys, Polled, Transport, TransportError

__all__ = ["open_line", "Line", "StreamTransport", "line_bytes_per_s", "RADIO_STATUS_ID"]

RADIO_STATUS_ID = 109  # MAVLink common: a radio's buffer and signal, as SiK sends it


class StreamTransport(Transport):
    """A vehicle's swarm link on a byte stream (see the module docstring).  ``put`` on ``frames_key``
    offers the frame to the pacer, which writes it when the line can take it; ``drain`` writes what is due
    and returns the frames read, as (payload, claimed sysid)."""

    def __init__(
        self,
        line: Line,
        *,
        frames_key: str,
        key_of: Callable[[int], str],
        members: set[int],
        control: Transport | None,
        pacer: Pacer,
        stamp: bool = False,
        radio_status: bool = True,
        crc_extra: Callable[[int], int | None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.line, self.frames_key, self.control, self.pacer = line, frames_key, control, pacer
        self._key = {v: key_of(v) for v in members}
        self._key[UNCHECKED] = ""  # (nothing on a stream is filed unchecked: it has no sender addresses)
        self._is_member = [v in members for v in range(256)]
        self.frames = FrameStream(crc_extra)
        self.radio_status = radio_status
        self.arrivals: list[tuple[int, bytes]] | None = [] if stamp else None
        self._out = b""  # bytes of a frame the kernel took only part of
        # called with each frame as it goes on the line (the vehicle's tlog: what was sent, and when; a frame
        # its queue dropped was never sent)
        self.on_written: Callable[[bytes], None] | None = None
        self._clock = clock
        self._lock = threading.Lock()  # the pacer and the line's send side: the loop's put, the service thread
        self._chunks: collections.deque[tuple[int, bytes]] = collections.deque()  # (read time ns, bytes) read
        self._wake_r, self._wake_w = os.pipe()  # the service thread's "bytes came" (what DrainPolled waits on)
        for fd in (self._wake_r, self._wake_w):
            os.set_blocking(fd, False)
        self._thread: threading.Thread | None = None
        self.received = 0
        self.not_member = 0  # whole frames of systems outside the swarm (dropped)
        self.send_errors = 0  # frames offered while no peer was connected (dropped)
        self.side_dropped = 0
        self.closed = False

    @property
    def _socks(self) -> list[int]:
        return [self._wake_r] if self._thread is not None else self.line.fds

    def start(self) -> "StreamTransport":
        """Start the service thread (see the module docstring); without it, ``drain`` reads and writes itself."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._serve, name="stream-line", daemon=True)
            self._thread.start()
        return self

    def _serve(self) -> None:
        line, lock, pacer, chunks = self.line, self._lock, self.pacer, self._chunks
        while not self.closed:
            with lock:
                line.poll()
                self._pump()
                busy = bool(self._out)
                wait = 0.2 if not pacer.queued or busy else min(0.2, max(0.0, pacer.next_s - self._clock()))
                fds = line.fds
            try:
                readable, writable, _ = select.select(fds, [line.fd] if busy and line.fd is not None else [], [], wait)
            except (OSError, ValueError):  # the line closed under us
                if self.closed:
                    return
                time.sleep(0.01)
                continue
            if readable:
                with lock:
                    line.poll()  # (a listener's new peer)
                    got = False
                    while line.fd is not None and line.fd in readable:
                        data = line.read()
                        if not data:
                            break
                        chunks.append((time.time_ns(), data))
                        got = True
                        if len(data) < READ_BYTES:
                            break
                if got:
                    try:
                        os.write(self._wake_w, b"!")
                    except BlockingIOError:
                        pass
                else:  # readable with nothing to read: a pty whose far side is gone (EIO), a peer's hang-up
                    time.sleep(0.01)
            elif not fds:
                time.sleep(0.01)

    def _control(self) -> Transport:
        """The transport of everything but frames (set once it is open: ``control``)."""
        if self.control is None:
            raise TransportError("the stream transport's control transport is not set")
        return self.control

    # -- sending ------------------------------------------------------------------------------
    def put(self, key: str, data: bytes) -> None:
        if key != self.frames_key:
            self._control().put(key, data)
            return
        with self._lock:
            self.line.poll()
            if not self.line.connected:
                self.send_errors += 1
                return
            self.pacer.offer(data, self._clock())
            self._pump()

    def pump(self) -> None:
        """Write what the pacer says is due, as far as the kernel takes it (the rest at the next call)."""
        with self._lock:
            self._pump()

    def _pump(self) -> None:
        line = self.line
        if self._out:
            n = line.write(self._out)
            self._out = self._out[n:]
            if self._out:
                return
        if not line.connected:
            return
        written = self.on_written
        for frame in self.pacer.due(self._clock()):
            n = line.write(frame)
            if written is not None and n:
                written(frame)
            if n < len(frame):
                self._out = frame[n:]
                return  # (the kernel's buffer is full: the next call writes the rest first)

    def prepare(self, key: str) -> None:
        if key != self.frames_key and self.control is not None:
            self.control.prepare(key)

    # -- receiving ----------------------------------------------------------------------------
    def _read(self) -> list[tuple[int, bytes]]:
        """The bytes read since the last call, with their read times: the service thread's, or read now."""
        if self._thread is not None:
            try:
                while os.read(self._wake_r, 4096):
                    pass
            except BlockingIOError:
                pass
            chunks, out = self._chunks, []
            while chunks:
                out.append(chunks.popleft())
            return out
        with self._lock:
            self.line.poll()
            self._pump()
            out = []
            while True:
                data = self.line.read()
                if not data:
                    break
                out.append((time.time_ns(), data))
                if len(data) < READ_BYTES:
                    break
            return out

    def drain(self) -> list[tuple[bytes, int]]:
        """The member frames completed by what the line brought, as (frame, claimed sysid)."""
        out: list[tuple[bytes, int]] = []
        member, arrivals = self._is_member, self.arrivals
        for t_ns, data in self._read():
            for f in self.frames.feed(data):
                self.received += 1
                v2 = f[0] == 0xFD
                if ((f[7] | f[8] << 8 | f[9] << 16) if v2 else f[5]) == RADIO_STATUS_ID:  # (the radio's, whatever
                    if self.radio_status:  # its sysid: no vehicle's)
                        with self._lock:
                            self.pacer.on_radio_status(_txbuf(f))
                    continue
                s = f[5] if v2 else f[3]
                if member[s]:
                    out.append((f, s))
                    if arrivals is not None:
                        arrivals.append((t_ns, f))
                else:
                    self.not_member += 1
        return out

    def take_arrivals(self) -> list[tuple[int, bytes]]:
        out, self.arrivals = self.arrivals, []
        return out or []

    def take_side(self, drain: bool = False) -> list:
        return []  # (a ground station is on the vehicle's UDP port, never on its swarm link)

    def line_counts(self) -> dict:
        """What the line did: the pacer's counts, the framing's, reconnects."""
        c = self.pacer.counts
        return {
            "endpoint": str(self.line.endpoint),
            "offered": c.offered,
            "sent": c.sent,
            "queue_dropped": c.dropped,
            "bytes_sent": c.bytes_sent,
            "radio_status": c.radio_status,
            "slowdown_max_ms": c.slowdown_max_ms,
            "not_connected": self.send_errors,
            "frames_in": self.frames.frames,
            "bad_frame": self.frames.bad_frames,
            "noise_bytes": self.frames.noise_bytes,
            "not_member": self.not_member,
            "reconnects": self.line.reconnects,
        }

    def subscribe(self, key_expr: str, callback: Callable[[str, bytes], None]) -> None:
        if key_expr.endswith("/mavlink"):
            raise TransportError("a stream transport is polled (subscribe_polled), not called back")
        from link.polled import without_frames

        self._control().subscribe(key_expr, without_frames(callback))

    def subscribe_polled(self, key_expr: str, capacity: int = POLLED_CAPACITY) -> Polled:
        from link.polled import DrainPolled

        return DrainPolled(self, key_expr, capacity)

    def subscribe_run(self, keys: Keys, capacity: int = POLLED_CAPACITY) -> Polled:
        from link.polled import DrainPolled

        return DrainPolled(self, keys.all_frames, capacity, control_keys=(keys.clock, keys.control))

    def close(self) -> None:
        if self.closed:
            return
        self.pump()
        self.closed = True
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        with self._lock:
            self.line.close()
        for fd in (self._wake_r, self._wake_w):
            os.close(fd)


def _txbuf(frame: bytes) -> int:
    """RADIO_STATUS's txbuf (free transmit buffer, %): payload byte 6 (rxerrors u16, fixed u16, rssi, remrssi,
    txbuf, noise, remnoise); 0 if the payload stops before it (MAVLink 2 drops trailing zero bytes)."""
    payload = frame[10 : 10 + frame[1]] if frame[0] == 0xFD else frame[6 : 6 + frame[1]]
    return payload[6] if len(payload) > 6 else 0


def line_bytes_per_s(endpoint: Endpoint, given: float | None) -> float:
    """What the line carries: ``given`` (a modem's rate), else a serial line's baud (8N1), else unpaced."""
    if given is not None:
        return given
    if endpoint.kind == "serial":
        return bytes_per_s(endpoint.serial()[1])
    return float("inf")

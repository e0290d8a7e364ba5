"""A byte stream's send side held to what the line carries: a serial radio, a modem's TCP socket.

    Pacer(bytes_per_s, queue_frames, tx_rate_hz)
        offer(frame, now_s)   a frame to send (a full queue drops its oldest: the newest state matters)
        due(now_s)            the frames to write now: the line idle (the last frame's bytes gone at the
                              line's rate) and the send interval passed
        on_radio_status(txbuf)  a radio's free buffer (%), as SiK reports it in RADIO_STATUS: backs off
                              as ArduPilot's GCS_MAVLINK::handle_radio_status does
    load_line(...)            the line printed at start and kept in the summary when the offered load is
                              more than the line carries

A 57,600-baud radio carries 5,760 bytes a second (8N1: ten bits a byte), about 23 ODOMETRY frames of 245
bytes; seven vehicles at 50 Hz offer some 86,000.  Written unpaced, the frames would wait in the radio's
buffer for seconds; paced, each is sent when the line can take it, and what cannot be sent is dropped
here, counted, rather than aged there.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

__all__ = ["Pacer", "PacerCounts", "bytes_per_s", "load_line", "SLOWDOWN_MAX_MS", "POLL_SLACK_S"]

SLOWDOWN_MAX_MS = 2000  # ArduPilot stops adding to its stream slowdown here
POLL_SLACK_S = 0.005  # how late a poll may come and still keep the line busy (a frame in the driver's buffer)


def bytes_per_s(baud: int, bits_per_byte: int = 10) -> float:
    """What a serial line at ``baud`` carries (8N1: a start, eight data and a stop bit a byte)."""
    return baud / bits_per_byte


@dataclass
class PacerCounts:
    offered: int = 0
    sent: int = 0
    dropped: int = 0  # oldest frames pushed out of a full queue
    bytes_sent: int = 0
    radio_status: int = 0  # RADIO_STATUS reports taken
    slowdown_max_ms: int = 0


@dataclass
class Pacer:
    """Frames offered at any rate, written no faster than the line and ``tx_rate_hz`` allow."""

    bytes_per_s: float
    queue_frames: int = 4
    tx_rate_hz: float | None = None  # None: as often as the line is idle
    counts: PacerCounts = field(default_factory=PacerCounts)
    slowdown_ms: int = 0
    _queue: deque = field(default_factory=deque)
    _line_free_s: float = float("-inf")
    _next_s: float = float("-inf")

    def __post_init__(self) -> None:
        if not self.bytes_per_s > 0:
            raise ValueError(f"bytes_per_s: {self.bytes_per_s!r}: must be > 0")
        if self.queue_frames < 1:
            raise ValueError(f"queue_frames: {self.queue_frames!r}: must be >= 1")
        if self.tx_rate_hz is not None and not self.tx_rate_hz > 0:
            raise ValueError(f"tx_rate_hz: {self.tx_rate_hz!r}: must be > 0")

    @property
    def queued(self) -> int:
        return len(self._queue)

    @property
    def interval_s(self) -> float:
        """The time between two sends: the rate's period (0 unpaced) plus the radio's slowdown."""
        return (1.0 / self.tx_rate_hz if self.tx_rate_hz else 0.0) + self.slowdown_ms / 1000.0

    @property
    def next_s(self) -> float:
        """When the next frame may go (the line idle and the interval passed)."""
        return max(self._line_free_s, self._next_s)

    def offer(self, frame: bytes, now_s: float) -> None:
        self.counts.offered += 1
        if len(self._queue) >= self.queue_frames:
            self._queue.popleft()
            self.counts.dropped += 1
        self._queue.append(frame)

    def due(self, now_s: float) -> list[bytes]:
        """The frames to write at ``now_s`` (at most one a call per interval; none while the line is busy)."""
        out = []
        while self._queue and now_s >= self._line_free_s and now_s >= self._next_s:
            frame = self._queue.popleft()
            out.append(frame)
            # (a poll a little after the line fell idle still sends back to back: the driver's buffer held it)
            start = max(now_s - POLL_SLACK_S, self._line_free_s, self._next_s)
            self._line_free_s = start + len(frame) / self.bytes_per_s
            self._next_s = start + self.interval_s
            self.counts.sent += 1
            self.counts.bytes_sent += len(frame)
        return out

    def on_radio_status(self, txbuf_pct: int) -> None:
        """A radio's free transmit buffer in percent: ArduPilot's rule, its branches in its order (< 20: +60
        ms while under 2 s; < 50: +20; > 95: -40 while over 200 ms; > 90: -20, not below 0)."""
        self.counts.radio_status += 1
        s = self.slowdown_ms
        if txbuf_pct < 20 and s < SLOWDOWN_MAX_MS:
            s += 60
        elif txbuf_pct < 50 and s < SLOWDOWN_MAX_MS:
            s += 20
        elif txbuf_pct > 95 and s > 200:
            s -= 40
        elif txbuf_pct > 90 and s != 0:
            s = max(0, s - 20)
        self.slowdown_ms = s
        self.counts.slowdown_max_ms = max(self.counts.slowdown_max_ms, s)


def load_line(
    vehicles: int,
    rate_hz: float,
    frame_bytes: int,
    line_bytes_per_s: float,
    *,
    shared: bool = True,
    tx_rate_hz: float | None = None,
) -> str | None:
    """What a run says when its swarm offers a line more than it carries, or None when it fits.  ``shared``:
    one channel for all (a radio network, one talker at a time); else a line each."""
    per_vehicle = min(rate_hz, tx_rate_hz) if tx_rate_hz else rate_hz
    offered = (vehicles if shared else 1) * per_vehicle * frame_bytes
    if offered <= line_bytes_per_s:
        return None
    fits = line_bytes_per_s / frame_bytes / (vehicles if shared else 1)
    return (
        f"the swarm offers {offered:,.0f} B/s ({vehicles if shared else 1} x {per_vehicle:g} Hz x {frame_bytes} B) "
        f"to a line that carries {line_bytes_per_s:,.0f} B/s ({offered / line_bytes_per_s:.1f}x its capacity): "
        f"each vehicle gets about {fits:.1f} frames a second out, the rest is dropped at the sender and counted"
    )

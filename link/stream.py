"""MAVLink frames out of a byte stream: a serial radio, a TCP modem, anything that is not one frame a datagram.

    FrameStream().feed(data) -> [frame, ...]   the whole frames completed by ``data``, in order

A stream has no datagram boundaries: a read may end inside a frame, hold several, or carry noise (a radio's
garbage, a half frame from before a reconnect).  Each frame is found by its start byte (0xFD MAVLink 2,
0xFE MAVLink 1) and its header's length, and kept only if its CRC (with the message's CRC_EXTRA) checks;
otherwise one byte is skipped and the search goes on, so a frame that noise hid is still found, and is not
held back by a false start at the end of a read (a whole checked frame inside what it claims shows it false).  What it
skips is counted: ``noise_bytes`` (bytes in no frame) and ``bad_frames`` (candidates whose CRC or message id
failed).  The frames it hands on are whole MAVLink frames, for the same parser, checks and books as a
datagram's (a signature is left for the receiver's signing check, as on UDP).
"""

from __future__ import annotations

from typing import Callable

__all__ = ["FrameStream", "frame_size", "MAX_FRAME_BYTES"]

MAX_FRAME_BYTES = 280  # 10 header + 255 payload + 2 CRC + 13 signature
_V2, _V1 = 0xFD, 0xFE


def _default_crc_extra() -> Callable[[int], int | None]:
    from pymavlink.dialects.v20 import common as mavlink2

    table = {msgid: cls.crc_extra for msgid, cls in mavlink2.mavlink_map.items()}
    return table.get


def _x25(data: bytes, extra: int) -> int:
    from pymavlink.generator.mavcrc import x25crc  # (fastcrc's where installed)

    crc = x25crc(data)
    crc.accumulate(bytes([extra]))
    return crc.crc


def frame_size(buf: bytes | bytearray, i: int) -> int | None:
    """The length of the frame that starts at ``buf[i]`` by its header, 0 if that is no frame start, None
    if the header is not all there yet."""
    b = buf[i]
    if b == _V2:
        if len(buf) - i < 3:
            return None
        if buf[i + 2] & ~1:  # an incompat flag we do not know: not a frame (MAVLink 2 says drop it)
            return 0
        return 12 + buf[i + 1] + (13 if buf[i + 2] & 1 else 0)
    if b == _V1:
        if len(buf) - i < 2:
            return None
        return 8 + buf[i + 1]
    return 0


class FrameStream:
    """The frames of one byte stream, found across reads (see the module docstring)."""

    def __init__(self, crc_extra: Callable[[int], int | None] | None = None):
        self._crc_extra = crc_extra or _default_crc_extra()
        self._buf = bytearray()
        self.frames = 0
        self.noise_bytes = 0
        self.bad_frames = 0

    @property
    def pending(self) -> int:
        """Bytes held for a frame not yet complete."""
        return len(self._buf)

    def _valid(self, frame: bytes | bytearray) -> bool:
        v2 = frame[0] == _V2
        n = frame[1]
        msgid = (frame[7] | frame[8] << 8 | frame[9] << 16) if v2 else frame[5]
        extra = self._crc_extra(msgid)
        if extra is None:
            return False
        end = (10 if v2 else 6) + n
        return _x25(bytes(frame[1:end]), extra) == (frame[end] | frame[end + 1] << 8)

    def _whole_frame_after(self, buf: bytearray, i: int) -> bool:
        """A later start byte in ``buf`` begins a complete frame whose CRC checks.  Then the incomplete
        candidate at ``i`` is a false start (noise that looks like a header), and the frame it would
        swallow is not held back until the false length has arrived: the next read may be long in coming
        (a CRC and a message id matching inside a genuine frame's payload: about 1 in 65,536 x the share
        of known ids)."""
        n = len(buf)
        k = i + 1
        while k < n:
            k = min((j for j in (buf.find(_V2, k), buf.find(_V1, k)) if j >= 0), default=n)
            if k >= n:
                return False
            size = frame_size(buf, k)
            if size and n - k >= size and self._valid(buf[k : k + size]):
                return True
            k += 1
        return False

    def feed(self, data: bytes) -> list[bytes]:
        """The frames that ``data`` completes (with what earlier reads left), in stream order."""
        buf = self._buf
        buf += data
        out: list[bytes] = []
        i, n = 0, len(buf)
        while i < n:
            b = buf[i]
            if b != _V2 and b != _V1:
                j = min((k for k in (buf.find(_V2, i), buf.find(_V1, i)) if k >= 0), default=n)
                self.noise_bytes += j - i
                i = j
                continue
            size = frame_size(buf, i)
            if size is None or (size and n - i < size):
                if not self._whole_frame_after(buf, i):
                    break  # the rest is on its way
                size = -1  # a false start: a whole frame that checks lies inside what it claims
            if size > 0 and self._valid(buf[i : i + size]):
                out.append(bytes(buf[i : i + size]))
                self.frames += 1
                i += size
                continue
            self.bad_frames += size != 0  # (a start byte with an unknown flag is only noise)
            self.noise_bytes += 1
            i += 1
        del buf[:i]
        return out

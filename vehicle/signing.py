"""MAVLink 2 message signing: every frame out signed, every frame in checked, both transports alike.

A signature is the first 6 bytes of SHA-256(secret key + frame + link id + timestamp), the timestamp
in 10 us units since 2015-01-01 UTC (the MAVLink 2 signing specification).  ``Signer`` signs;
``Verifier`` judges a frame, and says why it refuses one:

    unsigned          no signature while signatures are required
    bad_signature     a signature that is not the key's (forged, corrupted, or a signed frame cut short)
    replayed          a timestamp not newer than the last accepted of its stream (sysid, compid, link id),
                      or, for a stream seen the first time, behind what that sender has already sent on
                      another of its links (a frame replayed onto another link)
    timestamp_window  a timestamp more than ``window_s`` away from the receiver's clock

It avoids pymavlink's pitfalls, measured on pymavlink 2.4: pymavlink records a frame's timestamp
*before* it checks the signature, so one forged frame with a huge timestamp silences the real sender
for good (here the signature is checked first, and a timestamp far in the future is refused even
correctly signed); with no key it accepts garbage signatures (here, with no key, signatures are not
looked at and nothing is authenticated: the ``Verifier`` exists only with a key); and its
accept-unsigned callback is asked about badly signed frames too (here they are always refused).
One Verifier serves all of a vehicle's links, so its timestamps are checked across them.
"""

from __future__ import annotations

import hashlib
import time
from typing import Callable

import numpy as np

from vehicle import framing

__all__ = ["Signer", "Verifier", "REASONS", "EPOCH_UNIX_S", "WINDOW_S", "signing_timestamp"]

EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01T00:00:00Z, MAVLink signing's epoch
WINDOW_S = 60.0  # how far from the receiver's clock a stamp may be (the specification's one minute)
LINK_SKEW_S = 1.0  # how far behind a sender's newest stamp on its other links a new link's first may be
REASONS = ("unsigned", "bad_signature", "replayed", "timestamp_window")
_SIG = 13  # link id (1), timestamp (6), signature (6)


def signing_timestamp(unix_s: float) -> int:
    """The MAVLink signing timestamp of a Unix time (10 us units since 2015)."""
    return int((unix_s - EPOCH_UNIX_S) * 100_000)


class Signer:
    """Signs frames with one key on one link id; timestamps strictly increasing, from ``clock``."""

    def __init__(self, key: bytes, link_id: int = 0, clock: Callable[[], float] = time.time):
        if len(key) != 32:
            raise ValueError(f"a MAVLink signing key is 32 bytes, not {len(key)}")
        self._h = hashlib.sha256(key)
        self.link_id, self.clock = link_id & 0xFF, clock
        self.last = 0
        self._extra = _crc_extras()

    def sign(self, frame: bytes) -> bytes:
        """The signed form of an unsigned MAVLink 2 frame (a MAVLink 1 frame cannot be signed: as is)."""
        if len(frame) < 12 or frame[0] != 0xFD:
            return frame
        msgid = frame[7] | frame[8] << 8 | frame[9] << 16
        body = framing.signed_k(np.frombuffer(frame, dtype=np.uint8), self._extra.get(msgid, 0))[:-13].tobytes()
        ts = self.last = max(self.last + 1, signing_timestamp(self.clock()))
        tail = bytes((self.link_id,)) + ts.to_bytes(6, "little")
        h = self._h.copy()
        h.update(body)
        h.update(tail)
        return body + tail + h.digest()[:6]


class Verifier:
    """Judges incoming frames against one key (see the module docstring); ``require``: refuse unsigned."""

    def __init__(
        self, key: bytes, require: bool = True, clock: Callable[[], float] = time.time, window_s: float = WINDOW_S
    ):
        if len(key) != 32:
            raise ValueError(f"a MAVLink signing key is 32 bytes, not {len(key)}")
        self._h = hashlib.sha256(key)
        self.require, self.clock = require, clock
        self._window = int(window_s * 100_000)
        self._skew = int(LINK_SKEW_S * 100_000)
        self.streams: dict[tuple[int, int, int], int] = {}  # (sysid, compid, link id) -> last timestamp
        self._newest: dict[tuple[int, int], int] = {}  # (sysid, compid) -> newest timestamp on any link
        self.accepted = 0

    def check(self, frame: bytes, now_ts: int | None = None) -> str | None:
        """None if ``frame`` is accepted (its stream's timestamp then advances), else the reason."""
        n = len(frame)
        if n < 12 or frame[0] != 0xFD or not frame[2] & 1:
            return "unsigned" if self.require else None
        if n != frame[1] + 12 + _SIG:
            return "bad_signature"
        h = self._h.copy()
        h.update(frame[: n - 6])
        if h.digest()[:6] != frame[n - 6 :]:
            return "bad_signature"
        ts = int.from_bytes(frame[n - 12 : n - 6], "little")
        now = signing_timestamp(self.clock()) if now_ts is None else now_ts
        if abs(ts - now) > self._window:
            return "timestamp_window"
        sender = (frame[5], frame[6])
        stream = (frame[5], frame[6], frame[n - 13])
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                return "replayed"
        elif ts < self._newest.get(sender, 0) - self._skew:
            return "replayed"
        self.streams[stream] = ts
        if ts > self._newest.get(sender, 0):
            self._newest[sender] = ts
        self.accepted += 1
        return None

    def check_batch(self, frames: list[bytes]) -> list[str | None]:
        """``check`` of each frame, in order, against one reading of the clock (the same rules, in one loop:
        forty frames a step at forty vehicles, and each Python call was a third of the cost)."""
        now = signing_timestamp(self.clock())
        lo, hi = now - self._window, now + self._window
        base, streams, newest, skew, require = self._h, self.streams, self._newest, self._skew, self.require
        out: list[str | None] = []
        append = out.append
        for f in frames:
            n = len(f)
            if n < 12 or f[0] != 0xFD or not f[2] & 1:
                append("unsigned" if require else None)
                continue
            if n != f[1] + 25:
                append("bad_signature")
                continue
            h = base.copy()
            h.update(f[: n - 6])
            if h.digest()[:6] != f[n - 6 :]:
                append("bad_signature")
                continue
            ts = int.from_bytes(f[n - 12 : n - 6], "little")
            if ts < lo or ts > hi:
                append("timestamp_window")
                continue
            sender = (f[5], f[6])
            stream = (f[5], f[6], f[n - 13])
            last = streams.get(stream)
            best = newest.get(sender, 0)
            if (ts <= last) if last is not None else (ts < best - skew):
                append("replayed")
                continue
            streams[stream] = ts
            if ts > best:
                newest[sender] = ts
            append(None)
        self.accepted += out.count(None)
        return out


def _crc_extras() -> dict[int, int]:
    from pymavlink.dialects.v20 import common as mavlink2

    return {msgid: cls.crc_extra for msgid, cls in mavlink2.mavlink_map.items()}

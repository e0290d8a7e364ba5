"""The polled subscription of a transport that drains its own sockets (a UdpTransport, a StreamTransport):
its frames read on the loop's thread when it polls, its control plane's samples queued by a callback that
wakes the waiter through a pipe (docs/up.md: a vehicle's step over UDP).

Over UDP, where ``recvmmsg`` is there (link.udp_batch), a poll's frames are read many per call into slots
and handed on as arrays (``RecvSlots``); a poll that meets a datagram those do not file (a ground station's,
several frames in one) hands on that poll's frames as (bytes, key id) lists, in the order they came.
"""

from __future__ import annotations

import collections
import os
import select
from collections.abc import Callable

from link.transport import Polled, TransportError, sort_samples
from link.udp_batch import RecvSlots

__all__ = ["DrainPolled", "listed", "without_frames"]


def listed(frames, kids) -> tuple[list[bytes], list[int]]:
    """What ``gather`` returned as frames and key ids, as lists (of bytes, of ids) in either of its forms."""
    if kids is not None:
        return list(frames), list(kids)
    pairs = frames.listed()
    return [d for d, _ in pairs], [k for _, k in pairs]


def without_frames(callback: Callable[[str, bytes], None]) -> Callable[[str, bytes], None]:
    """Over UDP, frames come by UDP only: anything put on a frame key of the control plane is not one."""

    def cb(key: str, data: bytes) -> None:
        if not key.endswith("/mavlink"):
            callback(key, data)

    return cb


class DrainPolled(Polled):
    """What a draining transport (``drain``, ``_key``, ``_socks``: a UdpTransport, a StreamTransport)
    takes in and, unless ``key_expr`` names frames only, the control plane's samples on it (or on
    ``control_keys``: a callback queues them and wakes the waiter through a pipe), read together by the
    loop's thread."""

    def __init__(self, tr, key_expr: str, capacity: int, control_keys: tuple[str, ...] = ()):
        self.tr = tr
        self._ctl: collections.deque[tuple[str, bytes]] = collections.deque(maxlen=capacity)
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self.dropped = 0
        self._pending: list[tuple[str, bytes]] = []
        for k in control_keys or ((key_expr,) if not key_expr.endswith("/mavlink") else ()):
            tr.control.subscribe(k, without_frames(self._on_control))
        batch = getattr(tr, "batch_slots", None)
        self.slots: RecvSlots | None = batch() if batch is not None else None

    def _on_control(self, key: str, data: bytes) -> None:
        if len(self._ctl) == self._ctl.maxlen:
            self.dropped += 1
        self._ctl.append((key, data))
        try:
            os.write(self._wake_w, b"!")
        except BlockingIOError:  # the pipe is full of wake-ups already
            pass

    def _control(self) -> list[tuple[str, bytes]]:
        out = []
        ctl = self._ctl
        while ctl:
            out.append(ctl.popleft())
        return out

    def poll(self) -> list[tuple[str, bytes]]:
        key = self.tr._key
        items, self._pending = self._pending + [(key[s], d) for d, s in self.tr.drain()] + self._control(), []
        return items

    def recv(self) -> tuple[str, bytes]:
        while True:
            items = self.poll()
            if items:
                self._pending = items[1:]  # what came after the first waits for the next poll, in order
                return items[0]
            self._wait(None)

    def _wait(self, timeout: float | None) -> None:
        try:
            ready, _, _ = select.select([*self.tr._socks, self._wake_r], [], [], timeout)
        except (OSError, ValueError):
            raise TransportError("the vehicle's UDP socket was closed") from None
        if self._wake_r in ready:
            try:
                while os.read(self._wake_r, 4096):
                    pass
            except BlockingIOError:
                pass

    def gather(self, key_ids, classify, need: int, skip: int | None = None):
        """(frames, key ids, the rest) once ``need`` frames are in or a message that is not a frame: the
        frames as a list of bytes and one of ids, or (read into slots) the ``RecvSlots`` and None."""
        rest: list[tuple[str, bytes]] = []
        slots = self.slots
        if slots is None or self._pending:
            return self._gather_listed(key_ids, classify, need, skip, rest)
        slots.reset()
        listed: list[tuple[bytes, int]] | None = None  # once a datagram was not one to file in the slots
        drain_slots = self.tr.drain_slots
        while True:
            if listed is None:
                more = drain_slots(slots)
                if more is not None:
                    listed = slots.listed() + more
            else:
                listed.extend(self.tr.drain())
            self._sort_control(key_ids, classify, skip, rest)
            if (slots.m if listed is None else len(listed)) >= need or rest:
                break
            self._wait(None)
        if listed is None:
            return slots, None, rest
        return [d for d, _ in listed], [k for _, k in listed], rest

    def _gather_listed(self, key_ids, classify, need, skip, rest):
        payloads: list[bytes] = []
        ids: list[int] = []
        drain = self.tr.drain
        pending, self._pending = self._pending, []
        sort_samples(pending, key_ids, classify, skip, payloads, ids, rest)  # left by recv: frames, control
        while True:
            for data, s in drain():
                payloads.append(data)
                ids.append(s)
            self._sort_control(key_ids, classify, skip, rest)
            if len(payloads) >= need or rest:
                return payloads, ids, rest
            self._wait(None)

    def _sort_control(self, key_ids, classify, skip, rest) -> None:
        for key, data in self._control():
            kid = key_ids.get(key)
            if kid is None:
                kid = classify(key)
            if kid >= 0:  # (not sent by vehicles over UDP; without_frames keeps them out)
                continue
            if kid != skip:
                rest.append((key, data))

    def poll_sorted(self, key_ids, classify):
        return self.gather(key_ids, classify, 0)

    def __del__(self) -> None:
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass

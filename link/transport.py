"""Transports carry bytes between vehicles; they decide nothing (link models decide).

``Transport`` is the seam: ``put(key, data)`` and ``subscribe(key_expr,
callback)`` with Zenoh's key-expression wildcards (``*`` one level, ``**``
any levels).  ``Keys`` is the key layout of a run (docs/architecture.md section 3).
``InMemoryBus`` is the shipped test double: a whole swarm in one process,
callbacks run synchronously in the publisher's thread.
"""

from __future__ import annotations

import collections
import queue
import threading
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Callable, Iterable

from link.cells import cell_name
from link.names import check_name

POLLED_CAPACITY = 4096  # samples a polled subscription holds by default (see Transport.subscribe_polled)
UNCHECKED = -1 << 30  # key id of a frame whose key names no sender to hold its sysid to (link.udp_transport)

__all__ = [
    "Inbox",
    "POLLED_CAPACITY",
    "UNCHECKED",
    "sort_samples",
    "Transport",
    "Polled",
    "CellPolled",
    "Keys",
    "InMemoryBus",
    "InMemoryTransport",
    "key_matches",
    "TransportError",
]

Callback = Callable[[str, bytes], None]


class TransportError(RuntimeError):
    """The transport could not be opened or used; the message says what to change."""


@dataclass(frozen=True)
class Keys:
    """Key layout of one run: swarm/<run>/<id>/mavlink, swarm/<run>/clock, swarm/<run>/<id>/status."""

    run: str

    def __post_init__(self) -> None:
        check_name(self.run, "run name")

    def _of(self, vid: int | str, leaf: str) -> str:
        return f"swarm/{self.run}/{check_name(str(vid), 'vehicle id')}/{leaf}"

    def frames(self, vid: int | str) -> str:
        return self._of(vid, "mavlink")

    @property
    def all_frames(self) -> str:
        return f"swarm/{self.run}/*/mavlink"

    @property
    def unchecked_frames(self) -> str:
        """The key a UDP transport files frames under that came from no address of their claimed sender."""
        return f"swarm/{self.run}/unchecked/mavlink"

    @property
    def clock(self) -> str:
        return f"swarm/{self.run}/clock"

    @property
    def control(self) -> str:
        return f"swarm/{self.run}/control"

    @property
    def request(self) -> str:
        """Where tools ask the orchestrator for something (swarm-emu inject, clear, status)."""
        return f"swarm/{self.run}/request"

    @property
    def reply(self) -> str:
        return f"swarm/{self.run}/reply"

    def tx(self, vid: int | str) -> str:
        """Where a vehicle hands its frames to a comms stack under test on Zenoh (link.external.zenoh)."""
        return self._of(vid, "tx")

    def rx(self, vid: int | str) -> str:
        """Where such a stack delivers to vehicle ``vid``."""
        return self._of(vid, "rx")

    def gcs(self, vid: int | str) -> str:
        """ATTITUDE, LOCAL_POSITION_NED and GLOBAL_POSITION_INT for ground stations (not read by vehicles)."""
        return self._of(vid, "gcs")

    def status(self, vid: int | str) -> str:
        return self._of(vid, "status")

    @property
    def all_status(self) -> str:
        return f"swarm/{self.run}/*/status"

    @staticmethod
    def vehicle_of(key: str) -> str:
        """The <id> level of swarm/<run>/<id>/..."""
        return key.split("/")[2]


class Transport(ABC):
    """Publish/subscribe of byte payloads on keys.  Use as a context manager."""

    @abstractmethod
    def put(self, key: str, data: bytes) -> None: ...

    @abstractmethod
    def subscribe(self, key_expr: str, callback: Callback) -> None:
        """Call callback(key, data) for every sample on a matching key (possibly from another thread)."""

    @abstractmethod
    def close(self) -> None: ...

    @abstractmethod
    def subscribe_polled(self, key_expr: str, capacity: int = POLLED_CAPACITY) -> "Polled":
        """A subscription read by polling (no callback per sample): ``poll()`` returns what is waiting.
        It holds at most ``capacity`` samples: past that the oldest are dropped (a ring), so a flood
        costs a bounded amount of memory and the newest samples are the ones kept."""

    def subscribe_run(self, keys: "Keys", capacity: int = POLLED_CAPACITY) -> "Polled":
        """One polled queue for what a vehicle waits on in a run: every vehicle's frames, the clock and
        control messages, so that one blocking wait ends on whichever comes first.  Here (one Zenoh key
        expression) the queue holds the rest of the run's keys too: the other vehicles' status, which
        the reader skips.  A transport whose frames come another way subscribes the clock and control
        keys alone (link.udp_transport): each vehicle's status is sent to every vehicle otherwise, and
        the final ones (per-neighbour books: O(N) bytes each) are O(N^3) bytes at a swarm's end."""
        return self.subscribe_polled(f"swarm/{keys.run}/**", capacity)

    def subscribe_cells(self, key_expr: str, capacity: int = POLLED_CAPACITY) -> "CellPolled":
        """Range-limited delivery (link.cells): a polled subscription to the frames on ``key_expr`` put
        for the cells it is told to ``listen`` to (``put_cell``), and to no others."""
        raise TransportError(f"{type(self).__name__} does no range-limited delivery (link.cells)")

    def put_cell(self, key: str, cell: tuple[int, int], data: bytes) -> None:
        """Put a frame on ``key`` for the vehicles that listen to ``cell`` only (``subscribe_cells``)."""
        raise TransportError(f"{type(self).__name__} does no range-limited delivery (link.cells)")

    def prepare(self, key: str) -> object:  # noqa: B027 - optional hook, a no-op by default
        """Set up publishing on ``key`` ahead of the first put (a no-op where there is nothing to set up);
        returns what a transport made for it, if anything."""
        return None

    def declare_keys(self, keys: Iterable[str]) -> None:  # noqa: B027 - optional hook, a no-op by default
        """Keys this session will be sent samples on, named ahead (a hint: over Zenoh each is then routed
        to its subscribers from a cache, not matched against every subscription anew; a no-op elsewhere)."""

    def __enter__(self) -> "Transport":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def key_matches(expr: str, key: str) -> bool:
    """Zenoh-style matching: '*' is exactly one level, '**' any number (including none)."""
    e, k = expr.split("/"), key.split("/")

    def match(i: int, j: int) -> bool:
        if i == len(e):
            return j == len(k)
        if e[i] == "**":
            return any(match(i + 1, jj) for jj in range(j, len(k) + 1))
        if j == len(k):
            return False
        return (e[i] == "*" or e[i] == k[j]) and match(i + 1, j + 1)

    return match(0, 0)


class Polled(ABC):
    """A subscription read by its owner's thread (no callback): poll what is held, or wait for it."""

    @abstractmethod
    def poll(self) -> list[tuple[str, bytes]]:
        """Every (key, payload) received since the last poll, in arrival order; never blocks."""

    @abstractmethod
    def recv(self) -> tuple[str, bytes]:
        """The next (key, payload), waiting as long as it takes."""

    def close(self) -> None:  # noqa: B027 - optional: what holds nothing outside the process has nothing to end
        """No more samples: the subscription is undeclared, so nothing is routed here any longer (a reader
        that is done says so before it closes, or what is sent to it fills queues nobody reads)."""

    def poll_sorted(
        self, key_ids: dict[str, int], classify: Callable[[str], int]
    ) -> tuple[list[bytes], list[int], list[tuple[str, bytes]]]:
        """``poll`` sorted in one pass: payloads whose key has an id >= 0 (``key_ids``, else
        ``classify(key)``) with those ids, in arrival order, and the rest as (key, payload)."""
        return self.gather(key_ids, classify, 0)

    def gather(
        self, key_ids: dict[str, int], classify: Callable[[str], int], need: int, skip: int | None = None
    ) -> tuple[list[bytes], list[int], list[tuple[str, bytes]]]:
        """Like ``poll_sorted``, but wait (in ``recv``) until at least ``need`` payloads with an id
        >= 0 are in, or anything else has come; everything already waiting is taken as well.
        Payloads whose id is ``skip`` are dropped, and do not end the wait."""
        payloads: list[bytes] = []
        ids: list[int] = []
        rest: list[tuple[str, bytes]] = []
        items = self.poll()
        while True:
            sort_samples(items, key_ids, classify, skip, payloads, ids, rest)
            if len(payloads) >= need or rest:
                return payloads, ids, rest
            items = [self.recv(), *self.poll()]


def sort_samples(
    items,
    key_ids: dict[str, int],
    classify: Callable[[str], int],
    skip: int | None,
    payloads: list[bytes],
    ids: list[int],
    rest: list[tuple[str, bytes]],
) -> None:
    """(key, payload) samples sorted into payloads with a key id >= 0 (``key_ids``, else ``classify(key)``)
    and their ids, and the rest as (key, payload); those whose id is ``skip`` dropped."""
    for key, data in items:
        kid = key_ids.get(key)
        if kid is None:
            kid = classify(key)
        if kid >= 0:
            payloads.append(data)
            ids.append(kid)
        elif kid != skip:
            rest.append((key, data))


class CellPolled(Polled):
    """A polled subscription to the frames of some cells (``Transport.subscribe_cells``); each transport
    says how it joins and leaves one cell."""

    cells: frozenset = frozenset()

    def listen(self, cells: frozenset) -> None:
        """Hear the frames put for these cells from now on, and no longer those of the others (the new ones
        joined before the old ones are left: no moment without the cells kept)."""
        for c in cells - self.cells:
            self._join(c)
        for c in self.cells - cells:
            self._leave(c)
        self.cells = frozenset(cells)

    @abstractmethod
    def _join(self, cell: tuple[int, int]) -> None: ...

    @abstractmethod
    def _leave(self, cell: tuple[int, int]) -> None: ...


class _ListPolled(Polled):
    """The in-memory ring: at most ``capacity`` samples held, the oldest dropped (and counted) past that."""

    def __init__(self, capacity: int = 0) -> None:
        self._items: collections.deque[tuple[str, bytes]] = collections.deque(maxlen=capacity or None)
        self._cond = threading.Condition()
        self.dropped = 0

    def push(self, key: str, data: bytes) -> None:
        with self._cond:
            if len(self._items) == self._items.maxlen:
                self.dropped += 1
            self._items.append((key, data))
            self._cond.notify()

    def poll(self) -> list[tuple[str, bytes]]:
        with self._cond:
            items = list(self._items)
            self._items.clear()
        return items

    def recv(self) -> tuple[str, bytes]:
        with self._cond:
            while not self._items:
                self._cond.wait()
            return self._items.popleft()


class Inbox:
    """A bounded hand-off from a transport's threads to one consumer: at most ``capacity`` items wait;
    past that, what arrives is dropped and counted in ``dropped`` (what waits is older, and is taken
    first: a flood cannot grow memory, nor push out what came before it)."""

    def __init__(self, capacity: int):
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self.capacity, self.dropped = capacity, 0

    def put(self, item) -> None:
        if self._q.qsize() >= self.capacity:  # (approximate across threads: bounded within a few items)
            self.dropped += 1
            return
        self._q.put(item)

    def get(self, timeout: float | None = None):
        return self._q.get(timeout=timeout)

    def get_nowait(self):
        return self._q.get_nowait()

    def empty(self) -> bool:
        return self._q.empty()


class InMemoryBus:
    """Delivers every put to every matching subscriber of every attached transport, in order."""

    def __init__(self) -> None:
        self._subs: list[tuple[str, Callback]] = []
        self._routes: dict[str, list[Callback]] = {}  # key -> its subscribers' callbacks, until the next (un)subscribe
        self._lock = threading.RLock()

    def transport(self) -> "InMemoryTransport":
        return InMemoryTransport(self)

    def _deliver(self, key: str, data: bytes) -> None:
        cbs = self._routes.get(key)
        if cbs is None:
            with self._lock:
                cbs = [cb for expr, cb in self._subs if key_matches(expr, key)]
                self._routes[key] = cbs
        for cb in cbs:
            cb(key, data)


class InMemoryTransport(Transport):
    """One participant on an InMemoryBus: the test double and the simulator's transport."""

    def __init__(self, bus: InMemoryBus):
        self.bus = bus
        self._mine: list[tuple[str, Callback]] = []
        self.closed = False

    def put(self, key: str, data: bytes) -> None:
        if self.closed:
            raise TransportError("put on a closed transport")
        self.bus._deliver(key, bytes(data))

    def subscribe(self, key_expr: str, callback: Callback) -> None:
        self._subscribe((key_expr, callback))

    def _subscribe(self, entry: tuple[str, Callback]) -> None:
        self._mine.append(entry)
        with self.bus._lock:
            self.bus._subs.append(entry)
            self.bus._routes = {}

    def subscribe_polled(self, key_expr: str, capacity: int = POLLED_CAPACITY) -> Polled:
        q = _ListPolled(capacity)
        self.subscribe(key_expr, q.push)
        return q

    def subscribe_cells(self, key_expr: str, capacity: int = POLLED_CAPACITY) -> CellPolled:
        return _ListCells(self, key_expr, capacity)

    def put_cell(self, key: str, cell: tuple[int, int], data: bytes) -> None:
        self.put(f"{key}/{cell_name(cell)}", data)

    def _unsubscribe(self, entry: tuple[str, Callback]) -> None:
        self._mine.remove(entry)
        with self.bus._lock:
            self.bus._subs.remove(entry)
            self.bus._routes = {}

    def close(self) -> None:
        with self.bus._lock:
            self.bus._subs = [s for s in self.bus._subs if s not in self._mine]
            self.bus._routes = {}
        self.closed = True


class _ListCells(CellPolled):
    """Range-limited delivery on the in-memory bus: the cells' keys (``<key_expr>/<cell>``) into one ring."""

    def __init__(self, tr: InMemoryTransport, key_expr: str, capacity: int):
        self._tr, self._expr = tr, key_expr
        self._ring = _ListPolled(capacity)
        self._entries: dict[tuple[int, int], tuple[str, Callback]] = {}

    def _join(self, cell: tuple[int, int]) -> None:
        entry = self._entries[cell] = (f"{self._expr}/{cell_name(cell)}", self._ring.push)
        self._tr._subscribe(entry)

    def _leave(self, cell: tuple[int, int]) -> None:
        self._tr._unsubscribe(self._entries.pop(cell))

    def poll(self) -> list[tuple[str, bytes]]:
        return self._ring.poll()

    def recv(self) -> tuple[str, bytes]:
        return self._ring.recv()

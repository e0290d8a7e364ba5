"""The real transport: an Eclipse Zenoh session (zenoh-python >= 1.0).

``zenoh_config`` builds a config with explicit endpoints and multicast
scouting off, so nothing leaves the endpoints it is given.  A vehicle is a
``client`` of a router; the orchestrator's embedded router is a session in
``router`` mode listening on a loopback port.  Publishers are declared once
per key, *not* express, and with congestion control BLOCK.  Express (no
batching) looks right for latency but costs a system call per sample per
hop: measured here with 40 vehicles at 50 Hz, express delivered 46% of the
samples at 1.5 s median latency, batching 100% at 5 ms.  Zenoh's default DROP
loses samples under bursts, and loss is the link model's decision, not the
transport's.
"""

from __future__ import annotations

import json
import threading
import time
from typing import Any, Callable, Iterable

import zenoh

from link.cells import cell_name
from link.endpoint import free_port
from link.transport import POLLED_CAPACITY, CellPolled, Polled, Transport, TransportError

__all__ = ["ZenohTransport", "zenoh_config", "open_router"]


def zenoh_config(
    mode: str,
    *,
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    user: str | None = None,
    password: str | None = None,
    extra: dict | None = None,
) -> zenoh.Config:
    """A session's config: explicit endpoints, no multicast scouting; ``user``/``password`` for a router
    that authenticates (usrpwd); ``extra`` entries (key path -> JSON value) laid over it."""
    if mode not in ("client", "peer", "router"):
        raise ValueError(f"zenoh mode must be client, peer or router, not {mode!r}")
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false" if mode == "client" else "true")
    c.insert_json5("listen/endpoints", json.dumps(listen or []))
    c.insert_json5("connect/endpoints", json.dumps(connect or []))
    if user is not None:
        c.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    for key, value in (extra or {}).items():
        c.insert_json5(key, json.dumps(value))
    return c


def close_session(session: zenoh.Session) -> str | None:
    """Close a session; what Zenoh said if it gave up (``close operation timed out``: a peer that did
    not answer within its close timeout), else None.  The session is done with either way, so this is
    for a record, not an error: it was a traceback at the end of an overloaded run."""
    try:
        session.close()
    except zenoh.ZError as e:
        return str(e)
    return None


def _open(conf: zenoh.Config, what: str) -> zenoh.Session:
    try:
        return zenoh.open(conf)
    except zenoh.ZError as e:
        raise TransportError(f"{what}: {e}") from None


MAX_MESSAGE_BYTES = 256 * 1024  # what the embedded router takes in one message: frames are < 300 B, a
# vehicle's final status tens of KB; a 1 MB payload is dropped at the router, its sender's session kept
MAX_DECLARED_KEYS = 10_000  # keys a session declares ahead at most (declare_keys: ~0.1 ms and a resource each)


def open_router(listen: str, *, max_message_bytes: int = MAX_MESSAGE_BYTES, extra: dict | None = None) -> zenoh.Session:
    """A router-mode session listening on ``listen`` (e.g. tcp/127.0.0.1:7447); ``extra``: config entries
    such as its authentication and access control (swarm_emu.up.access).

    No scouting delay: a router waits that long (500 ms by default) for scouting to find peers before
    ``zenoh.open`` returns, and ours scout nothing (explicit endpoints, no multicast); the two routers of
    a secure run cost a second of every `up` before a vehicle could connect.  A router it connects to is
    reached in the background, within ~0.1 s here (measured: the first sample across the two)."""
    c = zenoh_config(
        "router",
        listen=[listen],
        extra={"transport/link/rx/max_message_size": max_message_bytes, "scouting/delay": 0, **(extra or {})},
    )
    return _open(c, f"cannot listen on {listen} (is the port in use? pick another with --listen)")


PORT_TRIES = 3  # ports tried by open_router_picking


def open_router_picking(
    listen: str, *, extra: dict | None = None, tries: int = PORT_TRIES
) -> tuple[zenoh.Session, str]:
    """``open_router`` on ``listen``, whose port this process picked (``free_port``) and told nobody of
    yet: a port is free only until something else takes it (any connect's ephemeral port may be it),
    so if it was taken meanwhile, on another free port, up to ``tries`` ports.  Returns the router and
    the endpoint it listens on."""
    for attempt in range(tries):
        try:
            return open_router(listen, extra=extra), listen
        except TransportError as e:
            if attempt == tries - 1 or "Address already in use" not in str(e):
                raise
            listen = f"{listen.rsplit(':', 1)[0]}:{free_port()}"
    raise AssertionError("not reached")


class _ZenohPolled(Polled):
    """Samples wait in a Rust-side FIFO until polled: no Python callback, no thread hand-off per sample."""

    def __init__(self, sub: zenoh.Subscriber):
        self._sub = sub

    def poll(self) -> list[tuple[str, bytes]]:
        out: list[tuple[str, bytes]] = []
        try_recv = self._sub.try_recv
        while True:
            s = try_recv()
            if s is None:
                return out
            out.append((str(s.key_expr), s.payload.to_bytes()))

    def poll_sorted(
        self, key_ids: dict[str, int], classify: Callable[[str], int]
    ) -> tuple[list[bytes], list[int], list[tuple[str, bytes]]]:
        return self.gather(key_ids, classify, 0)

    def gather(
        self, key_ids: dict[str, int], classify: Callable[[str], int], need: int, skip: int | None = None
    ) -> tuple[list[bytes], list[int], list[tuple[str, bytes]]]:
        # the base class's, fused with the receive loop (forty samples a step, each crossing into Python
        # once); a lockstep step waits here in one call, however its frames trickle in
        payloads: list[bytes] = []
        ids: list[int] = []
        rest: list[tuple[str, bytes]] = []
        sub = self._sub
        try_recv, recv, get = sub.try_recv, sub.recv, key_ids.get
        while True:
            s = try_recv()
            if s is None:
                if len(payloads) >= need or rest:
                    return payloads, ids, rest
                s = recv()
            key = str(s.key_expr)
            kid = get(key)
            if kid is None:
                kid = classify(key)
            if kid >= 0:
                payloads.append(s.payload.to_bytes())
                ids.append(kid)
            elif kid != skip:
                rest.append((key, s.payload.to_bytes()))

    def recv(self) -> tuple[str, bytes]:
        s = self._sub.recv()
        return str(s.key_expr), s.payload.to_bytes()

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except zenoh.ZError:  # (undeclared already)
            pass


def _stamp(sample: zenoh.Sample) -> Any:  # (a Timestamp: ordered by time, then source; the stubs omit __lt__)
    return sample.timestamp


class _ZenohCells(CellPolled):
    """Range-limited delivery on Zenoh: one ring-channel subscriber per cell listened to, on
    ``<key_expr>/<cell>`` (link.cells.cell_name), polled one after another.

    A sender that moves into another cell puts its next frame on that cell's key, so a poll can find its
    older frame in one ring and its newer in another.  Taken ring by ring, the newer could come first, and
    the receiver would take the older for a duplicate (``duplicate_or_old``: never decided), one frame
    per such move.  So a poll that finds samples in more than one ring puts them in the order of their
    timestamps, which the router stamps as it takes them in (a router's ``timestamping``, on by default):
    each sender's frames in the order it sent them (Polled.poll's contract)."""

    def __init__(self, session: zenoh.Session, key_expr: str, capacity: int):
        self._session, self._expr, self._capacity = session, key_expr, capacity
        self._subs: dict[tuple[int, int], zenoh.Subscriber] = {}

    def _join(self, cell: tuple[int, int]) -> None:
        self._subs[cell] = self._session.declare_subscriber(
            f"{self._expr}/{cell_name(cell)}",
            zenoh.handlers.RingChannel(self._capacity),
            allowed_origin=zenoh.Locality.REMOTE,
        )

    def _leave(self, cell: tuple[int, int]) -> None:
        try:
            self._subs.pop(cell).undeclare()
        except zenoh.ZError:
            pass

    def poll(self) -> list[tuple[str, bytes]]:
        got: list[zenoh.Sample] = []
        rings = 0  # rings that held samples
        for sub in self._subs.values():
            try_recv, before = sub.try_recv, len(got)
            while (s := try_recv()) is not None:
                got.append(s)
            rings += len(got) > before
        if rings > 1 and all(s.timestamp is not None for s in got):  # (a router that stamps nothing: as taken)
            got.sort(key=_stamp)
        return [(str(s.key_expr), s.payload.to_bytes()) for s in got]

    def recv(self) -> tuple[str, bytes]:
        while True:  # (several channels: looked at in turn; real time polls, it does not wait here)
            for sub in self._subs.values():
                s = sub.try_recv()
                if s is not None:
                    return str(s.key_expr), s.payload.to_bytes()
            time.sleep(0.0005)

    def close(self) -> None:
        self.listen(frozenset())


class ZenohTransport(Transport):
    """A Zenoh session as a Transport; ``session`` may be given (e.g. the embedded router's).

    ``droppable``: keys whose samples may be dropped at a receiver whose queue stays full (congestion
    control DROP), for messages repeated until they are superseded (the orchestrator's clock).  Under
    BLOCK, one put to many receivers waits for the slowest: up to Zenoh's ``wait_before_close`` (5 s)
    for a vehicle that had stopped reading and exited, before its session was closed.
    """

    def __init__(
        self,
        *,
        connect: str | None = None,
        mode: str = "client",
        session: zenoh.Session | None = None,
        express: bool = False,
        user: str | None = None,
        password: str | None = None,
        droppable: frozenset[str] = frozenset(),
    ):
        self._owns = session is None
        self.express = express
        self.droppable = droppable
        if session is None:
            if connect is None:
                raise ValueError("ZenohTransport needs connect=ENDPOINT or session=")
            session = _open(
                zenoh_config(mode, connect=[connect], user=user, password=password),
                f"cannot reach the Zenoh router at {connect}"
                + (" (or it refused this session's credentials)" if user else ""),
            )
        self.session = session
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._declared: dict[str, zenoh.KeyExpr] = {}  # (declare_keys)
        self._subs: list[zenoh.Subscriber] = []
        self._cells: list[_ZenohCells] = []
        self._lock = threading.Lock()
        self.closed = False

    def prepare(self, key: str) -> zenoh.Publisher:
        pub = self._pubs.get(key)
        if pub is None:
            with self._lock:
                pub = self._pubs.get(key)
                if pub is None:
                    cc = zenoh.CongestionControl.DROP if key in self.droppable else zenoh.CongestionControl.BLOCK
                    # (a declared key expression: the router routes each sample from a cache)
                    pub = self.session.declare_publisher(
                        self.session.declare_keyexpr(key), congestion_control=cc, express=self.express
                    )
                    self._pubs[key] = pub
        return pub

    def put(self, key: str, data: bytes) -> None:
        (self._pubs.get(key) or self.prepare(key)).put(data)

    def declare_keys(self, keys: Iterable[str]) -> None:
        """Each key declared to the router once (``session.declare_keyexpr``).  A sample on a key that no
        one declared is routed by matching it against every subscription of the session, and of the
        router, anew: at 40 x 50 Hz that was a quarter of the vehicles' receive threads."""
        with self._lock:
            for k in keys:
                if self.closed:
                    return
                if k not in self._declared and len(self._declared) < MAX_DECLARED_KEYS:
                    try:
                        self._declared[k] = self.session.declare_keyexpr(k)
                    except zenoh.ZError:  # (a hint: a session the router has dropped routes nothing anyway)
                        return

    def subscribe(self, key_expr: str, callback: Callable[[str, bytes], None]) -> None:
        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes())

        # remote samples only: a session never needs its own puts back
        self._subs.append(self.session.declare_subscriber(key_expr, on_sample, allowed_origin=zenoh.Locality.REMOTE))

    def subscribe_polled(self, key_expr: str, capacity: int = POLLED_CAPACITY) -> Polled:
        # a ring, not a FIFO: a full FIFO blocks Zenoh's receive thread (and, with BLOCK, every sender
        # behind it); a ring drops the oldest samples and keeps memory bounded under any flood
        sub = self.session.declare_subscriber(
            key_expr, zenoh.handlers.RingChannel(capacity), allowed_origin=zenoh.Locality.REMOTE
        )
        self._subs.append(sub)
        return _ZenohPolled(sub)

    def subscribe_cells(self, key_expr: str, capacity: int = POLLED_CAPACITY) -> CellPolled:
        cells = _ZenohCells(self.session, key_expr, capacity)
        self._cells.append(cells)
        return cells

    def put_cell(self, key: str, cell: tuple[int, int], data: bytes) -> None:
        k = f"{key}/{cell_name(cell)}"
        (self._pubs.get(k) or self.prepare(k)).put(data)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for c in self._cells:
            c.close()
        for s in self._subs:
            try:
                s.undeclare()
            except zenoh.ZError:
                pass
        for p in self._pubs.values():
            try:
                p.undeclare()
            except zenoh.ZError:
                pass
        if self._owns:
            close_session(self.session)

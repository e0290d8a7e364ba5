"""MAVLink 2 over UDP: every vehicle its own endpoint on its own port, as ArduPilot SITL instances are.

    PortPlan        vehicle i listens on host:base_port + i (deterministic; written to endpoints.json)
    bind_udp        one exclusively bound socket (no SO_REUSEADDR: a port in use is an error, never
                    silently shared, as pymavlink's ``udpin`` would)
    UdpTransport    a Transport whose frame keys go over UDP and everything else over a control transport
                    (the run's clock and status stay on Zenoh)

Fan-out: a vehicle's frame is sent once to each peer's port (unicast), once to the run's multicast
group (``join_group``: every vehicle also listens on group:port, the kernel copies the datagram to
each), or once to a single ``via`` endpoint (an external MAVLink router or a comms stack under test)
that forwards it.

A datagram carries no key.  One from a peer's own port (the plan's address of the sysid it claims)
or from ``via`` is filed under the key of that sysid, so it meets that sender's flood budget and
checks, as a frame on its Zenoh key does; one from anywhere else claiming a sysid of the swarm is
filed under ``unchecked_key``: judged by its content alone, and held to one budget shared by every
such source (so a flood from elsewhere cannot use up a vehicle's).  A source address is no
authentication across hosts (it can be forged there); only message signing authenticates a sender.
Datagrams that claim no sysid of the swarm (a ground station's, garbage) go to ``side``, a bounded
queue that the vehicle's ground-station handler reads; past its bound they are dropped and counted.

A datagram may carry several MAVLink frames back to back (a stream cut into datagrams, as a serial
bridge or a modem driver sends it; ``swarm-emu channel`` packs the frames due together for one vehicle):
it is split by the frames' own lengths (``split_frames``) and each is filed as if it had come alone,
with the datagram's address and receive time.  A frame cut across two datagrams is two broken pieces.
"""

from __future__ import annotations

import collections
import errno
import select
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from link import udp_batch
from link.cells import group_of
from link.endpoint import parse_udp_endpoint  # noqa: F401 - (re-exported: where it was first)
from link.polled import DrainPolled, without_frames
from link.transport import (
    POLLED_CAPACITY,
    UNCHECKED,
    CellPolled,
    Keys,
    Polled,
    Transport,
    TransportError,
)
from link.udp_batch import RecvSlots, SlotFiler

__all__ = [
    "join_group",
    "multicast_sender",
    "MAX_DATAGRAM_BYTES",
    "RCVBUF_BYTES",
    "SIDE_CAPACITY",
    "PortPlan",
    "UdpTransport",
    "bind_udp",
    "claimed_sysid",
    "split_frames",
    "parse_udp_endpoint",
]

RCVBUF_BYTES = 4 * 1024 * 1024  # asked of the kernel (capped at net.core.rmem_max): a lockstep burst of 40
#                                 vehicles' frames is ~10 KB; a second of a 40 x 50 Hz swarm ~0.5 MB
IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)  # (Linux: off, a socket hears only its own groups)
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # (Linux: kernel receive times, ns)
SIDE_CAPACITY = 1024  # ground-station datagrams that may wait for the vehicle's handler
BATCH_SLOTS_MAX = 1024  # slots a poll reads datagrams into (drain_slots); past them, one at a time
MAX_DATAGRAM_BYTES = 65_535  # read whole: a longer datagram cannot arrive; a shorter buffer would truncate silently


@dataclass(frozen=True)
class PortPlan:
    """Where each vehicle of a swarm listens: ``host:base_port + id``."""

    host: str
    base_port: int

    def port_of(self, vid: int) -> int:
        return self.base_port + vid

    def addr_of(self, vid: int) -> tuple[str, int]:
        return self.host, self.port_of(vid)


def bind_udp(host: str, port: int, what: str = "") -> socket.socket:
    """A non-blocking UDP socket bound to host:port and to it alone (SO_REUSEADDR off, so a second
    bind fails instead of sharing the port), its receive buffer as large as the kernel allows."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 0)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        s.bind((host, port))
    except OSError as e:
        s.close()
        why = "is in use" if e.errno == errno.EADDRINUSE else f"cannot be bound ({e.strerror})"
        raise TransportError(f"UDP port {host}:{port}{' (' + what + ')' if what else ''} {why}") from None
    s.setblocking(False)
    return s


def join_group(host: str, group: str, port: int) -> socket.socket:
    """A non-blocking socket that receives group:port on the interface of ``host`` (shared on purpose:
    SO_REUSEADDR, so that every vehicle of the run hears the group)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        s.bind((group, port))
        iface = socket.inet_aton("0.0.0.0" if host == "0.0.0.0" else host)
        s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, socket.inet_aton(group) + iface)
    except OSError as e:
        s.close()
        raise TransportError(f"cannot join the multicast group {group}:{port} on {host} ({e.strerror})") from None
    s.setblocking(False)
    return s


def multicast_sender(sock: socket.socket, host: str) -> None:
    """Make ``sock`` send multicast out of the interface of ``host``, looped back to this host's listeners,
    and (on 127.0.0.1) never off it."""
    sock.setsockopt(
        socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("0.0.0.0" if host == "0.0.0.0" else host)
    )
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0 if host.startswith("127.") else 1)


def kernel_time_ns(ancdata) -> int:
    """When the kernel took a datagram in (SO_TIMESTAMPNS, ns of the wall clock), from ``recvmsg``'s
    ancillary data; now, if the socket did not stamp it."""
    for level, kind, raw in ancdata:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(raw) >= 16:
            sec, nsec = struct.unpack_from("qq", raw)
            return sec * 1_000_000_000 + nsec
    return time.time_ns()


class _Anywhere:
    """Every address (``trust_any``: a comms stack may deliver from any of its own)."""

    def __contains__(self, addr) -> bool:
        return True


def claimed_sysid(data: bytes) -> int:
    """The sysid a MAVLink 2 (or 1) header claims; -1 if the datagram is no MAVLink frame."""
    n = len(data)
    if n >= 10 and data[0] == 0xFD:
        return data[5]
    if n >= 6 and data[0] == 0xFE:
        return data[3]
    return -1


def split_frames(data: bytes) -> list[bytes]:
    """The MAVLink frames a datagram carries back to back, by their headers' lengths (MAVLink 2: 12 bytes
    + payload + 13 if signed; MAVLink 1: 8 + payload).  What does not start a frame is kept whole, to the
    end, as one piece; a last frame cut short is a piece shorter than its header says (a parser rejects
    both)."""
    out, i, n = [], 0, len(data)
    while i < n:
        b = data[i]
        if b == 0xFD and i + 3 <= n:
            size = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        elif b == 0xFE and i + 2 <= n:
            size = 8 + data[i + 1]
        else:
            out.append(data[i:])
            break
        out.append(data[i : i + size])
        i += size
    return out


def _one_frame(data: bytes) -> bool:
    """The datagram is at most one frame (what it nearly always is: checked on every datagram)."""
    n = len(data)
    if n >= 3 and data[0] == 0xFD:
        return 12 + data[1] + (13 if data[2] & 1 else 0) >= n
    if n >= 2 and data[0] == 0xFE:
        return 8 + data[1] >= n
    return True


class UdpTransport(Transport):
    """A vehicle's MAVLink endpoint.  ``put`` on ``frames_key`` sends the frame to every address of
    ``peers``; ``put`` on any other key, and subscriptions to anything but frames, go to ``control``.
    Received datagrams that claim a sysid in ``members`` are that vehicle's frames (under the key
    ``key_of(sysid)``); the rest wait in ``side`` (see the module docstring)."""

    def __init__(
        self,
        sock: socket.socket,
        *,
        peers: list[tuple[str, int]],
        frames_key: str,
        key_of: Callable[[int], str],
        members: set[int],
        control: Transport,
        sources: dict[tuple[str, int], int] | None = None,
        via: tuple[str, int] | None = None,
        unchecked_key: str = "",
        group_sock: socket.socket | None = None,
        trusted: set[tuple[str, int]] | None = None,
        stamp: bool = False,
        trust_any: bool = False,
        cells_at: tuple[str, int] | None = None,
    ):
        self.sock, self.peers, self.frames_key, self.control = sock, list(peers), frames_key, control
        self.group_sock = group_sock  # multicast fan-out: the run's group, heard here too
        self._socks = [sock] if group_sock is None else [sock, group_sock]
        self._key = {v: key_of(v) for v in members}
        self._key[UNCHECKED] = unchecked_key
        self._is_member = [v in members for v in range(256)]
        self._sources = dict(sources or {})  # a peer's own address -> its sysid
        self._via = via
        # addresses whose datagrams are their claimed member's (``via``, a comms stack's endpoints)
        # (``trust_any``: a comms stack under test may deliver from any address of its own, so a frame is its
        # claimed member's wherever it comes from; signing is then what tells a forgery, docs/security.md says so)
        self._trusted = _Anywhere() if trust_any else set(trusted or ()) | ({via} if via is not None else set())
        # ``stamp``: every member's datagram is kept with its kernel receive time (SO_TIMESTAMPNS, ns of the
        # wall clock) in ``arrivals``, for measuring a comms stack from outside; taken by ``take_arrivals``
        self.arrivals: list[tuple[int, bytes]] | None = [] if stamp else None
        if stamp:
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.side: collections.deque[tuple[bytes, tuple[str, int]]] = collections.deque()
        self.side_dropped = 0
        self.send_errors = 0  # datagrams the kernel would not take (a full buffer, an unreachable peer)
        self.received = 0
        # our own frames, looped back by the multicast groups we send to and hear (the group's and the
        # cells'): dropped on arrival, as Zenoh never delivers a session its own puts.  The node would
        # only have ignored them, but one in every batch sent each batch down its slow path
        try:
            self._own: tuple | None = tuple(sock.getsockname())
        except OSError:
            self._own = None
        self.own_echoes = 0
        self._filer: SlotFiler | None = None  # (batch_slots)
        self._threads: list[threading.Thread] = []
        self.closed = False
        # range-limited delivery (link.cells): (interface host, port) of the cells' multicast groups
        self._cells_at = cells_at
        # its socket, bound to every address (it joins many groups): a datagram on it from anywhere but a
        # vehicle's own port (a unicast from this host or another) is counted here and dropped unread
        self._cell_sock: socket.socket | None = None
        self.cells_foreign = 0
        if cells_at is not None:
            multicast_sender(sock, cells_at[0])

    # -- sending ------------------------------------------------------------------------------
    def put(self, key: str, data: bytes) -> None:
        if key != self.frames_key:
            self.control.put(key, data)
            return
        sendto = self.sock.sendto
        for addr in self.peers:
            try:
                sendto(data, addr)
            except OSError:  # BlockingIOError, ECONNREFUSED from an earlier ICMP: the frame is lost here
                self.send_errors += 1

    def put_cell(self, key: str, cell: tuple[int, int], data: bytes) -> None:
        if key != self.frames_key or self._cells_at is None:
            raise TransportError(f"frames for a cell go on {self.frames_key}, with cells_at set")
        try:
            self.sock.sendto(data, (group_of(cell), self._cells_at[1]))
        except OSError:
            self.send_errors += 1

    def subscribe_cells(self, key_expr: str, capacity: int = POLLED_CAPACITY) -> CellPolled:
        if self._cells_at is None:
            raise TransportError("this UDP endpoint was opened without cells_at: it does no range-limited delivery")
        host, port = self._cells_at
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.setsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL, 0)  # only the groups joined on this socket
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
            s.bind(("0.0.0.0", port))
        except OSError as e:
            s.close()
            raise TransportError(f"cannot open the cells' multicast port {port} ({e.strerror})") from None
        s.setblocking(False)
        self._socks.append(s)
        self._cell_sock = s
        return _UdpCells(self, s, host, key_expr, capacity)

    def send_to(self, addr: tuple[str, int], data: bytes) -> bool:
        """One datagram to one address (a ground station); False if the kernel would not take it."""
        try:
            self.sock.sendto(data, addr)
            return True
        except OSError:
            self.send_errors += 1
            return False

    def prepare(self, key: str) -> None:
        if key != self.frames_key:
            self.control.prepare(key)

    # -- receiving ----------------------------------------------------------------------------
    def take_side(self, drain: bool = False) -> list[tuple[bytes, tuple[str, int]]]:
        """What waits for the ground-station handler (``drain``: read the socket first, when nothing else
        does: a socket that carries no frames)."""
        if drain:
            self.drain()
        side, out = self.side, []
        while side:
            out.append(side.popleft())
        return out

    def drain(self) -> list[tuple[bytes, int]]:
        """Every datagram waiting on the socket(s), as (payload, key id): the member sysid it claims if it
        comes from that member's address or from ``via``, UNCHECKED if it claims a member from anywhere else;
        the rest filed in ``side``."""
        if self.arrivals is not None:
            return self._drain_stamped()
        out: list[tuple[bytes, int]] = []
        for sock in self._socks:
            self._drain_sock(sock, out)
        return out

    def _drain_sock(self, sock: socket.socket, out: list) -> None:
        """``drain`` of one socket, one datagram at a time (``claimed_sysid`` inlined)."""
        recvfrom = sock.recvfrom
        n = 0
        one = self._file_one
        while True:
            try:
                data, addr = recvfrom(MAX_DATAGRAM_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # an ICMP error queued on the socket: nothing to read, go on
                continue
            n += 1
            one(data, addr, sock is self._cell_sock, out)
        self.received += n

    def _file_one(self, data: bytes, addr, cell: bool, out: list) -> None:
        """File one datagram from ``addr`` (``cell``: on the cells' port) into ``out`` or ``side``."""
        if addr == self._own:
            self.own_echoes += 1
            return
        if cell and addr not in self._sources:  # (the cells' port hears only the swarm's own)
            self.cells_foreign += 1
            return
        if len(data) >= 10 and data[0] == 0xFD:
            s = data[5]
            if 12 + data[1] + (13 if data[2] & 1 else 0) < len(data):  # several frames
                self._file(split_frames(data), addr, out)
                return
        elif len(data) >= 6 and data[0] == 0xFE:
            s = data[3]
            if not _one_frame(data):
                self._file(split_frames(data), addr, out)
                return
        else:
            s = -1
        if s >= 0 and self._is_member[s]:
            out.append((data, s if self._sources.get(addr) == s or addr in self._trusted else UNCHECKED))
        elif len(self.side) >= SIDE_CAPACITY:
            self.side_dropped += 1
        else:
            self.side.append((data, addr))

    def batch_slots(self) -> RecvSlots | None:
        """Slots to ``drain_slots`` into (room for two steps of every member's frames), or None where
        datagrams are read one at a time (no ``recvmmsg``, receive times kept, a member with two addresses,
        an address that is not IPv4)."""
        if not udp_batch.available() or self.arrivals is not None:
            return None
        try:
            self._filer = SlotFiler(
                [v for v in range(256) if self._is_member[v]],
                self._sources,
                None if isinstance(self._trusted, _Anywhere) else self._trusted,
                self._own,
                UNCHECKED,
            )
        except (ValueError, OSError):
            return None
        return RecvSlots(min(BATCH_SLOTS_MAX, 2 * (sum(self._is_member) + 8)), MAX_DATAGRAM_BYTES)

    def drain_slots(self, slots: RecvSlots) -> list[tuple[bytes, int]] | None:
        """``drain`` into ``slots`` (from ``batch_slots``): each member frame stays in its slot, its key id
        in ``slots.kids`` and where it is in ``slots.filed_starts`` (to ``slots.m``); None if all that was read was
        filed so.  Otherwise (a datagram to file one at a time; the slots full) the frames from there on,
        as ``drain`` gives them: they come after those filed."""
        filer = self._filer
        if filer is None:
            return self.drain()
        for j, sock in enumerate(self._socks):
            drained = False
            while not drained:
                lo = slots.n
                try:
                    got = slots.receive(sock.fileno())
                except OSError as e:  # (closed under us)
                    raise TransportError(f"the vehicle's UDP socket cannot be read ({e.strerror})") from None
                if not got:
                    break
                # fewer than the slots free: the socket held no more (a call to be told so is ~20 us of a
                # cold step; what comes meanwhile waits for the next look)
                drained = slots.n < slots.capacity
                self.received += got
                cell = sock is self._cell_sock
                filed = filer.file(slots, lo, slots.n, cell)
                if filed is None:  # this batch one datagram at a time, and the rest as drain reads it
                    out: list[tuple[bytes, int]] = []
                    for i in range(lo, slots.n):
                        self._file_one(slots.datagram(i), slots.address(i), cell, out)
                    slots.n = lo
                    for rest in self._socks[j:]:
                        self._drain_sock(rest, out)
                    return out
                echoes, foreign = filed
                self.own_echoes += echoes
                self.cells_foreign += foreign
                if slots.full:
                    out = []
                    for rest in self._socks[j:]:
                        self._drain_sock(rest, out)
                    return out
        return None

    def _file(self, frames: list[bytes], addr, out: list, t_ns: int | None = None) -> None:
        """File frames that came from ``addr`` as ``drain`` files one (``t_ns``: and keep each in
        ``arrivals`` with that receive time)."""
        member, sources, trusted, side = self._is_member, self._sources, self._trusted, self.side
        arrivals = self.arrivals if self.arrivals is not None else []  # (t_ns is given only where it is kept)
        for data in frames:
            s = claimed_sysid(data)
            if s >= 0 and member[s]:
                out.append((data, s if sources.get(addr) == s or addr in trusted else UNCHECKED))
                if t_ns is not None:
                    arrivals.append((t_ns, data))
            elif t_ns is not None and len(data) >= 10 and data[0] == 0xFD and addr in trusted:
                arrivals.append((t_ns, data))  # a corrupt sysid: still measured
            elif len(side) >= SIDE_CAPACITY:
                self.side_dropped += 1
            else:
                side.append((data, addr))

    def _drain_stamped(self) -> list[tuple[bytes, int]]:
        """``drain`` with each member's frame kept in ``arrivals`` with its datagram's kernel receive time."""
        out: list[tuple[bytes, int]] = []
        n = 0
        recvmsg = self.sock.recvmsg
        while True:
            try:
                data, anc, _, addr = recvmsg(MAX_DATAGRAM_BYTES, 64)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue
            n += 1
            self._file([data] if _one_frame(data) else split_frames(data), addr, out, kernel_time_ns(anc))
        self.received += n
        return out

    def take_arrivals(self) -> list[tuple[int, bytes]]:
        out, self.arrivals = self.arrivals, []
        return out or []

    def subscribe(self, key_expr: str, callback: Callable[[str, bytes], None]) -> None:
        if not key_expr.endswith("/mavlink"):
            self.control.subscribe(key_expr, without_frames(callback))
            return
        t = threading.Thread(target=self._receive_loop, args=(callback,), name="udp-receive", daemon=True)
        self._threads.append(t)
        t.start()

    def _receive_loop(self, callback: Callable[[str, bytes], None]) -> None:
        key = self._key
        while not self.closed:
            try:
                ready, _, _ = select.select(self._socks, [], [], 0.2)
            except (OSError, ValueError):  # closed under us
                return
            if ready:
                for data, s in self.drain():
                    callback(key[s], data)

    def subscribe_polled(self, key_expr: str, capacity: int = POLLED_CAPACITY) -> Polled:
        return DrainPolled(self, key_expr, capacity)

    def subscribe_run(self, keys: Keys, capacity: int = POLLED_CAPACITY) -> Polled:
        return DrainPolled(self, keys.all_frames, capacity, control_keys=(keys.clock, keys.control))

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for t in self._threads:
            t.join(timeout=1.0)
        for sock in self._socks:
            sock.close()


class _UdpCells(DrainPolled, CellPolled):
    """Range-limited delivery over UDP: one socket on the cells' port, in the multicast group of every
    cell listened to (link.cells.group_of; 9 at most, of the 20 Linux allows a socket), read with the
    endpoint's own."""

    def __init__(self, tr: UdpTransport, sock: socket.socket, host: str, key_expr: str, capacity: int):
        super().__init__(tr, key_expr, capacity)
        self._sock = sock
        self._iface = socket.inet_aton("0.0.0.0" if host == "0.0.0.0" else host)
        self._groups: dict[str, int] = {}  # group -> cells listened to that share it (cells 256 apart do)

    def _member(self, group: str, join: bool) -> None:
        opt = socket.IP_ADD_MEMBERSHIP if join else socket.IP_DROP_MEMBERSHIP
        try:
            self._sock.setsockopt(socket.IPPROTO_IP, opt, socket.inet_aton(group) + self._iface)
        except OSError as e:
            if join:
                raise TransportError(f"cannot join the multicast group {group} ({e.strerror})") from None

    def _join(self, cell: tuple[int, int]) -> None:
        g = group_of(cell)
        if not self._groups.get(g):
            self._member(g, True)
        self._groups[g] = self._groups.get(g, 0) + 1

    def _leave(self, cell: tuple[int, int]) -> None:
        g = group_of(cell)
        self._groups[g] -= 1
        if not self._groups[g]:
            del self._groups[g]
            self._member(g, False)

"""A UDP endpoint's datagrams read and filed many at a time: Linux's ``recvmmsg`` into preallocated slots,
filed as arrays by ``udp_transport``'s rules (docs/up.md: a vehicle's step over UDP).

A vehicle of forty hears 39 datagrams a step.  Read one ``recvfrom`` at a time, each is a bytes object, an
address tuple and the address printed as a string: ~2.7 us each, 105 us a step in a warm process, a third
of a vehicle's active time at 40 x 50 Hz (py-spy).  ``RecvSlots.receive`` reads them all in one call (35 us
warm), each into a slot of one buffer; ``SlotFiler`` files them in one compiled call (``file_k``: numpy
calls one by one cost more than the reads did, in a process whose caches are cold each step), and the
node decodes them from the buffer: no Python object is made per frame.

Each slot holds ``SLOT_BYTES`` (a MAVLink 2 frame is 280 bytes at most); a longer datagram (several
frames, from a router or a comms stack) goes on into an overflow area of its own, which is reserved but
never touched otherwise, so nothing is ever truncated.  Where ``recvmmsg`` is missing (not Linux, or a
libc without it) ``available()`` is False and the transport reads one datagram at a time, as before.
"""

from __future__ import annotations

import ctypes
import errno
import socket

import numpy as np
from numba import njit

__all__ = ["RecvSlots", "SlotFiler", "available", "addr_key", "warm_up", "KERNELS", "SLOT_BYTES"]

SLOT_BYTES = 512
_MSG_DONTWAIT = getattr(socket, "MSG_DONTWAIT", 0x40)
_NAME_BYTES = 16  # a sockaddr_in


class _Iovec(ctypes.Structure):
    _fields_ = [("base", ctypes.c_void_p), ("len", ctypes.c_size_t)]


class _Msghdr(ctypes.Structure):
    _fields_ = [
        ("name", ctypes.c_void_p),
        ("namelen", ctypes.c_uint32),
        ("iov", ctypes.c_void_p),
        ("iovlen", ctypes.c_size_t),
        ("control", ctypes.c_void_p),
        ("controllen", ctypes.c_size_t),
        ("flags", ctypes.c_int),
    ]


class _Mmsghdr(ctypes.Structure):
    _fields_ = [("hdr", _Msghdr), ("len", ctypes.c_uint)]


def _load():
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        f = libc.recvmmsg
    except (OSError, AttributeError):
        return None
    f.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, ctypes.c_void_p]
    f.restype = ctypes.c_int
    return f


_recvmmsg = _load()


def available() -> bool:
    """Whether datagrams can be read many at a time here."""
    return _recvmmsg is not None


class RecvSlots:
    """``capacity`` slots that datagrams are read into, many per call; ``n`` of them filled since ``reset``.

    Per filled slot i: its bytes start at ``i * SLOT_BYTES`` of ``buf`` (the first ``SLOT_BYTES`` there, any
    more in ``datagram(i)``); the frames filed (``SlotFiler.file``) are in ``frames``."""

    def __init__(self, capacity: int, max_bytes: int = 65_535):
        if _recvmmsg is None:
            raise OSError("recvmmsg is not available here")
        self.capacity = int(capacity)
        self.max_bytes = int(max_bytes)
        self.buf = np.zeros(self.capacity * SLOT_BYTES, dtype=np.uint8)
        self._ro = self.buf.view()
        self._ro.flags.writeable = False
        over = max(0, self.max_bytes - SLOT_BYTES)
        # reserved, never touched unless a datagram is longer than a slot (np.empty: no page is written)
        self._over = np.empty(self.capacity * max(over, 1), dtype=np.uint8)
        self._over_bytes = over
        self._names = np.zeros((self.capacity, _NAME_BYTES), dtype=np.uint8)
        self._iov = (_Iovec * (2 * self.capacity))()
        self._msgs = (_Mmsghdr * self.capacity)()
        base, obase, nbase = self.buf.ctypes.data, self._over.ctypes.data, self._names.ctypes.data
        for i in range(self.capacity):
            self._iov[2 * i].base, self._iov[2 * i].len = base + i * SLOT_BYTES, SLOT_BYTES
            self._iov[2 * i + 1].base, self._iov[2 * i + 1].len = obase + i * over, over
            h = self._msgs[i].hdr
            h.name, h.namelen = nbase + i * _NAME_BYTES, _NAME_BYTES
            h.iov, h.iovlen = ctypes.addressof(self._iov[2 * i]), 2 if over else 1
        self._msgs_at = ctypes.addressof(self._msgs)
        self._size = ctypes.sizeof(_Mmsghdr)
        view = np.frombuffer(memoryview(self._msgs).cast("B"), dtype=np.uint8).reshape(self.capacity, self._size)
        self._len = view[:, _Mmsghdr.len.offset : _Mmsghdr.len.offset + 4].view(np.uint32)[:, 0]
        self.n = 0
        # the frames filed (SlotFiler), in order: where each starts in buf, its length, its key id
        self.filed_starts = np.zeros(self.capacity, dtype=np.int64)
        self.filed_lens = np.zeros(self.capacity, dtype=np.int64)
        self.kids = np.zeros(self.capacity, dtype=np.int64)
        self.m = 0

    def reset(self) -> None:
        self.n = self.m = 0

    def __len__(self) -> int:
        return self.m

    def frames(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The frames filed: (the buffer, read-only, as a frame's bytes object would give it; starts, lens,
        key ids), each an array, in the order they came."""
        m = self.m
        return self._ro, self.filed_starts[:m], self.filed_lens[:m], self.kids[:m]

    def listed(self) -> list[tuple[bytes, int]]:
        """The frames filed as ``drain`` gives them: (bytes, key id)."""
        slots = (self.filed_starts[: self.m] // SLOT_BYTES).tolist()
        return [(self.datagram(i), k) for i, k in zip(slots, self.kids[: self.m].tolist())]

    @property
    def full(self) -> bool:
        return self.n >= self.capacity

    def receive(self, fd: int) -> int:
        """Read what waits on ``fd`` (non-blocking) into the free slots; how many came (0: none waits, or
        the slots are full).  An error the socket reports (an ICMP error of an earlier send) is read past."""
        n0 = self.n
        while self.n < self.capacity:
            got = _recvmmsg(fd, self._msgs_at + self.n * self._size, self.capacity - self.n, _MSG_DONTWAIT, None)
            if got > 0:
                self.n += got
                break  # (one call takes all that waits; the caller asks again until none does)
            err = ctypes.get_errno()
            if got == 0 or err in (errno.EAGAIN, errno.EWOULDBLOCK):
                break
            if err == errno.EINTR or err in (errno.ECONNREFUSED, errno.EHOSTUNREACH, errno.ENETUNREACH):
                continue
            raise OSError(err, errno.errorcode.get(err, str(err)))
        return self.n - n0

    def datagram(self, i: int) -> bytes:
        """Slot i's datagram as bytes (with what went on into its overflow, if it was longer than a slot)."""
        n, s = int(self._len[i]), i * SLOT_BYTES
        if n <= SLOT_BYTES:
            return self.buf[s : s + n].tobytes()
        o = i * self._over_bytes
        return self.buf[s : s + SLOT_BYTES].tobytes() + self._over[o : o + n - SLOT_BYTES].tobytes()

    def address(self, i: int) -> tuple[str, int]:
        """Slot i's sender as ``recvfrom`` gives it."""
        nm = self._names[i]
        return socket.inet_ntoa(nm[4:8].tobytes()), int(nm[2]) << 8 | int(nm[3])


def addr_key(addr: tuple[str, int]) -> int:
    """An IPv4 (host, port) as the one number ``file_k`` compares senders by."""
    return int(addr[1]) << 32 | int.from_bytes(socket.inet_aton(addr[0]), "big")


@njit(cache=True)
def _source(names, i):
    """Slot i's sender (its sockaddr_in) as port << 32 | ip: ``addr_key``'s."""
    ip = (np.int64(names[i, 4]) << 24) | (np.int64(names[i, 5]) << 16) | (np.int64(names[i, 6]) << 8) | names[i, 7]
    return (((np.int64(names[i, 2]) << 8) | names[i, 3]) << 32) | ip


@njit(cache=True)
def _known(sources, s):
    """Whether ``s`` is in the sorted ``sources``."""
    j = np.searchsorted(sources, s)
    return j < sources.shape[0] and sources[j] == s


@njit(cache=True)
def file_k(
    buf,
    slot_bytes,
    mlen,
    names,
    lo,
    hi,
    member,
    src_of,
    trusted,
    trust_all,
    own,
    sources,
    cells,
    unchecked,
    filed_starts,
    filed_lens,
    kids,
    m,
):
    """SlotFiler.file compiled: over slots lo..hi (their lengths ``mlen``, their senders' sockaddr ``names``,
    compared as ``port << 32 | ip``: ``addr_key``), either every frame of them filed (its start, length and key id from ``filed_starts[m]``,
    ``filed_lens[m]``, ``kids[m]``) and (m, echoes, foreign, True),
    or nothing filed and (m, 0, 0, False) if any datagram of them is not one to file so."""
    # one pass, nothing allocated (this runs at every poll): frames are filed from m on as they are looked
    # at, and a datagram not to file so returns the m it came with, so nothing counts as filed (what was
    # written past it is never read).  A slot's sender is compared as port << 32 | ip (``_source``)
    m0, echoes, foreign = m, 0, 0
    for i in range(lo, hi):
        s = _source(names, i)
        if s == own:
            echoes += 1
            continue
        if cells and not _known(sources, s):  # (the cells' port hears only the swarm's own)
            foreign += 1
            continue
        b, n = i * slot_bytes, np.int64(mlen[i])
        if n < 10 or buf[b] != 0xFD or not member[buf[b + 5]]:
            return m0, 0, 0, False
        if n > np.int64(buf[b + 1]) + (25 if buf[b + 2] & 1 else 12):  # several frames
            return m0, 0, 0, False
        sysid = buf[b + 5]
        ok = trust_all or src_of[sysid] == s
        if not ok:
            for t in trusted:
                if t == s:
                    ok = True
        filed_starts[m], filed_lens[m] = b, n
        kids[m] = sysid if ok else unchecked
        m += 1
    return m, echoes, foreign, True


KERNELS = ("file_k",)


class SlotFiler:
    """The filing rules of ``UdpTransport.drain`` as array operations over a batch of slots: own echoes and
    the cells' port's foreign datagrams dropped, a one-frame MAVLink 2 datagram that claims a member filed
    under that member (or UNCHECKED if it comes from elsewhere than the member's address or a trusted one).
    Anything else (a ground station's datagram, several frames in one, MAVLink 1) is not filed here: the
    batch it is in is then filed one datagram at a time by the transport, in order.

    ``sources``: a member's address -> its sysid (one address each); ``trusted``: addresses whose frames are
    their claimed member's (None: every address); ``own``: this endpoint's address; ``unchecked``: the key
    id of an unchecked frame."""

    def __init__(self, members, sources: dict, trusted, own, unchecked: int):
        self.member = np.zeros(256, dtype=np.bool_)
        self.member[[v for v in members if 0 <= v < 256]] = True
        self.src_of = np.full(256, -1, dtype=np.int64)
        for addr, v in sources.items():
            if self.src_of[v] != -1:
                raise ValueError(f"member {v} has more than one address")
            self.src_of[v] = addr_key(addr)
        self.source_keys = np.array(sorted(addr_key(a) for a in sources), dtype=np.int64)
        self.trust_all = trusted is None
        self.trusted = np.array(sorted(addr_key(a) for a in (trusted or ())), dtype=np.int64)
        self.own = addr_key(own) if own is not None else -1
        self.unchecked = unchecked

    def file(self, slots: RecvSlots, lo: int, hi: int, cells: bool) -> tuple[int, int] | None:
        """File the frames of slots lo..hi into ``slots`` (``filed_starts``, ``filed_lens``, ``kids``): (own echoes,
        foreign datagrams dropped), or None, nothing filed, if any datagram of them is not one to file so."""
        m, echoes, foreign, ok = file_k(
            slots.buf,
            SLOT_BYTES,
            slots._len,
            slots._names,
            lo,
            hi,
            self.member,
            self.src_of,
            self.trusted,
            self.trust_all,
            self.own,
            self.source_keys,
            cells,
            self.unchecked,
            slots.filed_starts,
            slots.filed_lens,
            slots.kids,
            slots.m,
        )
        if not ok:
            return None
        slots.m = m
        return echoes, foreign


def warm_up() -> None:
    """Compile (or load from the cache) the kernel once, with the argument types of real use."""
    if available():
        slots = RecvSlots(2, 2 * SLOT_BYTES)
        slots.n = 1
        SlotFiler([1], {("127.0.0.1", 1): 1}, (), ("127.0.0.1", 2), -1).file(slots, 0, 1, True)

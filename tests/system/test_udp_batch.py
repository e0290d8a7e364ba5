"""link.udp_batch: datagrams read many per ``recvmmsg`` into slots and filed as arrays, held to
``UdpTransport.drain`` (one ``recvfrom`` at a time), datagram by datagram.  Real UDP sockets on 127.0.0.1."""

import time
from typing import cast

import numpy as np
import pytest

from link import udp_batch
from link.polled import DrainPolled, listed
from link.transport import UNCHECKED, InMemoryBus, Keys
from link.udp_batch import SLOT_BYTES, RecvSlots
from link.udp_transport import PortPlan, UdpTransport, bind_udp, split_frames
from tests.system.test_udp import free_base
from vehicle.codec import Encoder

pytestmark = [
    pytest.mark.network,
    pytest.mark.skipif(not udp_batch.available(), reason="no recvmmsg on this platform"),
]
KEYS = Keys("b")


def _endpoint(plan, vid, ids, bus, port=None):
    """Vehicle ``vid``'s endpoint of the swarm ``ids`` at ``plan`` (on ``port`` instead of its own)."""
    return UdpTransport(
        bind_udp("127.0.0.1", plan.port_of(vid) if port is None else port),
        peers=[],
        frames_key=KEYS.frames(vid),
        key_of=KEYS.frames,
        members=set(ids),
        control=bus.transport(),
        sources={plan.addr_of(v): v for v in ids},
        unchecked_key=KEYS.unchecked_frames,
    )


def _read_all(tr: UdpTransport, batched: bool) -> tuple[list[tuple[bytes, int]], bool]:
    """What the port holds, as drain files it: (the frames, whether all were filed as arrays)."""
    time.sleep(0.02)
    if not batched:
        return tr.drain(), False
    slots = tr.batch_slots()
    assert slots is not None
    slots.reset()
    more = tr.drain_slots(slots)
    return slots.listed() + (more or []), more is None


def _datagrams(rng, senders, plan, ids):
    """A random mix of what a vehicle's port hears: members' frames from their own port and from
    elsewhere, its own echo, a ground station's, several frames in one, MAVLink 1, garbage, a long one."""
    enc = {v: Encoder(v) for v in (*ids, 200)}
    out = []
    for _ in range(int(rng.integers(1, 60))):
        v = int(rng.choice([1, 2]))  # (3 is the receiver)
        frame = enc[v].odometry(float(rng.random()), rng.normal(size=6), rng.normal(size=6))
        kind = int(rng.integers(0, 11))
        if kind <= 3:
            out.append((senders[v], frame))  # from its own port
        elif kind == 4:
            out.append((senders["other"], frame))  # from elsewhere: unchecked
        elif kind == 5:
            out.append(("self", frame))  # an echo of our own
        elif kind == 6:
            out.append((senders[v], enc[200].heartbeat()))  # claims no member: to the side
        elif kind == 7:
            out.append((senders[v], frame + enc[v].heartbeat()))  # several frames
        elif kind == 8:
            out.append((senders["other"], bytes(rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8))))
        elif kind == 9:
            out.append((senders[v], frame * 9))  # longer than a slot
        else:
            out.append((senders[v], bytes([0xFE, 9, 0, v, 1, 0]) + bytes(11)))  # MAVLink 1
    return out


@pytest.mark.parametrize("seed", range(6))
def test_slots_file_every_datagram_as_drain_does(seed):
    rng = np.random.default_rng(seed)
    ids = [1, 2, 3]
    base = free_base(11)
    plan = PortPlan("127.0.0.1", base)
    bus = InMemoryBus()
    a = _endpoint(plan, 3, ids, bus)
    b = _endpoint(plan, 3, ids, bus, port=base + 10)  # the same rules, a port of its own
    senders = {v: bind_udp("127.0.0.1", plan.port_of(v)) for v in (1, 2)}
    senders["other"] = bind_udp("127.0.0.1", 0)
    seen: list[int] = []
    try:
        for rounds in range(8):
            mix = _datagrams(rng, senders, plan, ids)
            plain = rounds % 2 == 0  # every other round only what slots file as arrays
            if plain:  # (one MAVLink 2 frame a datagram, claiming a member)
                mix = [
                    (s, d)
                    for s, d in mix
                    if s is not senders["other"] and d[:1] == b"\xfd" and d[5] in ids and split_frames(d) == [d]
                ]
            for tr in (a, b):
                for sock, data in mix:
                    (tr.sock if sock == "self" else sock).sendto(data, tr.sock.getsockname())
            (got_a, _), (got_b, as_arrays) = _read_all(a, False), _read_all(b, True)
            assert got_b == got_a
            full = len(mix) >= cast(RecvSlots, b.batch_slots()).capacity  # (then the rest one at a time)
            assert as_arrays or not plain or full
            assert [d for d, _ in b.take_side()] == [d for d, _ in a.take_side()]
            assert (b.received, b.own_echoes, b.side_dropped) == (a.received, a.own_echoes, a.side_dropped)
            seen += [k for _, k in got_a]
        assert a.own_echoes > 0 and UNCHECKED in seen and {1, 2} <= set(seen)
    finally:
        for tr in (a, b):
            tr.close()
        for s in senders.values():
            if not isinstance(s, str):
                s.close()


def test_a_poll_hands_on_arrays_and_a_ground_station_s_datagram_turns_it_to_lists():
    ids = [1, 2, 3]
    plan = PortPlan("127.0.0.1", free_base(3))
    bus = InMemoryBus()
    tr = _endpoint(plan, 3, ids, bus)
    senders = {v: bind_udp("127.0.0.1", plan.port_of(v)) for v in (1, 2)}
    polled = DrainPolled(tr, KEYS.all_frames, 64)
    f1, f2 = Encoder(1).odometry(0.0, np.ones(6), np.zeros(6)), Encoder(2).odometry(0.0, np.zeros(6), np.ones(6))
    try:
        senders[1].sendto(f1, plan.addr_of(3))
        senders[2].sendto(f2, plan.addr_of(3))
        time.sleep(0.02)
        frames, kids, rest = polled.gather({}, lambda key: -11, 2)
        assert isinstance(frames, RecvSlots) and kids is None and len(frames) == 2
        buf, starts, lens, ids_ = frames.frames()
        assert [buf[s : s + n].tobytes() for s, n in zip(starts, lens)] == [f1, f2] and ids_.tolist() == [1, 2]
        assert not buf.flags.writeable  # (one compiled signature with a bytes object's buffer)
        gcs = Encoder(200).heartbeat()
        senders[1].sendto(f1, plan.addr_of(3))
        senders[1].sendto(gcs, plan.addr_of(3))
        senders[2].sendto(f2, plan.addr_of(3))
        time.sleep(0.02)
        frames, kids, rest = polled.gather({}, lambda key: -11, 2)
        assert isinstance(frames, list) and listed(frames, kids) == ([f1, f2], [1, 2])
        assert [d for d, _ in tr.take_side()] == [gcs]
    finally:
        tr.close()
        for s in senders.values():
            s.close()


def test_a_datagram_longer_than_a_slot_is_read_whole():
    r = bind_udp("127.0.0.1", 0)
    s = bind_udp("127.0.0.1", 0)
    slots = RecvSlots(4)
    try:
        sizes = [1, SLOT_BYTES, SLOT_BYTES + 1, 60_000]
        for i, n in enumerate(sizes):
            s.sendto(bytes([i + 1]) * n, r.getsockname())
        time.sleep(0.02)
        assert slots.receive(r.fileno()) == 4 and slots.full and slots.receive(r.fileno()) == 0
        assert [slots.datagram(i) for i in range(4)] == [bytes([i + 1]) * n for i, n in enumerate(sizes)]
        assert {slots.address(i) for i in range(4)} == {s.getsockname()}
    finally:
        r.close()
        s.close()

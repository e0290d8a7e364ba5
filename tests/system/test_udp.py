"""link.udp_transport: exclusive ports, how datagrams are filed (by sender address and claimed sysid), and a
polled subscription that merges the socket with the control plane.  Real UDP sockets on 127.0.0.1."""

import socket
import threading
import time

import numpy as np
import pytest

from link.polled import listed
from link.transport import UNCHECKED, InMemoryBus, Keys, TransportError
from link.udp_transport import (
    PortPlan,
    UdpTransport,
    bind_udp,
    claimed_sysid,
    join_group,
    multicast_sender,
    parse_udp_endpoint,
    split_frames,
)
from vehicle.codec import Encoder

pytestmark = pytest.mark.network
KEYS = Keys("u")


def free_base(n: int = 4) -> int:
    """A base port with n + 1 free UDP ports above it."""
    for base in range(30000, 60000, 97):
        socks = []
        try:
            for v in range(1, n + 1):
                socks.append(bind_udp("127.0.0.1", base + v))
            return base
        except TransportError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free ports")


def transport(vid, plan, ids, control):
    sock = bind_udp("127.0.0.1", plan.port_of(vid))
    return UdpTransport(
        sock,
        peers=[plan.addr_of(v) for v in ids if v != vid],
        frames_key=KEYS.frames(vid),
        key_of=KEYS.frames,
        members=set(ids),
        control=control,
        sources={plan.addr_of(v): v for v in ids},
        unchecked_key=KEYS.unchecked_frames,
    )


def test_a_port_in_use_is_refused_not_shared():
    s = bind_udp("127.0.0.1", 0)
    port = s.getsockname()[1]
    with pytest.raises(TransportError, match=f"127.0.0.1:{port} .*is in use"):
        bind_udp("127.0.0.1", port, "vehicle 3")
    s.close()


def test_claimed_sysid_and_endpoints():
    assert claimed_sysid(Encoder(7).heartbeat()) == 7
    assert claimed_sysid(b"\xfe\x09\x00\x2a\x01\x00") == 42  # MAVLink 1
    assert claimed_sysid(b"junk") == -1
    assert parse_udp_endpoint("udpout:127.0.0.1:14550") == ("udpout", "127.0.0.1", 14550)
    assert parse_udp_endpoint("10.0.0.2:9") == ("udpout", "10.0.0.2", 9)
    with pytest.raises(ValueError, match="not a UDP endpoint"):
        parse_udp_endpoint("udpout:localhost")


def test_frames_reach_every_peer_filed_by_who_sent_them():
    ids = [1, 2, 3]
    plan = PortPlan("127.0.0.1", free_base(3))
    bus = InMemoryBus()
    trs = {v: transport(v, plan, ids, bus.transport()) for v in ids}
    try:
        frame = Encoder(1).heartbeat()
        trs[1].put(KEYS.frames(1), frame)
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        spoof = Encoder(2).heartbeat()
        stranger.sendto(spoof, plan.addr_of(3))  # claims sysid 2, from no address of 2's
        gcs = Encoder(200).heartbeat()
        stranger.sendto(gcs, plan.addr_of(3))  # no member's: for the ground-station side
        time.sleep(0.05)
        assert trs[2].drain() == [(frame, 1)]
        got = trs[3].drain()
        assert got == [(frame, 1), (spoof, UNCHECKED)]
        assert [d for d, _ in trs[3].take_side()] == [gcs]
        assert trs[1].drain() == []  # a vehicle is not its own peer
        stranger.close()
    finally:
        for t in trs.values():
            t.close()


def test_split_frames_by_their_own_lengths():
    a = Encoder(1).odometry(0.5, np.arange(6.0), np.zeros(6))
    b = Encoder(2).heartbeat()
    v1 = b"\xfe\x03\x00\x2a\x01\x00abc\x11\x22"  # a MAVLink 1 frame: 8 + 3 bytes
    signed = bytearray(Encoder(3).heartbeat())
    signed[2] |= 1  # flagged signed: 13 bytes more than its payload says
    signed += bytes(13)
    assert split_frames(a) == [a]
    assert split_frames(a + b + v1 + bytes(signed)) == [a, b, v1, bytes(signed)]
    assert split_frames(a + b"junk" + b) == [a, b"junk" + b]  # what starts no frame: kept whole, to the end
    assert split_frames(a + b[:5]) == [a, b[:5]]  # a frame cut short: a short piece
    assert split_frames(b"") == [] and split_frames(b"\xfd") == [b"\xfd"]
    rng = np.random.default_rng(5)
    for _ in range(2000):  # never more or fewer bytes than came, whatever came
        junk = rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes()
        if rng.random() < 0.5:
            junk = b"\xfd" + junk
        assert b"".join(split_frames(junk)) == junk


def test_a_datagram_of_several_frames_files_each_as_if_it_came_alone():
    ids = [1, 2, 3]
    plan = PortPlan("127.0.0.1", free_base(3))
    bus = InMemoryBus()
    trs = {v: transport(v, plan, ids, bus.transport()) for v in ids}
    stamped = UdpTransport(
        bind_udp("127.0.0.1", 0),
        peers=[],
        frames_key=KEYS.frames(9),
        key_of=KEYS.frames,
        members=set(ids),
        control=bus.transport(),
        stamp=True,
        trust_any=True,
    )
    try:
        f1, f2, gcs = (
            Encoder(1).heartbeat(),
            Encoder(2).odometry(1.0, np.ones(6), np.zeros(6)),
            Encoder(200).heartbeat(),
        )
        sender = trs[1].sock  # from vehicle 1's own address: its frame is its, 2's is unchecked
        sender.sendto(f1 + f2 + gcs, plan.addr_of(3))
        sender.sendto(f1 + f2 + gcs, stamped.sock.getsockname())
        time.sleep(0.05)
        assert trs[3].drain() == [(f1, 1), (f2, UNCHECKED)]
        assert [d for d, _ in trs[3].take_side()] == [gcs]
        assert stamped.drain() == [(f1, 1), (f2, 2)]  # a stack's delivery: each frame its claimed member's
        got = stamped.take_arrivals()
        # (a stack's frame claiming no member is kept for the measurement, as a corrupted sysid may be)
        assert [d for _, d in got] == [f1, f2, gcs] and got[0][0] == got[1][0] == got[2][0] > 0  # the datagram's time
        assert trs[3].received == 1 and stamped.received == 1  # datagrams
    finally:
        for t in trs.values():
            t.close()
        stamped.close()


def test_multicast_fan_out_reaches_every_member_once_per_send():
    ids = [1, 2, 3]
    base = free_base(3)
    plan = PortPlan("127.0.0.1", base)
    bus = InMemoryBus()
    trs = {}
    for v in ids:
        sock = bind_udp("127.0.0.1", plan.port_of(v))
        multicast_sender(sock, "127.0.0.1")
        trs[v] = UdpTransport(
            sock,
            peers=[("239.255.0.1", base)],
            frames_key=KEYS.frames(v),
            key_of=KEYS.frames,
            members=set(ids),
            control=bus.transport(),
            sources={plan.addr_of(v): v for v in ids},
            group_sock=join_group("127.0.0.1", "239.255.0.1", base),
        )
    try:
        frame = Encoder(2).heartbeat()
        trs[2].put(KEYS.frames(2), frame)
        time.sleep(0.05)
        for v in (1, 3):
            assert trs[v].drain() == [(frame, 2)] and trs[v].own_echoes == 0
        # the sender's own, looped back by the group, is dropped on arrival (as Zenoh never delivers a
        # session its own puts): counted, never handed on
        assert trs[2].drain() == [] and trs[2].own_echoes == 1 and trs[2].received == 1
    finally:
        for t in trs.values():
            t.close()


def test_cells_reach_only_their_listeners_and_the_cells_port_hears_only_the_swarm():
    ids = [1, 2, 3]
    base = free_base(3)
    plan = PortPlan("127.0.0.1", base)
    bus = InMemoryBus()
    trs, subs = {}, {}
    for v in ids:
        trs[v] = UdpTransport(
            bind_udp("127.0.0.1", plan.port_of(v)),
            peers=[],
            frames_key=KEYS.frames(v),
            key_of=KEYS.frames,
            members=set(ids),
            control=bus.transport(),
            sources={plan.addr_of(v): v for v in ids},
            unchecked_key=KEYS.unchecked_frames,
            cells_at=("127.0.0.1", base + 256),
        )
        subs[v] = trs[v].subscribe_cells(KEYS.all_frames)
    try:
        subs[1].listen(frozenset({(0, 0), (0, 1)}))
        subs[2].listen(frozenset({(5, 5)}))
        subs[3].listen(frozenset({(0, 1), (256, 1)}))  # (256, 1) shares (0, 1)'s group
        frame = Encoder(2).heartbeat()
        trs[2].put_cell(KEYS.frames(2), (0, 1), frame)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as outsider:  # not a vehicle's port
            outsider.sendto(Encoder(3).heartbeat(), ("127.0.0.1", base + 256))
        time.sleep(0.05)
        got = {v: trs[v].drain() for v in ids}
        assert got[1] == [(frame, 2)] and got[3] == [(frame, 2)] and got[2] == []
        assert sum(trs[v].cells_foreign for v in ids) == 1  # (one socket of the port took the unicast, and dropped it)
        subs[3].listen(frozenset({(256, 1)}))  # still in the group: one cell left of the two that share it
        subs[1].listen(frozenset({(0, 0)}))  # left
        trs[2].put_cell(KEYS.frames(2), (0, 1), frame)
        time.sleep(0.05)
        assert trs[1].drain() == [] and trs[3].drain() == [(frame, 2)]
        plain = transport(1, PortPlan("127.0.0.1", free_base(1)), [1], bus.transport())
        try:
            with pytest.raises(TransportError, match="cells_at"):
                plain.subscribe_cells(KEYS.all_frames)
        finally:
            plain.close()
    finally:
        for t in trs.values():
            t.close()


def _two_and_a_control_plane():
    """Vehicles 1 and 2 over UDP on loopback, their control sessions and the orchestrator's on one bus."""
    ids = [1, 2]
    plan = PortPlan("127.0.0.1", free_base(2))
    bus = InMemoryBus()
    return transport(1, plan, ids, bus.transport()), transport(2, plan, ids, bus.transport()), bus.transport()


def test_polled_gather_waits_for_frames_and_takes_control_messages_in_between():
    a, b, orchestrator = _two_and_a_control_plane()
    try:
        polled = b.subscribe_polled("swarm/u/**")
        frames = [Encoder(1).odometry(0.02 * k, np.zeros(6), np.zeros(6)) for k in range(3)]

        def later():
            time.sleep(0.1)
            a.put(KEYS.frames(1), frames[0])
            orchestrator.put(KEYS.clock, b'{"until": 5}')
            a.put(KEYS.frames(1), frames[1])

        threading.Thread(target=later).start()
        t0 = time.monotonic()
        payloads, kids, rest = polled.gather({}, lambda key: -10 if key == KEYS.clock else -11, 2, skip=-11)
        payloads, kids = listed(payloads, kids)
        waited = time.monotonic() - t0
        assert waited >= 0.09
        # the clock message ends the wait, with the frame that came before it; the next gather gets the other
        assert (payloads, kids) in (([frames[0]], [1]), (frames[:2], [1, 1]))
        assert rest == [(KEYS.clock, b'{"until": 5}')]
        if len(payloads) == 1:
            more, more_kids, _ = polled.gather({}, lambda key: -11, 1)
            assert listed(more, more_kids)[0] == [frames[1]]
        orchestrator.put(KEYS.frames(1), frames[2])  # a frame key on the control plane is no frame over UDP
        assert polled.poll() == []
    finally:
        a.close()
        b.close()


def test_the_run_queue_takes_the_clock_and_control_but_not_the_other_vehicles_status():
    """A lockstep vehicle's one queue over UDP (``subscribe_run``): its frames by UDP, the clock and
    control messages from the control plane, and nothing else of the run's: every vehicle's status went
    to every vehicle before (O(N^2) samples a status period, the final ones O(N) bytes each)."""
    a, b, orchestrator = _two_and_a_control_plane()
    try:
        polled = b.subscribe_run(KEYS)
        frame = Encoder(1).odometry(0.0, np.zeros(6), np.zeros(6))
        a.control.put(KEYS.status(1), b'{"id": 1, "state": "done"}')
        orchestrator.put(f"swarm/{KEYS.run}/1/gcs", b"a view")
        orchestrator.put(KEYS.clock, b'{"until": 5}')
        orchestrator.put(KEYS.control, b'{"fault": "x"}')
        a.put(KEYS.frames(1), frame)
        deadline, got = time.monotonic() + 5.0, []
        while len(got) < 3 and time.monotonic() < deadline:
            got += polled.poll()
            time.sleep(0.01)
        assert sorted(got) == sorted(
            [(KEYS.clock, b'{"until": 5}'), (KEYS.control, b'{"fault": "x"}'), (KEYS.frames(1), frame)]
        )
        time.sleep(0.05)
        assert polled.poll() == []
    finally:
        a.close()
        b.close()

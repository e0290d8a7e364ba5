"""The core of ``swarm-emu channel`` (swarm_emu.stack.channel._Channel), without sockets: every frame's fate
at every other vehicle is the link model's (counted, each fate), nothing is sent before its modelled
time, and the frames due together for one vehicle share datagrams of at most --pack-bytes, in order, or
go one a datagram with --pack-bytes 0."""

from __future__ import annotations

import time

import numpy as np
import pytest

from link.model import Delay, LinkParams, LinkReceiver, LinkSpec, Loss
from link.udp_transport import split_frames
from swarm_emu.stack.channel import _Channel
from vehicle.codec import Encoder

IDS = [1, 2, 3, 4, 5]


def frames(k: int) -> list[bytes]:
    return [Encoder(v).odometry(k * 0.02, np.array([3.0 * v, 0, 5, 0, 0, 0]), np.zeros(6)) for v in IDS]


@pytest.mark.parametrize("pack_bytes", [0, 400, 1400])
def test_due_frames_are_packed_per_vehicle_in_order_and_none_is_lost(pack_bytes):
    ch = _Channel(IDS, LinkSpec(), log=True, truth_fed=False)
    t_in = time.time() - 1.0  # all due
    sent_in = []
    for k in range(6):
        for f in frames(k):
            ch.frame(f, t_in)
            sent_in.append(f)
    got: dict[int, list[bytes]] = {v: [] for v in IDS}
    sizes = []

    def send(dst, data):
        sizes.append(len(data))
        got[dst].extend(split_frames(data))
        return True

    ch.deliver_due(send, pack_bytes)
    for v in IDS:  # every other vehicle's frames, in the order they came
        assert got[v] == [f for f in sent_in if f[5] != v]
    c = ch.all_counts()
    assert c["delivered"] == c["sent"] == 6 * 5 * 4 and c["frames_in"] == 30
    assert len(ch.done) == c["sent"] and ch.heap == []
    one = len(sent_in[0])
    if pack_bytes == 0:
        assert c["datagrams"] == c["sent"] and set(sizes) == {one}
    else:
        assert max(sizes) <= pack_bytes and c["datagrams"] == 5 * -(-24 // (pack_bytes // one))


def test_fates_are_the_link_models_and_nothing_leaves_before_its_time():
    spec = LinkSpec(
        default=LinkParams(range_m=10, delay=Delay(300, 20, "normal"), loss=Loss("bernoulli", p=0.3)), seed=9
    )
    now = [1000.0]
    ch = _Channel(IDS, spec, log=False, truth_fed=False, wall=lambda: now[0])
    ref = {v: LinkReceiver(spec, v) for v in IDS}
    t_in = now[0]
    want = {}
    for k in range(40):
        for f in frames(k):
            ch.frame(f, t_in)
    heard = set()
    for k in range(40):  # the same frames, decided by each receiver's LinkReceiver
        for v in IDS:
            p = (3.0 * v, 0.0, 5.0)
            heard.add(v)
            for d in IDS:
                if d != v:  # (a receiver not heard from yet: taken to be where the sender is)
                    r = ref[d].decide(v, k, k * 0.02, len(frames(0)[0]), p, (3.0 * d, 0.0, 5.0) if d in heard else p)
                    want[r.reason] = want.get(r.reason, 0) + 1
    c = ch.all_counts()
    assert {r: c.get(r, 0) for r in want} == want and {"delivered", "lost", "out_of_range"} <= set(want)
    sent = []
    ch.deliver_due(lambda dst, data: sent.append(data) or True, 1400)
    assert sent == []  # 300 ms + jitter: none due yet
    now[0] += 0.15
    ch.deliver_due(lambda dst, data: sent.append(data) or True, 1400)
    assert sent == []  # (300 ms less 7.5 sigma: 150 ms)
    now[0] += 0.3
    ch.deliver_due(lambda dst, data: sent.append(data) or True, 1400)
    assert sum(len(split_frames(d)) for d in sent) == c["delivered"]


def test_a_zenoh_sample_of_several_frames_is_taken_frame_by_frame():
    import queue

    from vehicle.loop import _Arrivals

    a, inbox = _Arrivals(), queue.Queue()
    f = frames(0)
    a.on_sample(inbox, "swarm/r/3/rx", f[0] + f[1])
    a.on_sample(inbox, "swarm/r/3/rx", b"")
    got = a.take_arrivals()
    assert [d for _, d in got] == [f[0], f[1], b""] and got[0][0] == got[1][0]
    assert [inbox.get_nowait() for _ in range(3)] == [
        ("swarm/r/3/rx", f[0]),
        ("swarm/r/3/rx", f[1]),
        ("swarm/r/3/rx", b""),
    ]

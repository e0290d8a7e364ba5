"""vehicle.linkbatch (the link model compiled, one frame at many receivers) against link.model.LinkReceiver
(the reference, one frame at one receiver): the same fate and the same delay, bit for bit, for every
loss model, jitter distribution, override, modem and fault kind."""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest

from link.model import REASONS, Delay, LinkFault, LinkParams, LinkReceiver, LinkSpec, Loss, Override
from vehicle.linkbatch import LinkTable

IDS = [1, 2, 3, 4, 5, 6]
ALL = frozenset((a, b) for a in IDS for b in IDS if a != b)

SPECS = {
    "ideal": LinkSpec(),
    "bernoulli-normal": LinkSpec(
        default=LinkParams(range_m=40, delay=Delay(30, 5, "normal"), loss=Loss("bernoulli", p=0.2)), seed=3
    ),
    "gilbert-pareto": LinkSpec(
        default=LinkParams(
            range_m=35,
            delay=Delay(10, 8, "pareto"),
            loss=Loss("gilbert-elliott", p=0.1, r=0.3, loss_bad=0.9, loss_good=0.02),
        ),
        seed=4,
    ),
    "ramp-acoustic-paretonormal": LinkSpec(
        default=LinkParams(
            range_m=45,
            delay=Delay(5, 3, "paretonormal", sound_speed_mps=1500),
            loss=Loss("range", loss_start_m=10, loss_at_range=0.6),
        ),
        seed=5,
    ),
    "modem-uniform": LinkSpec(
        default=LinkParams(range_m=60, delay=Delay(2, 1, "uniform"), bit_rate_bps=9600, queue_frames=1), seed=6
    ),
    "overrides": LinkSpec(
        default=LinkParams(range_m=50, delay=Delay(20, 2, "normal")),
        overrides=(
            Override(frozenset({1, 2}), None, LinkParams(range_m=20, loss=Loss("bernoulli", p=0.5))),
            Override(
                None, frozenset({4}), LinkParams(range_m=70, delay=Delay(1, 0), bit_rate_bps=20000, queue_frames=0)
            ),
            Override(frozenset({3}), frozenset({5}), LinkParams(delay=Delay(3, 9, "pareto"))),
        ),
        seed=7,
    ),
    "faults": LinkSpec(
        default=LinkParams(
            range_m=55,
            delay=Delay(15, 4, "normal"),
            loss=Loss("gilbert-elliott", p=0.05, r=0.5, loss_bad=1.0, loss_good=0.0),
        ),
        seed=8,
        faults=(
            LinkFault("delay_spike", 0.5, 1.5, ALL, extra_delay_ms=200),
            LinkFault("loss_burst", 1.0, 2.0, frozenset({(1, 2), (2, 1), (3, 4)}), loss=0.7),
            LinkFault("reorder", 0.2, 3.0, ALL, loss=0.3, extra_delay_ms=40),
            LinkFault("duplicate", 0.0, 3.0, ALL, loss=0.25, extra_delay_ms=7),
            LinkFault("partition", 2.0, 2.5, frozenset({(1, 5), (5, 1), (2, 6)})),
            LinkFault("one_way", 2.2, 2.8, frozenset({(3, 1)})),
            LinkFault("blackout", 2.7, 2.9, frozenset((a, 6) for a in IDS)),
        ),
    ),
}


@pytest.mark.parametrize("name", list(SPECS))
def test_fates_and_delays_are_link_receivers_bit_for_bit(name):
    spec = SPECS[name]
    refs = {d: LinkReceiver(spec, d) for d in IDS}
    table = LinkTable(spec, IDS)
    rng = np.random.default_rng(zlib.crc32(name.encode()))  # (not hash(): a str's differs from run to run)
    pos = rng.uniform(-30, 30, (len(IDS), 3))
    n, seen = 0, set()
    for k in range(400):  # past the table's 64-frame blocks of uniforms, several times
        t = k * 0.0075
        pos += rng.normal(0, 0.4, pos.shape)
        for i, src in enumerate(IDS):
            others = np.array([j for j in range(len(IDS)) if j != i], dtype=np.int64)
            nbytes = int(rng.integers(40, 300))
            reason, delay, copy = table.decide(src, t, nbytes, pos[i], pos[others], others)
            for e, j in enumerate(others.tolist()):
                r = refs[IDS[j]]
                want = r.decide(src, k & 255, t, nbytes, tuple(pos[i]), tuple(pos[j]))
                assert REASONS[reason[e]] == want.reason, (k, src, IDS[j])
                if want.delivered:
                    assert delay[e] == want.delay_s, (k, src, IDS[j], delay[e], want.delay_s)
                    want_copy = math.nan if r.copy_s is None else r.copy_s
                    assert (math.isnan(copy[e]) and math.isnan(want_copy)) or copy[e] == want_copy
                else:
                    assert math.isnan(delay[e])
                seen.add(want.reason)
                n += 1
    assert n == 400 * len(IDS) * (len(IDS) - 1)
    expect = {
        "ideal": {"delivered"},
        "bernoulli-normal": {"delivered", "lost", "out_of_range"},
        "modem-uniform": {"delivered", "queue_full"},
        "faults": {"delivered", "lost", "loss_burst", "partition", "one_way", "blackout", "out_of_range"},
    }
    assert expect.get(name, {"delivered"}) <= seen, seen  # the cases the spec is there for did come up


def test_unknown_pairs_of_a_fault_are_ignored_and_every_receiver_subset_works():
    spec = LinkSpec(
        default=LinkParams(range_m=100, delay=Delay(10, 2, "normal")),
        seed=2,
        faults=(LinkFault("partition", 0.0, 1.0, frozenset({(1, 99), (99, 2), (1, 3)})),),
    )
    table, ref = LinkTable(spec, IDS), {d: LinkReceiver(spec, d) for d in IDS}
    p = np.zeros((len(IDS), 3))
    for k in range(100):
        dis = np.array([2, 4] if k % 2 else [1, 2, 3, 4, 5], dtype=np.int64)  # receivers 3, 5 / 2..6
        reason, delay, _ = table.decide(1, k * 0.02, 100, p[0], p[dis], dis)
        for e, j in enumerate(dis.tolist()):
            want = ref[IDS[j]].decide(1, k, k * 0.02, 100, tuple(p[0]), tuple(p[j]))
            assert REASONS[reason[e]] == want.reason
            assert (delay[e] == want.delay_s) or (math.isnan(delay[e]) and math.isnan(want.delay_s))

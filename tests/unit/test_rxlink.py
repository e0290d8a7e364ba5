"""vehicle.rxlink (the link model compiled for one receiver: a vehicle's whole link path in two calls a
step) against the reference path (link.model.LinkReceiver frame by frame, vehicle.delivery's heap): the
same decisions, records, deliveries, states and books, bit for bit, for every loss model, jitter
distribution, override, modem and fault kind, over the specs test_linkbatch holds and random ones."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from link.cells import Cells
from link.model import (
    DECISION_DTYPE,
    FAULT_KINDS,
    JITTER_DISTRIBUTIONS,
    Delay,
    LinkFault,
    LinkParams,
    LinkSpec,
    Loss,
    Override,
)
from tests.conftest import same_records
from tests.unit.test_linkbatch import IDS, SPECS
from vehicle.codec import Encoder
from vehicle.consensus import Gains
from vehicle.delivery import ReferenceLink
from vehicle.dynamics import Limits
from vehicle.node import Node, NodeConfig
from vehicle.rxlink import RxLink

H_S = 0.02


def random_params(rng: np.random.Generator) -> LinkParams:
    model = rng.choice(["none", "bernoulli", "gilbert-elliott", "range"])
    range_m = float(rng.uniform(15, 60))
    loss = {
        "none": lambda: Loss(),
        "bernoulli": lambda: Loss("bernoulli", p=float(rng.uniform(0, 0.6))),
        "gilbert-elliott": lambda: Loss(
            "gilbert-elliott",
            p=float(rng.uniform(0, 0.3)),
            r=float(rng.uniform(0.1, 1)),
            loss_bad=float(rng.uniform(0.5, 1)),
            loss_good=float(rng.uniform(0, 0.1)),
        ),
        "range": lambda: Loss("range", loss_start_m=range_m / 3, loss_at_range=float(rng.uniform(0.2, 1))),
    }[model]()
    jitter = float(rng.choice([0.0, rng.uniform(0.5, 15)]))
    delay = Delay(
        float(rng.uniform(0, 60)),
        jitter,
        str(rng.choice(JITTER_DISTRIBUTIONS)) if jitter else None,
        1500.0 if rng.random() < 0.3 else None,
    )
    modem = rng.random() < 0.35
    return LinkParams(
        range_m=range_m,
        delay=delay,
        loss=loss,
        bit_rate_bps=float(rng.uniform(4000, 40000)) if modem else None,
        queue_frames=int(rng.integers(0, 4)) if modem else None,
    )


def random_spec(seed: int) -> LinkSpec:
    rng = np.random.default_rng(seed)
    pairs = [(a, b) for a in IDS for b in IDS if a != b]
    overrides = tuple(
        Override(frozenset(rng.choice(IDS, 2, replace=False).tolist()), None, random_params(rng))
        for _ in range(int(rng.integers(0, 3)))
    )
    faults = []
    for _ in range(int(rng.integers(0, 5))):
        t0 = float(rng.uniform(0, 3))
        hit = frozenset(pairs[i] for i in rng.choice(len(pairs), int(rng.integers(1, len(pairs))), replace=False))
        faults.append(
            LinkFault(
                str(rng.choice(FAULT_KINDS)),
                t0,
                t0 + float(rng.uniform(0.1, 2)),
                hit,
                loss=float(rng.uniform(0.1, 1)),
                extra_delay_ms=float(rng.uniform(1, 300)),
            )
        )
    default = random_params(rng)
    longest = max([default.range_m] + [o.params.range_m for o in overrides])
    # range-limited delivery on half of them (drawn last: the specs before it stay as they were)
    cells = Cells(range_m=longest, margin_m=float(rng.uniform(0.5, 3))) if rng.random() < 0.5 else None
    return LinkSpec(default=default, overrides=overrides, seed=seed, faults=tuple(faults), cells=cells)


def nodes(spec: LinkSpec, dst: int, path: str) -> Node:
    cfg = NodeConfig(
        vid=dst,
        h_s=H_S,
        steps=10_000,
        offsets_m={v: (0.0, 0.0, 0.0) for v in IDS},
        gains=Gains(1.0, 1.0, 0.3, 0.3),
        limits=Limits(),
        link=spec,
        link_path=path,
        stale_s=10.0,
    )
    return Node(cfg, np.zeros(6), np.zeros(6))


def drive(spec: LinkSpec, dst: int, seed: int, steps: int = 260):
    """Two nodes (compiled, reference) fed the same frames (several senders, batches of a few steps, some
    stamped ahead of the receiver), stepped alike; everything each holds compared after every step."""
    rng = np.random.default_rng(seed)
    compiled, reference = nodes(spec, dst, "compiled"), nodes(spec, dst, "reference")
    assert isinstance(compiled.rxlink, RxLink) and isinstance(reference.rxlink, ReferenceLink)
    encoders = {v: Encoder(v) for v in IDS if v != dst}
    pos = {v: rng.uniform(-30, 30, 3) for v in IDS}
    seen = set()
    recs_c, recs_r = [], []
    for k in range(steps):
        frames, kids = [], []
        for v, enc in encoders.items():
            if rng.random() < 0.9:
                pos[v] = pos[v] + rng.normal(0, 0.5, 3)
                ahead = int(rng.integers(0, 3))  # a state of a step to come: held until its time
                eta = np.concatenate([pos[v], rng.normal(0, 0.2, 3)])
                frames.append(enc.odometry((k + ahead) * H_S, eta, rng.normal(0, 0.5, 6)))
                kids.append(v)
        order = rng.permutation(len(frames))
        frames, kids = [frames[i] for i in order], [kids[i] for i in order]
        for nd in (compiled, reference):
            nd.receive_batch(frames, kids)
        for nd in (compiled, reference):
            nd.eta[:3] = pos[dst]
            nd.step()
        pos[dst] = pos[dst] + rng.normal(0, 0.5, 3)
        assert np.array_equal(compiled.cur_usec, reference.cur_usec), k
        assert np.array_equal(compiled.cur_fields, reference.cur_fields), k
        assert np.array_equal(np.sort(compiled.just_delivered), np.sort(reference.just_delivered)), k
        assert np.array_equal(compiled.eta, reference.eta) and np.array_equal(compiled.eta_dot, reference.eta_dot), k
        for nd, out in ((compiled, recs_c), (reference, recs_r)):
            r = nd.take_decisions()
            out.append(r if r is not None else np.zeros(0, dtype=DECISION_DTYPE))
        assert same_records(recs_c[-1], recs_r[-1]), k
    assert compiled.accounting() == reference.accounting()
    rec = np.concatenate(recs_c)
    seen = {int(x) for x in rec["reason"]}
    return rec, seen, compiled


@pytest.mark.parametrize("name", list(SPECS))
def test_a_vehicles_compiled_link_path_is_the_references_bit_for_bit(name):
    from link.model import REASONS

    rec, seen, node = drive(SPECS[name], dst=5, seed=sum(map(ord, name)))  # (5: the partition cuts 1 -> 5)
    assert len(rec) > 500
    books = node.accounting()
    assert all(
        row["admitted"] == sum(v for f, v in row.items() if f not in ("admitted", "duplicate"))
        for row in books.values()
    )
    want = {
        "faults": {"delivered", "lost", "partition"},
        "modem-uniform": {"delivered", "queue_full"},
        "bernoulli-normal": {"delivered", "lost", "out_of_range"},
    }.get(name, {"delivered"})
    assert want <= {REASONS[c] for c in seen}, {REASONS[c] for c in seen}


@pytest.mark.parametrize("seed", range(12))
def test_the_compiled_path_holds_over_random_link_specs(seed):
    spec = random_spec(seed)
    drive(spec, dst=int(IDS[seed % len(IDS)]), seed=seed, steps=200)


def test_range_limited_delivery_forgets_the_same_frames_on_both_paths():
    """Frames from senders beyond the cells decided are never heard on the compiled path as on the
    reference: no record, no draw, and taken out of the books' admitted (which still balance)."""
    spec = LinkSpec(
        default=LinkParams(range_m=12.0, delay=Delay(5, 3, "normal"), loss=Loss("bernoulli", p=0.2)),
        seed=4,
        cells=Cells(range_m=12.0, margin_m=1.0),
    )
    rec, _, node = drive(spec, dst=3, seed=4)
    plain = drive(dataclasses.replace(spec, cells=None), dst=3, seed=4)[0]
    assert 0 < len(rec) < 0.8 * len(plain)  # (senders wander over 60 m: most of the time beyond the cells)
    books = node.accounting()
    assert all(row["admitted"] == sum(v for f, v in row.items() if f != "admitted") for row in books.values())


def test_uniforms_drawn_in_blocks_are_the_pairs_stream_however_they_are_consumed():
    """Frames decided one at a time or many at once (past a block's end) use the same uniforms."""
    spec = LinkSpec(default=LinkParams(range_m=100, delay=Delay(5, 3, "normal"), loss=Loss("bernoulli", p=0.3)), seed=9)
    a, b = RxLink(spec, IDS, 3), RxLink(spec, IDS, 3)
    f = np.zeros((1, 13))
    for i in range(300):
        a.hold(np.array([0]), np.array([i & 255]), np.array([i * 1000]), f, np.array([100]))
        a.decide(i * 1000, np.zeros(3))
    b.hold(
        np.zeros(300, dtype=np.int64),
        np.arange(300) & 255,
        np.arange(300) * 1000,
        np.zeros((300, 13)),
        np.full(300, 100),
    )
    b.decide(300 * 1000, np.zeros(3))
    assert same_records(a.take_log(), b.take_log())


def test_a_modem_queue_longer_than_the_ring_grows_it_and_stays_the_references():
    spec = LinkSpec(default=LinkParams(range_m=100, bit_rate_bps=1000.0, queue_frames=50), seed=1)
    rec, seen, node = drive(spec, dst=1, seed=4, steps=120)
    assert node.rxlink.ends.shape[1] > 16  # (the ring started at 16 transmissions)
    assert math.isfinite(rec["delay_s"][rec["reason"] == 0].max())


def test_senders_in_step_are_topped_up_in_turn_never_all_in_one_step(monkeypatch):
    """Thirty-nine senders whose frames come every step all used to run out of uniforms at the same step
    (every block's length), each a draw and a stop of the kernel in that one step; topped up in turn, a
    steady swarm's step draws for at most a few, and the decisions are the same as drawn on demand."""
    import vehicle.rxlink as rxl

    ids = np.arange(1, 41)
    spec = LinkSpec(
        default=LinkParams(range_m=1e4, delay=Delay(20, 2, "normal"), loss=Loss("bernoulli", p=0.05)), seed=3
    )
    f = np.zeros((39, 13))
    slots = np.arange(1, 40)

    def run(top_up: bool):
        rx, draws = RxLink(spec, ids, 1), []
        if not top_up:
            monkeypatch.setattr(rx, "_top_up", lambda: None)
        real = rx._draw
        monkeypatch.setattr(rx, "_draw", lambda s: (draws.append(k), real(s)))
        for k in range(5 * rxl._B):
            rx.hold(slots, np.full(39, k & 255), np.full(39, k * 20000), f, np.full(39, 100))
            rx.decide(k * 20000, np.zeros(3))
        per_step = np.bincount(draws, minlength=5 * rxl._B)
        return rx.take_log(), per_step

    on_demand, spikes = run(False)
    in_turn, spread = run(True)
    assert spikes[1:].max() == 39  # (the old way: every sender at once)
    assert spread[1:].max() <= math.ceil(2 * 40 / rxl._B)
    assert same_records(on_demand, in_turn)

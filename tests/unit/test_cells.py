"""Range-limited delivery (link.cells): the geometry that keeps every frame in range heard, the rule the
node and ``sim`` share, and the scenario errors that keep it from cutting what it cannot.

The real transports under it (per-cell Zenoh keys, per-cell multicast groups) are tested in
tests/system/test_cells_up.py, lockstep ``up`` against ``sim`` and real time against the trajectories."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import yaml

from link.cells import Cells, cell_name, group_of
from swarm_emu.errors import ScenarioError
from swarm_emu.scenario import load_scenario, parse_scenario
from swarm_emu.sim import simulate
from tests.conftest import SCENARIOS


@pytest.mark.parametrize("seed", range(5))
def test_every_sender_in_range_is_in_a_decided_cell_and_listened_to_after_a_step(seed):
    rng = np.random.default_rng(seed)
    cells = Cells(range_m=float(rng.uniform(5, 50)), margin_m=float(rng.uniform(0.1, 5)))
    for _ in range(200):
        me = rng.uniform(-500, 500, size=3)
        # senders anywhere within range (at the rim too), as their frames carry them (float32)
        ang, r = rng.uniform(0, 2 * np.pi, 64), cells.range_m * np.sqrt(rng.uniform(0, 1, 64))
        r[:4] = cells.range_m
        pos = np.column_stack([me[0] + r * np.cos(ang), me[1] + r * np.sin(ang)]).astype(np.float32).astype(float)
        assert cells.decided(pos, me).all()
        sender_cells = {cells.own_cell(p) for p in pos}
        # the receiver moved up to the margin since it last followed its cells: still listening to them all
        step = rng.normal(size=2)
        step *= rng.uniform(0, cells.margin_m) / np.linalg.norm(step)
        before = cells.listened(me[:2] - step)
        assert sender_cells <= before and sender_cells <= cells.listened(me)
        assert len(before) <= 9  # (UDP: 9 groups of the 20 a Linux socket may join)


def test_far_senders_are_not_decided_and_a_cell_is_what_the_frame_says():
    cells = Cells(range_m=30.0, margin_m=2.0)
    assert cells.size_m == 34.0 and cells.decide_m == 32.0 and cells.listen_m == 34.0
    far = np.array([[200.0, 0.0], [0.0, -200.0], [99.0, 99.0]])
    assert not cells.decided(far, np.zeros(3)).any()
    # a sender just over a cell's edge in float64 but on it in float32 is in the cell its frame says
    x = float(np.nextafter(np.float32(34.0), np.float32(0)))  # the float32 below 34
    assert cells.own_cell([x + 1e-9, 0.0, 0.0]) == cells.cell_of(float(np.float32(x + 1e-9)), 0.0)
    assert cell_name((-3, 4)) == "c-3_4" and group_of((-1, 257)) == "239.193.255.1"
    with pytest.raises(ValueError, match="finite range"):
        Cells(range_m=math.inf, margin_m=1.0)


def _field(**link) -> dict:
    """The shipped field-cells.yaml, shorter, with these link keys laid over its link."""
    data = yaml.safe_load((SCENARIOS / "field-cells.yaml").read_text())
    data["duration_s"] = 6
    data["link"].update(link)
    return data


def test_over_an_ideal_link_cells_change_nothing_on_the_node_path():
    data = _field(delay={"base_ms": 0, "jitter_ms": 0}, loss={"model": "none"})
    del data["link"]["cells"]
    plain = simulate(parse_scenario(copy.deepcopy(data)), engine="compiled")
    data["link"]["cells"] = {"margin_m": 2.0}
    cut = simulate(parse_scenario(data), engine="compiled")
    assert np.array_equal(plain.eta, cut.eta) and np.array_equal(plain.eta_dot, cut.eta_dot)
    # what the cells cut was never in range: fewer out-of-range decisions, the same deliveries
    assert cut.link["delivered"] == plain.link["delivered"]
    assert cut.link["dropped"]["out_of_range"] < plain.link["dropped"]["out_of_range"]
    assert cut.accounting["balanced"]


def test_the_compiled_and_reference_paths_cut_the_same_frames():
    sc = parse_scenario(_field())
    a, b = simulate(sc, engine="compiled"), simulate(sc, engine="reference")
    assert np.array_equal(a.eta, b.eta) and a.link == b.link
    assert a.accounting["balanced"] and b.accounting["balanced"]
    # far frames are not decided at all: fewer decisions than every ordered pair at every step
    n, steps = sc.count, round(sc.duration_s * sc.rate_hz)
    assert a.link["frames"] < 0.8 * n * (n - 1) * steps


@pytest.mark.parametrize(
    "link,where,says",
    [
        ({"range_m": ".inf"}, "link.cells", "finite range_m"),
        ({"cells": {"margin_m": 0.05}}, "link.cells.margin_m", "moves in a step"),
        ({"cells": {"margin_m": -1}}, "link.cells.margin_m", ""),
    ],
)
def test_cells_that_cannot_hold_are_errors_at_their_key(write_yaml, link, where, says):
    data = yaml.safe_load((SCENARIOS / "field-cells.yaml").read_text())
    data["link"].update({k: (math.inf if v == ".inf" else v) for k, v in link.items()})
    with pytest.raises(ScenarioError) as e:
        load_scenario(write_yaml(data))
    assert where in str(e.value) and says in str(e.value)


def test_cells_are_refused_where_a_router_or_a_stream_carries_the_frames(write_yaml):
    data = yaml.safe_load((SCENARIOS / "field-cells.yaml").read_text())
    data["transport"] = "mavlink"
    data["mavlink"] = {"via": "127.0.0.1:14550"}
    with pytest.raises(ScenarioError, match="cannot cut what a router"):
        load_scenario(write_yaml(data))


def test_the_in_memory_bus_delivers_by_cell_as_the_real_transports_do():
    from link.transport import InMemoryBus, Keys

    bus, keys = InMemoryBus(), Keys("m")
    a, b = bus.transport(), bus.transport()
    heard = b.subscribe_cells(keys.all_frames)
    heard.listen(frozenset({(0, 0), (1, 0)}))
    a.put_cell(keys.frames(1), (1, 0), b"x")
    a.put_cell(keys.frames(1), (5, 5), b"far")
    assert heard.poll() == [("swarm/m/1/mavlink/c1_0", b"x")]
    heard.listen(frozenset({(5, 5)}))  # the old cells left, the new one joined
    a.put_cell(keys.frames(1), (1, 0), b"gone")
    a.put_cell(keys.frames(1), (5, 5), b"near")
    assert heard.poll() == [("swarm/m/1/mavlink/c5_5", b"near")] and heard.cells == {(5, 5)}

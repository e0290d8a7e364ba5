"""Per-pair link overrides over an ideal link: the fast path applies every pair's own range.

The vectorised simulator, the node path and the general link model (every frame through
``link.model.LinkReceiver``) must give the same trajectory bit for bit for any set of overrides, and
so must lockstep ``up``.  A range override must also *do* something: an isolated vehicle feels no
control at all.
"""

import copy

import numpy as np
import pytest
import yaml

from swarm_emu.cli import main
from swarm_emu.results.runfolder import read_trajectory
from swarm_emu.scenario import load_scenario, parse_scenario
from swarm_emu.sim import simulate
from tests.conftest import SCENARIOS, exit_of

SEVEN = yaml.safe_load((SCENARIOS / "seven.yaml").read_text())


def seven(duration_s: float, pairs: list[dict]) -> dict:
    d = copy.deepcopy(SEVEN)
    d["duration_s"] = duration_s
    d["link"]["pairs"] = pairs
    return d


def random_pairs(rng: np.random.Generator, count: int = 7) -> list[dict]:
    def ids():
        if rng.random() < 0.3:
            return "*"
        return sorted(int(v) for v in rng.choice(np.arange(1, count + 1), size=rng.integers(1, 4), replace=False))

    return [
        {"src": ids(), "dst": ids(), "range_m": float(rng.choice([0.001, rng.uniform(5, 40), 1e6]))}
        for _ in range(rng.integers(1, 5))
    ]


def same(a, b) -> bool:
    return np.array_equal(a.t, b.t) and np.array_equal(a.eta, b.eta) and np.array_equal(a.eta_dot, b.eta_dot)


def test_isolating_a_vehicle_by_override_changes_the_run_and_leaves_it_uncontrolled():
    """The README's case: vehicle 1 cut off both ways by range overrides."""
    cut = [{"src": 1, "dst": "*", "range_m": 0.001}, {"src": "*", "dst": 1, "range_m": 0.001}]
    base = simulate(parse_scenario(seven(4.0, [])))
    iso = simulate(parse_scenario(seven(4.0, cut)))
    assert not np.array_equal(base.eta, iso.eta)
    # no neighbour: u = 0, so vehicle 1 keeps its initial inertial velocity (within the speed limit)
    v1 = iso.eta_dot[:, 0, :3]
    assert np.allclose(v1, v1[0], atol=1e-12)
    assert not np.allclose(base.eta_dot[:, 0, :3], base.eta_dot[0, 0, :3], atol=1e-3)
    assert iso.connectivity()["connected_fraction"] == 0.0


def test_a_one_way_override_is_one_way():
    """Vehicle 1 can hear but not be heard: it still converges to the others, they ignore it."""
    deaf = simulate(parse_scenario(seven(4.0, [{"src": 1, "dst": "*", "range_m": 0.001}])))
    alone = simulate(
        parse_scenario(seven(4.0, [{"src": 1, "dst": "*", "range_m": 0.001}, {"src": "*", "dst": 1, "range_m": 0.001}]))
    )
    # the other six see the same world in both runs: vehicle 1 is silent to them either way
    assert np.array_equal(deaf.eta[:, 1:], alone.eta[:, 1:])
    assert not np.array_equal(deaf.eta[:, 0], alone.eta[:, 0])


@pytest.mark.parametrize("trial", range(6))
def test_fast_path_equals_the_link_models_over_random_overrides(trial):
    rng = np.random.default_rng(1000 + trial)
    sc = parse_scenario(seven(1.5, random_pairs(rng)))
    assert sc.link_spec.ideal and sc.link_spec.overrides
    fast = simulate(sc)
    nodes = simulate(sc, engine="nodes")
    compiled, reference = simulate(sc, engine="compiled"), simulate(sc, engine="reference")
    assert same(fast, nodes), "vectorised sim and node path differ"
    assert same(fast, compiled), "fast ideal path and the compiled link model differ"
    assert same(fast, reference), "fast ideal path and the reference link model differ"


def test_an_unknown_engine_is_refused():
    with pytest.raises(ValueError, match="engine"):
        simulate(load_scenario(SCENARIOS / "seven.yaml"), engine="warp")


@pytest.mark.slow
@pytest.mark.network
def test_lockstep_up_equals_sim_over_random_overrides(tmp_path, write_yaml):
    rng = np.random.default_rng(77)
    pairs = random_pairs(rng) + [{"src": 2, "dst": [3, 4], "range_m": 0.001}]
    path = write_yaml(seven(3.0, pairs) | {"clock": "lockstep"})
    out = tmp_path / "up"
    assert main(["up", str(path), "--out", str(out), "-q", "--no-plots"]) == exit_of(out)
    t, ids, eta, eta_dot = read_trajectory(out / "trajectory.csv")
    sim = simulate(load_scenario(path))
    assert np.array_equal(t, sim.t) and np.array_equal(eta, sim.eta) and np.array_equal(eta_dot, sim.eta_dot)
    assert not same(sim, simulate(parse_scenario(seven(3.0, []))))


def test_every_link_is_accounted_for_and_the_fast_path_keeps_the_same_books_as_the_nodes():
    """Over an ideal link with range overrides: per directed pair, delivered and out-of-range counts,
    the same from the vectorised path as from one node per vehicle; every frame admitted has a fate."""
    rng = np.random.default_rng(5)
    sc = parse_scenario(seven(2.0, random_pairs(rng)))
    fast, nodes = simulate(sc).accounting, simulate(sc, engine="nodes").accounting
    assert fast["balanced"] and nodes["balanced"]
    strip = {
        k: {f: v for f, v in row.items() if f in ("delivered", "out_of_range")} for k, row in fast["pairs"].items()
    }
    assert strip == {k: {f: row.get(f, 0) for f in ("delivered", "out_of_range")} for k, row in nodes["pairs"].items()}
    assert len(fast["pairs"]) == 42 and fast["totals"]["delivered"] > 0 and fast["totals"]["out_of_range"] > 0


def test_a_lossy_links_books_balance_with_every_reason():
    books = simulate(
        parse_scenario({**yaml.safe_load((SCENARIOS / "seven-lossy-ramp.yaml").read_text()), "duration_s": 4.0})
    ).accounting
    assert books["balanced"]
    t = books["totals"]
    assert t["admitted"] == t["delivered"] + t.get("lost", 0) + t.get("out_of_range", 0) + t.get(
        "out_of_range_at_arrival", 0
    ) + t.get("queue_full", 0) + t["in_flight"] + t.get("forgotten", 0)
    assert t["lost"] > 0 and t["not_heard"] == 0

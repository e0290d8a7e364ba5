"""Vehicle nodes exchanging real MAVLink frames over the in-memory bus, in lockstep, reproduce the
simulator bit for bit (the project's correctness oracle, without processes)."""

import numpy as np
import pytest

from link.transport import InMemoryBus, Keys, key_matches
from swarm_emu.child_config import node_config
from swarm_emu.scenario import initial_states, load_scenario
from swarm_emu.sim import simulate
from tests.conftest import SCENARIOS
from vehicle.node import Node


def run_nodes_lockstep(sc, steps):
    bus = InMemoryBus()
    keys = Keys(sc.name)
    eta0, eta_dot0 = initial_states(sc)
    nodes = [Node(node_config(sc, i + 1), eta0[i], eta_dot0[i]) for i in range(sc.count)]
    transports = []
    for node in nodes:
        tr = bus.transport()
        tr.subscribe(keys.all_frames, lambda key, data, node=node: node.receive(data, Keys.vehicle_of(key)))
        transports.append(tr)
    samples = []
    for _ in range(steps):
        for node, tr in zip(nodes, transports):
            tr.put(keys.frames(node.vid), node.frame())
        assert all(n.has_step_from(range(1, sc.count + 1)) for n in nodes)
        samples.append([n.step() for n in nodes])
    return samples


@pytest.mark.parametrize("name", ["seven.yaml", "seven-speed-limit.yaml", "line-five.yaml"])
def test_lockstep_nodes_equal_the_simulator_bit_for_bit(name):
    sc = load_scenario(SCENARIOS / name)
    steps = 600
    samples = run_nodes_lockstep(sc, steps)
    sim = simulate(sc, steps=steps)
    for k in range(steps):
        eta = np.array([s[1] for s in samples[k]])
        eta_dot = np.array([s[2] for s in samples[k]])
        assert samples[k][0][0] == sim.t[k]
        assert np.array_equal(eta, sim.eta[k]), f"step {k}: max diff {np.abs(eta - sim.eta[k]).max()}"
        assert np.array_equal(eta_dot, sim.eta_dot[k])


def test_node_counts_rejections_and_ignores_itself():
    sc = load_scenario(SCENARIOS / "line-five.yaml")
    eta0, eta_dot0 = initial_states(sc)
    a = Node(node_config(sc, 1), eta0[0], eta_dot0[0])
    b = Node(node_config(sc, 2), eta0[1], eta_dot0[1])
    assert a.receive(a.frame()) == []  # own frame
    assert len(a.receive(b.frame(), "2")) == 1
    assert a.receive(b.frame(), "3") == [] and a.rejected["sysid_mismatch"] == 1  # key says 3, frame says 2
    a.receive(b"\xfd\x10" + bytes(30))
    assert sum(a.rejected.values()) >= 2 and a.rx[2] == 1


def test_key_layout_and_matching():
    k = Keys("seven")
    assert k.frames(3) == "swarm/seven/3/mavlink" and k.clock == "swarm/seven/clock"
    assert key_matches(k.all_frames, "swarm/seven/12/mavlink")
    assert not key_matches(k.all_frames, "swarm/seven/12/status")
    assert key_matches("swarm/**", "swarm/seven/1/mavlink")
    with pytest.raises(ValueError):
        k.frames("*")
    with pytest.raises(ValueError):
        Keys("bad/run")

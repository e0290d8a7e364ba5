"""Vehicle nodes exchanging real MAVLink frames over the in-memory bus, in lockstep, reproduce the
simulator bit for bit (the project's correctness oracle, without processes)."""

import dataclasses
import math

import numpy as np
import pytest

from link.transport import InMemoryBus, Keys, key_matches
from swarm_emu.scenario import initial_states, load_scenario, with_overrides
from swarm_emu.scenario.vehicles import node_config
from swarm_emu.sim import simulate
from tests.conftest import SCENARIOS
from vehicle.codec import Encoder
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
        assert all(n.expect(range(1, sc.count + 1)) == 0 for n in nodes)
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
    state = (a.cur_usec.copy(), a.cur_fields.copy(), a.held.n)
    a.receive(b"\xfd\x10" + bytes(30))  # a MAVLink 2 start byte, then zeros: no valid frame in it
    assert set(a.rejected) == {"sysid_mismatch", "bad_frame"} and a.rejected["sysid_mismatch"] == 1
    assert a.rejected["bad_frame"] >= 1 and a.rx == {2: 1}  # only the one good frame was ever admitted
    assert np.array_equal(state[0], a.cur_usec) and np.array_equal(state[1], a.cur_fields) and state[2] == a.held.n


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


def _mixed_frames(sc):
    """A poll's worth of traffic: states of 2..5, a repeat, a HEARTBEAT, garbage, a spoofed key, our own."""
    eta0, eta_dot0 = initial_states(sc)
    others = [Node(node_config(sc, v), eta0[v - 1], eta_dot0[v - 1]) for v in range(2, 6)]
    frames, kids = [], []
    for nd in others:
        frames.append(nd.frame())
        kids.append(nd.vid)
    frames += [frames[0], others[1].heartbeat(), b"\xfd\x09junk", others[2].frame(), frames[3]]
    kids += [2, 3, 4, 2, 5]  # the repeat, heartbeat, garbage, then 4's next frame under key 2 (spoofed)
    return frames, kids


def test_batch_receive_equals_one_frame_at_a_time():
    sc = load_scenario(SCENARIOS / "line-five.yaml")
    eta0, eta_dot0 = initial_states(sc)
    frames, kids = _mixed_frames(sc)
    a = Node(node_config(sc, 1), eta0[0], eta_dot0[0])
    b = Node(node_config(sc, 1), eta0[0], eta_dot0[0])
    a.receive_batch(frames + [a.frame()], kids + [1])
    for f, kid in zip(frames + [b.frame()], kids + [1]):
        b.receive(f, str(kid))
    assert a.rejected == b.rejected and a.rejected["duplicate_or_old"] == 2 and a.rejected["sysid_mismatch"] == 1
    assert a.rx == b.rx == {2: 2, 3: 1, 4: 1, 5: 2} and a.heartbeats == b.heartbeats == {3: 1}
    assert np.array_equal(a.newest, b.newest)
    ta, tb = a.step(), b.step()
    assert a.neighbours_last == b.neighbours_last == 4
    assert np.array_equal(ta[1], tb[1]) and np.array_equal(a.eta, b.eta) and np.array_equal(a.eta_dot, b.eta_dot)


def test_age_of_information_tallies_every_state_used():
    sc = load_scenario(SCENARIOS / "line-five.yaml")
    eta0, eta_dot0 = initial_states(sc)
    nodes = [
        Node(dataclasses.replace(node_config(sc, v), stale_s=1.0), eta0[v - 1], eta_dot0[v - 1]) for v in range(1, 4)
    ]
    me = nodes[0]
    ages = {2: [], 3: []}
    for k in range(30):
        if k % 3 == 0:  # 2 sends every third step; 3 every step
            me.receive_batch([nodes[1].frame()], [2])
        me.receive_batch([nodes[2].frame()], [3])
        for nd in nodes[1:]:
            nd.k += 1
        last = me.step(lag_s=0.001 * k)
        ages[2].append((k - 3 * (k // 3)) * sc.h_s)
        ages[3].append(0.0)
    s = me.aoi_summary()
    assert set(s) == {2, 3}
    for v in (2, 3):
        assert s[v]["n"] == 30
        assert s[v]["mean_s"] == pytest.approx(np.mean(ages[v]))
        assert s[v]["max_s"] == pytest.approx(max(ages[v]))
    wall = me.aoi.recent_ages(10)  # the last ten steps, each age plus how late its step ran
    want = [a + 0.001 * k for k in range(20, 30) for a in (ages[2][k], ages[3][k])]
    assert sorted(wall) == pytest.approx(sorted(want), abs=1e-6)
    rows = me.samples.take()
    assert rows.shape == (30, 13) and rows[0, 0] == 0.0 and rows[-1, 0] == last[0]
    assert np.array_equal(rows[-1, 1:7], last[1]) and np.array_equal(rows[-1, 7:13], last[2])


def test_held_frames_outgrow_their_buffers_count_down_missing_and_are_forgotten():
    """Frames ahead of the step (within the window a frame may be ahead) are held, more than the buffers
    first had room for; ``missing`` counts down the senders a lockstep step waits for; a sender that
    leaves takes its frames along."""
    sc = with_overrides(load_scenario(SCENARIOS / "circle-twenty.yaml"), link={"range_m": math.inf})  # all in range
    eta0, eta_dot0 = initial_states(sc)
    me = Node(node_config(sc, 1), eta0[0], eta_dot0[0])
    senders = [Node(node_config(sc, v), eta0[v - 1], eta_dot0[v - 1]) for v in range(2, 21)]
    ahead = 6  # steps of frames from each sender, all before this node's first step (0.12 s: inside the window)
    early = senders[:-1]  # 2..19; 20 is late
    assert len(early) * ahead > len(me.held.usec)
    roster = list(range(1, 21))
    assert me.expect(roster) == 19
    for _ in range(ahead):
        me.receive_batch([s.frame() for s in early], [s.vid for s in early])
        assert me.missing == 1  # 20 has not sent its frame of step 0
        for s in early:
            s.k += 1
    assert me.rejected == {} and me.held.n == len(early) * ahead
    me.forget(2)
    assert me.held.n == (len(early) - 1) * ahead and me.slot_of[2] not in set(me.held.slot[: me.held.n].tolist())
    me.receive_batch([senders[-1].frame()], [20])
    assert me.missing == 0
    me.step()
    assert me.neighbours_last == 18  # 3..20: their step-0 frames were due; 2 left; the later ones stay held
    assert me.held.n == (len(early) - 1) * (ahead - 1)


def _pair(name="line-five.yaml"):
    sc = load_scenario(SCENARIOS / name)
    eta0, eta_dot0 = initial_states(sc)
    return Node(node_config(sc, 1), eta0[0], eta_dot0[0]), Node(node_config(sc, 2), eta0[1], eta_dot0[1])


def test_a_frame_stamped_too_far_ahead_is_refused_and_silences_nobody():
    me, other = _pair()
    forged = Encoder(2).odometry(1.7e9, other.eta, other.eta_dot)  # a wall-clock stamp, as an attacker sent it
    assert me.receive(forged, "2") == [] and me.rejected == {"from_future": 1}
    assert me.newest[me.slot_of[2]] == -1 and me.rx_n.sum() == 0  # nothing about sender 2 changed
    assert len(me.receive(other.frame(), "2")) == 1  # its real frame of step 0 is still taken
    just_inside = Encoder(2).odometry(me._future_us * 1e-6, other.eta, other.eta_dot)
    assert len(me.receive(just_inside, "2")) == 1  # the window's edge is inside


def test_a_sender_silent_for_long_is_taken_back_even_if_its_time_went_back():
    me, other = _pair()
    enc = Encoder(2)
    assert len(me.receive(enc.odometry(0.1, other.eta, other.eta_dot), "2")) == 1  # newest: 0.1 s
    assert me.receive(enc.odometry(0.05, other.eta, other.eta_dot), "2") == []  # older: refused
    assert me.rejected["duplicate_or_old"] == 1
    rejoin_s = me._rejoin_us * 1e-6
    me.k = int(round((rejoin_s + 0.06) / me.cfg.h_s))  # the receiver's clock moves on while 2 is silent
    now_s = me.usec() * 1e-6
    # 2 comes back with its time gone back (0.08 s: before its newest, 0.1 s)
    assert me.receive(enc.odometry(now_s - rejoin_s - 0.01, other.eta, other.eta_dot), "2") == []  # too old: no
    heard = me.receive(enc.odometry(0.08, other.eta, other.eta_dot), "2")  # within rejoin_s of now: taken back
    assert len(heard) == 1 and me.rejoins[me.slot_of[2]] == 1 and me.newest[me.slot_of[2]] == 80000
    assert me.receive(enc.odometry(0.07, other.eta, other.eta_dot), "2") == []  # and judged anew from there
    assert me.rejected["duplicate_or_old"] == 3


def test_oversize_and_flood_are_counted_and_never_parsed():
    from vehicle.node import BUDGET_BURST, BUDGET_PER_STEP

    me, other = _pair()
    assert me.receive_batch([bytes(1 << 20), other.frame() + bytes(300)], [2, 2]) == []
    assert me.rejected == {"oversize": 2} and me.rx_n.sum() == 0
    burst = int(BUDGET_BURST)
    junk = [bytes([0xFD]) + bytes(40)] * (burst + 10)
    me.receive_batch(junk, [2] * len(junk))
    assert me.rejected["flood"] == 10 and me.rejected["bad_frame"] >= 1
    assert me.receive(other.frame(), "2") == [] and me.rejected["flood"] == 11  # 2's bucket is empty...
    assert len(me.receive(other.frame(), "3")) == 0  # (another key's bucket is another: sysid mismatch there)
    me.step()  # ...until the next step refills it
    other.k += 1
    assert len(me.receive(other.frame(), "2")) == 1
    assert BUDGET_PER_STEP >= 2  # a state and a resend a step fit
    me2, _ = _pair()
    for _ in range(200):  # a legitimate sender, with a heartbeat each second and a resend each step, is never cut
        me2.receive_batch([other.frame(), other.frame(), other.heartbeat()], [2, 2, 2])
        me2.step()
    assert "flood" not in me2.rejected
    me3, _ = _pair()  # a poll larger than the budget's buffers: they grow, and every frame is judged
    me3.receive_batch([bytes(600)] * 150, [2] * 150)
    assert me3.rejected == {"oversize": 150}


def test_gather_waits_for_enough_frames_and_ends_early_only_for_what_matters():
    """``Polled.gather``: frames (ids >= 0) until ``need`` are in; a skipped id neither ends the wait
    nor comes back; anything else ends it at once."""
    import threading
    import time

    bus = InMemoryBus()
    keys = Keys("g")
    polled = bus.transport().subscribe_polled("swarm/g/**")
    tr = bus.transport()
    ids = {keys.frames(2): 2, keys.frames(3): 3, keys.gcs(2): -11, keys.clock: -10}
    tr.put(keys.frames(2), b"a")
    tr.put(keys.gcs(2), b"view")  # skipped: the wait goes on
    threading.Timer(0.05, lambda: tr.put(keys.frames(3), b"b")).start()
    t0 = time.monotonic()
    frames, kids, rest = polled.gather(ids, ids.get, 2, skip=-11)
    assert frames == [b"a", b"b"] and kids == [2, 3] and rest == [] and time.monotonic() - t0 >= 0.04
    threading.Timer(0.05, lambda: tr.put(keys.clock, b"{}")).start()
    frames, kids, rest = polled.gather(ids, ids.get, 5, skip=-11)  # the clock ends a wait for frames
    assert frames == [] and rest == [(keys.clock, b"{}")]


def test_a_sender_s_longest_silence_is_kept_from_its_newest_frame_to_each_step():
    sc = load_scenario(SCENARIOS / "line-five.yaml")
    eta0, eta_dot0 = initial_states(sc)
    a = Node(node_config(sc, 1), eta0[0], eta_dot0[0])
    b = Node(node_config(sc, 2), eta0[1], eta_dot0[1])
    assert a.silences() == {}  # (nobody heard yet: no silence to tell)
    h = sc.h_s
    for k in range(10):
        if k < 3:  # vehicle 2 heard at steps 0-2 (its sample of t_k each), then silent
            a.receive(b.frame(), "2")
            b.step()
        a.step()
        assert a.silences() == pytest.approx({2: max(0.0, (k - 2) * h)}, abs=1e-9), k

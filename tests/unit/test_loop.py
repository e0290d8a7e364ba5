"""The vehicle loop without processes: its statistics rings, and lockstep loops on threads over the
in-memory bus reproducing the simulator bit for bit (the deferred decoding of a step's frames
included)."""

import dataclasses
import json
import threading

import numpy as np
import pytest

from link.transport import InMemoryBus, Keys
from swarm_emu.scenario import initial_states, load_scenario
from swarm_emu.scenario.vehicles import node_config
from swarm_emu.sim import simulate
from tests.conftest import SCENARIOS
from vehicle.loop import Recorder, VehicleLoop
from vehicle.loopstats import Ring, quantiles
from vehicle.node import Node


def test_ring_keeps_the_newest_values_in_order():
    r = Ring(5)
    r.extend(np.array([1.0, 2.0]))
    r.add(3.0)
    assert r.last().tolist() == [1.0, 2.0, 3.0] and r.last(2).tolist() == [2.0, 3.0]
    r.extend(np.arange(4.0, 8.0))  # wraps
    assert r.last().tolist() == [3.0, 4.0, 5.0, 6.0, 7.0] and r.count == 7
    r.extend(np.arange(10.0, 22.0))  # longer than the ring
    assert r.last().tolist() == [17.0, 18.0, 19.0, 20.0, 21.0] and r.count == 19 and r.max() == 21.0
    assert Ring(3).quantiles() == [None, None] and Ring(3).max() is None


def test_ring_extend_lags_is_extend_of_the_same_lags_bit_for_bit():
    rng = np.random.default_rng(5)
    a, b = Ring(7), Ring(7)
    for m in (0, 3, 6, 1, 20, 2):  # past the end, and longer than the ring
        now_us = float(rng.uniform(1e6, 1e9))
        at = rng.integers(0, int(now_us), m).astype(np.int64)
        a.extend(now_us * 1e-6 - at * 1e-6)
        b.extend_lags(now_us, at)
        assert a.count == b.count and a.last().tobytes() == b.last().tobytes()


def test_quantiles_are_numpys_linear_percentiles():
    a = np.random.default_rng(3).exponential(size=1001)
    assert quantiles(a) == pytest.approx(np.percentile(a, [50, 99]).tolist(), rel=1e-12)
    assert quantiles(a[:1]) == [a[0], a[0]] and quantiles(a[:0]) == [None, None]


def test_rss_now_reads_the_resident_set_again_each_time():
    from vehicle.loopstats import rss_now_mb

    before = rss_now_mb()
    block = np.ones(40 * 1024 * 1024 // 8)  # 40 MB, every page touched
    during = rss_now_mb()
    assert before is not None and during is not None and during - before > 35, (before, during)
    del block


class _ListRecorder(Recorder):
    def __init__(self):
        self.rows = []

    def samples(self, rows):
        self.rows.extend(rows.tolist())


@pytest.mark.parametrize("name", ["seven.yaml", "seven-acoustic.yaml"])
def test_lockstep_loops_on_threads_equal_the_simulator(name):
    sc = load_scenario(SCENARIOS / name)
    steps = 150
    bus = InMemoryBus()
    keys = Keys(sc.name)
    eta0, eta_dot0 = initial_states(sc)
    loops, recs = [], []
    for i in range(sc.count):
        cfg = dataclasses.replace(node_config(sc, i + 1, "lockstep"), steps=steps)
        rec = _ListRecorder()
        loops.append(
            VehicleLoop(
                Node(cfg, eta0[i], eta_dot0[i]),
                bus.transport(),
                keys,
                rec,
                rate_hz=sc.rate_hz,
                clock="lockstep",
                status_every_s=60.0,
            )
        )
        recs.append(rec)
    finals = [None] * sc.count
    threads = [
        threading.Thread(target=lambda i=i: finals.__setitem__(i, loops[i].run()), daemon=True) for i in range(sc.count)
    ]
    for t in threads:
        t.start()
    bus.transport().put(keys.clock, json.dumps({"until": steps, "roster": list(range(1, sc.count + 1))}).encode())
    for t in threads:
        t.join(timeout=120)
    assert all(f is not None and f["steps"] == steps for f in finals)
    sim = simulate(sc, steps=steps)
    for i, rec in enumerate(recs):
        rows = np.array(rec.rows)
        assert rows.shape == (steps + 1, 13)  # every step, and the state after the last
        assert np.array_equal(rows[:, 0], sim.t[: steps + 1])
        assert np.array_equal(rows[:, 1:7], sim.eta[: steps + 1, i]), f"vehicle {i + 1}"
        assert np.array_equal(rows[:, 7:13], sim.eta_dot[: steps + 1, i])


def test_realtime_loop_sends_each_state_as_soon_as_it_is_computed():
    """Frame k + 1 leaves at the end of step k, before its sample time t_{k+1} comes (a receiver holds it
    until then): the emulator's own transport latency is hidden, not added to the link's."""
    import time

    from vehicle.codec import Decoder, Heard

    sc = load_scenario(SCENARIOS / "seven.yaml")
    steps, n = 25, 3
    bus, keys = InMemoryBus(), Keys(sc.name)
    eta0, eta_dot0 = initial_states(sc)
    sent = []  # (monotonic time of the put, sample time_usec)
    dec = Decoder()

    def spy(key, data):
        now = time.monotonic()
        sent.extend((now, item.time_usec) for item in dec.decode(data) if isinstance(item, Heard))

    bus.transport().subscribe(keys.all_frames, spy)
    # the kernels loaded first, as the fork server does: loaded at the first step instead, they held every
    # vehicle's thread ~0.3 s (the test alone), and the steps then ran late, back to back
    Node(node_config(sc, 1, "realtime"), eta0[0], eta_dot0[0]).warm_up()
    loops = [
        VehicleLoop(
            Node(dataclasses.replace(node_config(sc, i + 1, "realtime"), steps=steps), eta0[i], eta_dot0[i]),
            bus.transport(),
            keys,
            _ListRecorder(),
            rate_hz=sc.rate_hz,
            clock="realtime",
            status_every_s=60.0,
        )
        for i in range(n)
    ]
    ended = {}

    def run(lp):
        lp.run()
        ended[lp.node.vid] = time.monotonic()

    threads = [threading.Thread(target=run, args=(lp,), daemon=True) for lp in loops]
    for t in threads:
        t.start()
    bus.transport().put(
        keys.clock, json.dumps({"start_wall": time.time() + 0.3, "roster": list(range(1, n + 1))}).encode()
    )
    for t in threads:
        t.join(timeout=60)
    origin = loops[0].strategy.origin  # the same for all: one start_wall
    # and none tears down (files, final status) before every last step's deadline has passed
    assert len(ended) == n and min(ended.values()) >= origin + (steps + 1) / sc.rate_hz
    # not the initial states (stamped at each vehicle's phase in the first period: under a period)
    later = [(at, usec) for at, usec in sent if usec >= 1e6 / sc.rate_hz]
    assert len(later) == n * (steps - 1)
    early = sum(at < origin + usec * 1e-6 for at, usec in later)
    assert early >= 0.9 * len(later), f"{early} of {len(later)} frames out before their sample time"


@pytest.mark.parametrize(
    "clock,own,other",
    [("lockstep", {"until": 5}, {"start_wall": 1e9}), ("realtime", {"start_wall": 1e9}, {"until": 5})],
)
def test_a_loop_starts_on_its_own_clocks_message_only(clock, own, other):
    """The clock is decided once, from the configuration: a start message of the other clock (a stray,
    or a forged one) does not start, nor switch, the loop."""
    sc = load_scenario(SCENARIOS / "seven.yaml")
    eta0, eta_dot0 = initial_states(sc)
    loop = VehicleLoop(
        Node(node_config(sc, 1, clock), eta0[0], eta_dot0[0]),
        InMemoryBus().transport(),
        Keys(sc.name),
        _ListRecorder(),
        rate_hz=sc.rate_hz,
        clock=clock,
    )
    assert loop.clock == clock and type(loop.strategy).__name__.lower() == clock
    loop._on_clock(json.dumps(other).encode())
    assert not loop.strategy.started()
    loop._on_clock(json.dumps(own).encode())
    assert loop.strategy.started() and loop.clock == clock


def test_an_unknown_clock_is_refused():
    sc = load_scenario(SCENARIOS / "seven.yaml")
    eta0, eta_dot0 = initial_states(sc)
    with pytest.raises(ValueError, match="sometimes"):
        VehicleLoop(
            Node(node_config(sc, 1), eta0[0], eta_dot0[0]),
            InMemoryBus().transport(),
            Keys(sc.name),
            _ListRecorder(),
            rate_hz=sc.rate_hz,
            clock="sometimes",
        )


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_a_loop_declares_every_vehicle_s_frames_key_ahead_and_any_other_at_its_first_sample(clock):
    """Over Zenoh a sample on a key no session declared is matched against every subscription anew, in
    the router and in each receiver (``Transport.declare_keys``): the loop names the keys it will hear."""
    sc = load_scenario(SCENARIOS / "seven.yaml")
    eta0, eta_dot0 = initial_states(sc)
    tr = InMemoryBus().transport()
    declared: list[str] = []
    tr.declare_keys = lambda keys: declared.extend(keys)  # type: ignore[method-assign]
    keys = Keys(sc.name)
    loop = VehicleLoop(
        Node(node_config(sc, 1, clock), eta0[0], eta_dot0[0]),
        tr,
        keys,
        _ListRecorder(),
        rate_hz=sc.rate_hz,
        clock=clock,
    )
    assert sorted(declared) == sorted(keys.frames(v) for v in range(1, 8))
    assert loop._key_id(keys.status(3)) == loop._key_id(keys.status(3))  # (classified twice, declared once)
    assert declared.count(keys.status(3)) == 1

"""The link model: statistics of loss and delay, exact delays, range, per-pair independence, determinism."""

import json
import math

import numpy as np
import pytest

from link.model import Delay, LinkParams, LinkReceiver, LinkSpec, Loss, Override, jitter
from swarm_emu.cli import main
from swarm_emu.errors import ScenarioError
from swarm_emu.scenario import load_scenario, with_overrides
from swarm_emu.sim import simulate
from tests.conftest import SCENARIOS, link_records

ORIGIN = (0.0, 0.0, 0.0)


def run_pair(params: LinkParams, n: int, seed: int = 1, dist_m: float = 10.0, period_s: float = 0.02):
    rx = LinkReceiver(LinkSpec(default=params, seed=seed), dst=2)
    return [rx.decide(1, k % 256, k * period_s, 245, (dist_m, 0.0, 0.0), ORIGIN) for k in range(n)]


def test_bernoulli_loss_rate_within_binomial_bound():
    p, n = 0.2, 20000
    ds = run_pair(LinkParams(loss=Loss(model="bernoulli", p=p)), n)
    rate = sum(d.reason == "lost" for d in ds) / n
    assert abs(rate - p) < 4 * math.sqrt(p * (1 - p) / n)
    assert all(d.reason in ("lost", "delivered") for d in ds)


def test_gilbert_elliott_burst_length_and_stationary_loss():
    p, r, n = 0.05, 0.25, 200000
    loss = Loss(model="gilbert-elliott", p=p, r=r, loss_bad=1.0, loss_good=0.0)
    lost = np.array([d.reason == "lost" for d in run_pair(LinkParams(loss=loss), n)])
    assert abs(lost.mean() - p / (p + r)) < 0.1 * p / (p + r)
    assert loss.stationary_loss == pytest.approx(p / (p + r))
    edges = np.flatnonzero(np.diff(np.r_[0, lost.astype(int), 0]))
    bursts = edges[1::2] - edges[0::2]
    assert abs(bursts.mean() - 1 / r) < 0.1 / r  # bad-state sojourn is geometric with mean 1/r


@pytest.mark.parametrize(
    "dist,std", [("uniform", 1 / math.sqrt(3)), ("normal", 1.0), ("pareto", 1.0), ("paretonormal", 1.0)]
)
def test_jitter_moments(dist, std):
    u = np.random.default_rng(3).random((200000, 3))
    x = np.array([jitter(a, b, c, 10.0, dist) for a, b, c in u])
    assert abs(x.mean()) < 0.15  # ms, for a 10 ms jitter
    assert x.std() == pytest.approx(10.0 * std, rel=0.08)
    if dist == "pareto":
        assert np.percentile(x, 99.9) > 4 * 10.0  # heavy right tail


def test_delay_is_base_plus_distance_over_sound_speed_plus_serialization_exactly():
    prm = LinkParams(delay=Delay(base_ms=10.0, sound_speed_mps=1500.0), bit_rate_bps=1000.0, queue_frames=16)
    d = run_pair(prm, 1, dist_m=300.0)[0]
    assert d.delivered and d.delay_s == pytest.approx(0.010 + 300.0 / 1500.0 + 245 * 8 / 1000.0, abs=1e-12)


def test_half_duplex_modem_queues_and_drops_when_full():
    prm = LinkParams(bit_rate_bps=245 * 8, queue_frames=2)  # 1 s on the air per frame
    ds = run_pair(prm, 6, period_s=0.1)
    assert [d.reason for d in ds] == ["delivered"] * 3 + ["queue_full"] * 3
    assert [round(d.delay_s, 9) for d in ds[:3]] == [1.0, 1.9, 2.8]  # waits for the frames ahead


def test_no_frame_is_delivered_beyond_range():
    rng = np.random.default_rng(0)
    spec = LinkSpec(default=LinkParams(range_m=30.0, loss=Loss(model="range", loss_start_m=10.0, loss_at_range=0.5)))
    rx = LinkReceiver(spec, dst=2)
    for k in range(5000):
        p = tuple(rng.uniform(-40, 40, 3))
        d = rx.decide(1, k % 256, k * 0.02, 245, p, ORIGIN)
        if d.delivered:
            assert d.distance_m <= 30.0
        elif d.distance_m <= 10.0:
            pytest.fail("no loss inside loss_start_m")


def test_per_pair_streams_do_not_depend_on_other_traffic():
    spec = LinkSpec(
        default=LinkParams(loss=Loss(model="bernoulli", p=0.3), delay=Delay(jitter_ms=5, distribution="uniform")),
        seed=9,
    )
    alone, busy = LinkReceiver(spec, 3), LinkReceiver(spec, 3)
    a = [alone.decide(1, k, k * 0.02, 245, (5, 0, 0), ORIGIN) for k in range(300)]
    b = []
    for k in range(300):
        busy.decide(2, k, k * 0.02, 245, (6, 0, 0), ORIGIN)
        b.append(busy.decide(1, k, k * 0.02, 245, (5, 0, 0), ORIGIN))
        busy.decide(4, k, k * 0.02, 245, (7, 0, 0), ORIGIN)
    assert a == b


def test_overrides_are_directed():
    weak = LinkParams(range_m=5.0)
    spec = LinkSpec(default=LinkParams(range_m=30.0), overrides=(Override(frozenset({1}), None, weak),))
    assert spec.params(1, 2).range_m == 5.0 and spec.params(2, 1).range_m == 30.0
    assert LinkReceiver(spec, 2).decide(1, 0, 0.0, 245, (10, 0, 0), ORIGIN).reason == "out_of_range"
    assert LinkReceiver(spec, 1).decide(2, 0, 0.0, 245, (10, 0, 0), ORIGIN).reason == "delivered"


def test_lossy_scenario_is_deterministic_and_logs_every_decision(tmp_path):
    path = SCENARIOS / "seven-lossy-ramp.yaml"
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        # 8 s is too short to meet converged_within_s from the 40 s scenario's point of view: exit 1
        assert main(["sim", str(path), "--out", str(out), "-q", "--no-plots", "--duration-s", "8"]) == 1
    ea, eb = link_records(a), link_records(b)
    assert ea == eb and len(ea) > 1000
    assert '"event": "link"' not in (a / "events.jsonl").read_text()  # (events.jsonl keeps events)
    recs = ea
    sc = load_scenario(path)
    for r in recs:
        if r["decision"] == "deliver":
            assert r["distance_m"] <= sc.link_spec.params(r["src"], r["dst"]).range_m
            assert 0.015 <= r["delay_s"] <= 0.025  # 20 ms +- 5 ms uniform
    reasons = {r["reason"] for r in recs}
    assert {"delivered", "lost", "out_of_range"} <= reasons
    s = json.loads((a / "summary.json").read_text())
    assert s["link"]["frames"] == sum(1 for r in recs if r["reason"] != "out_of_range_at_arrival")
    assert "1->2" in s["link"]["pairs"] and s["age_of_information"]["mean_s"] >= 0.02


def test_other_seed_other_losses(tmp_path):
    sc = with_overrides(load_scenario(SCENARIOS / "seven-lossy-ramp.yaml"), duration_s=4.0)
    seen = []
    for seed in (7, 8):
        dec = []
        simulate(with_overrides(sc, seed=seed), on_decisions=lambda rec, dec=dec: dec.extend(rec["reason"].tolist()))
        seen.append(dec)
    assert seen[0] != seen[1]


def test_acoustic_scenario_converges_and_reports_the_perfect_link_baseline(tmp_path):
    out = tmp_path / "ac"
    assert main(["sim", str(SCENARIOS / "seven-acoustic.yaml"), "--out", str(out), "-q"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["converged"] and s["perfect_link"]["convergence_time_s"] is not None
    assert "convergence_delay_vs_perfect_link_s" in s
    assert s["link"]["dropped"].get("lost", 0) > 0 and s["link"]["delay_p50_ms"] > 400  # modem + sound + base
    for name in ("link_matrix.png", "delay_distance.png"):
        assert (out / name).stat().st_size > 0


@pytest.mark.parametrize(
    "link,fragments",
    [
        ({"delay": {"base_ms": -5}}, ["link.delay.base_ms", "-5", ">= 0"]),
        ({"loss": {"model": "bernoulli", "p": 1.5}}, ["link.loss.p", "1.5", "<= 1"]),
        ({"loss": {"model": "gilbert"}}, ["link.loss.model", "gilbert-elliott"]),
        ({"loss": {"model": "bernoulli"}}, ["link.loss.p", "required"]),
        ({"delay": {"jitter_ms": 1, "distribution": "gauss"}}, ["link.delay.distribution", "normal"]),
        ({"pairs": [{"src": 9, "range_m": 3}]}, ["link.pairs[0].src", "1..4"]),
        ({"bit_rate_bps": 0}, ["link.bit_rate_bps", "> 0"]),
        ({"tx_rate_hz": 500}, ["link.tx_rate_hz", "<= rate_hz"]),
    ],
)
def test_invalid_link_parameters_get_clear_errors(write_yaml, base_scenario, link, fragments):
    base_scenario["link"].update(link)
    with pytest.raises(ScenarioError) as e:
        load_scenario(write_yaml(base_scenario))
    for f in fragments:
        assert f in str(e.value), str(e.value)


def _burst_swarm(faults):
    from swarm_emu.scenario import parse_scenario

    return parse_scenario(
        {
            "name": "burst",
            "seed": 4,
            "duration_s": 8,
            "rate_hz": 50,
            "vehicles": {"count": 5, "initial": {"box_m": [[-5, -5, 0], [5, 5, 5]], "speed_mps": 0.5}},
            "formation": {"shape": "grid", "unit_m": 5},
            "link": {"range_m": 1000, "delay": {"base_ms": 20}, "loss": {"model": "bernoulli", "p": 0.05}},
            "faults": faults,
        }
    )


def test_sim_reports_the_state_age_the_model_gives_and_a_loss_burst_ages_it_past_delay_plus_two_periods():
    """``sim`` says what a vehicle process says of the states it used (state_age_p50/p99_ms): with 5%
    loss the newest state is at most a frame stale at the p99; a 50% loss burst over a quarter of the run
    leaves it several periods old at the p99, in the model itself (which a real-time bench must allow)."""
    from swarm_emu.sim.runner import sim_summary

    h_ms = 20.0
    plain = sim_summary(_burst_swarm([]))
    burst = sim_summary(_burst_swarm([{"type": "loss_burst", "at_s": 2, "duration_s": 2, "loss": 0.5}]))
    # 20 ms of delay, a period: used at the step it arrives, 20 ms old at the median; a lost frame, 40
    assert plain["state_age_p50_ms"] == pytest.approx(20.0, abs=1e-3)
    assert burst["state_age_p50_ms"] == pytest.approx(20.0, abs=1e-3)
    assert plain["state_age_p99_ms"] == pytest.approx(40.0, abs=1e-3)
    assert burst["state_age_p99_ms"] >= 20.0 + 4 * h_ms - 1e-3


def test_the_swarms_state_age_is_the_median_vehicle_p50_and_the_largest_p99():
    from swarm_emu.results.linkstats import state_age_ms

    assert state_age_ms([40.0, None, 60.0, 20.0], [80.0, None, 120.0, 60.0]) == {
        "state_age_p50_ms": 40.0,
        "state_age_p99_ms": 120.0,
    }
    assert state_age_ms([None], [None]) == {"state_age_p50_ms": None, "state_age_p99_ms": None}

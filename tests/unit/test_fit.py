"""fit-link (swarm_emu/stack/fit.py) on frames drawn from known links: it finds an acoustic delay's
sound speed, tells Bernoulli loss from Gilbert loss, finds where deliveries end, and refuses to fit too
few frames; and the scenario keys of a stack in the loop are checked with path-qualified errors."""

import numpy as np
import pytest

from swarm_emu.errors import InputError, ScenarioError
from swarm_emu.scenario import load_scenario
from swarm_emu.stack.fit import fit_link


def frames(n=20000, loss=None, delay=None, dist=None, seed=1):
    rng = np.random.default_rng(seed)
    d = rng.uniform(5, 200, n) if dist is None else dist(rng, n)
    ok = np.ones(n, dtype=bool) if loss is None else loss(rng, n)
    dl = (0.010 + rng.normal(0, 0.002, n)) if delay is None else delay(rng, n, d)
    return {
        "src": np.ones(n, dtype=int),
        "dst": np.full(n, 2),
        "t": np.arange(n) * 0.02,
        "delivered": ok,
        "delay_s": np.where(ok, dl, np.nan),
        "distance_m": d,
    }


def gilbert(p, r):
    def draw(rng, n):
        u, bad, out = rng.random(n), False, np.empty(n, dtype=bool)
        for k in range(n):
            bad = (u[k] >= r) if bad else (u[k] < p)
            out[k] = not bad
        return out

    return draw


def test_an_acoustic_delay_is_fitted_with_its_sound_speed():
    f = frames(delay=lambda rng, n, d: 0.005 + d / 1500.0 + rng.normal(0, 0.001, n))
    d = fit_link(f)["link"]["delay"]
    assert d["acoustic"] and abs(d["sound_speed_mps"] - 1500) < 30 and abs(d["base_ms"] - 5.0) < 0.3
    assert abs(d["jitter_ms"] - 1.0) < 0.1 and d["distribution"] == "normal"


def test_no_distance_term_where_the_delay_does_not_grow_with_distance():
    assert "acoustic" not in fit_link(frames())["link"]["delay"]


def test_bernoulli_and_gilbert_loss_are_told_apart_and_fitted():
    b = fit_link(frames(loss=lambda rng, n: rng.random(n) >= 0.1))["link"]["loss"]
    assert b["model"] == "bernoulli" and abs(b["p"] - 0.1) < 0.01
    g = fit_link(frames(n=60000, loss=gilbert(0.02, 0.25)))["link"]["loss"]
    assert g["model"] == "gilbert-elliott" and abs(g["p"] - 0.02) < 0.004 and abs(g["r"] - 0.25) < 0.04


def test_the_range_is_where_deliveries_end():
    out = fit_link(frames(loss=None, dist=lambda rng, n: rng.uniform(5, 60, n)) | {})
    assert "range_m" not in out["link"]  # (everything delivered: no range to see)
    f = frames(dist=lambda rng, n: rng.uniform(5, 60, n))
    f["delivered"] = f["distance_m"] <= 35.0
    f["delay_s"] = np.where(f["delivered"], f["delay_s"], np.nan)
    out = fit_link(f)
    assert abs(out["link"]["range_m"] - 35.0) < 0.5 and out["link"]["loss"]["model"] == "none"


def test_loss_is_not_overstated_where_pairs_sit_at_a_blurred_range_edge():
    # a formation holds a third of its pairs at the 30 m edge; the stack cuts at its own view of the
    # distance, the recording sees it 10 cm off (the radio test on a loaded machine: 5% came out 6.8%)
    def dist(rng, n):
        return np.where(rng.random(n) < 0.35, rng.uniform(29.7, 30.3, n), rng.uniform(5, 60, n))

    f = frames(n=40000, dist=dist)
    rng = np.random.default_rng(7)
    cut = f["distance_m"] <= 30.0
    f["delivered"] = cut & (rng.random(len(cut)) >= 0.05)
    f["delay_s"] = np.where(f["delivered"], f["delay_s"], np.nan)
    f["distance_m"] = f["distance_m"] + rng.normal(0, 0.1, len(cut))
    link = fit_link(f)["link"]
    assert abs(link["range_m"] - 30.0) <= 0.1
    assert link["loss"]["model"] == "bernoulli" and abs(link["loss"]["p"] - 0.05) < 0.004, link


def test_too_few_frames_are_refused_with_why():
    with pytest.raises(InputError, match="too few frames to fit a link: 150 delivered of 150 sent"):
        fit_link(frames(n=150))


def test_stack_keys_are_checked_with_their_path(write_yaml, base_scenario):
    b = dict(base_scenario, transport="mavlink")
    b["link"] = {"range_m": 30, "external": {"send_to": "127.0.0.1:15500", "send_to_base_port": 15600}}
    with pytest.raises(ScenarioError, match="link.external.send_to"):
        load_scenario(write_yaml(b))
    b["link"] = {"range_m": 30, "external": {"send_to_base_port": 15600}, "delay": {"base_ms": 5}}
    with pytest.raises(ScenarioError, match="link.delay.*the stack's"):
        load_scenario(write_yaml(b))
    b["link"] = {"range_m": 30, "external": {"send_to_base_port": 15600}}
    sc = load_scenario(write_yaml(b))
    assert sc.link.external.addr_of(3) == ("127.0.0.1", 15603)
    with pytest.raises(ScenarioError, match="link.external.*needs transport: mavlink"):
        load_scenario(write_yaml(dict(b, transport="zenoh")))
    with pytest.raises(ScenarioError, match="link.external.*needs clock: realtime"):
        load_scenario(write_yaml(dict(b, clock="lockstep")))


@pytest.mark.parametrize("name", ["normal", "uniform", "pareto", "paretonormal"])
def test_each_jitter_distribution_is_told_by_its_shape_and_fitted(name):
    from link.model import jitter

    f = frames(
        delay=lambda rng, n, d: 0.020 + np.array([jitter(a, b, c, 4.0, name) for a, b, c in rng.random((n, 3))]) * 1e-3
    )
    d = fit_link(f)["link"]["delay"]
    assert d["distribution"] == name and abs(d["base_ms"] - 20.0) < 0.3 and abs(d["jitter_ms"] - 4.0) < 0.4


def test_a_few_late_frames_do_not_make_a_normal_jitter_skewed():
    f = frames(
        delay=lambda rng, n, d: 0.040 + rng.normal(0, 0.005, n) + (rng.random(n) < 0.03) * rng.exponential(0.01, n)
    )
    d = fit_link(f)["link"]["delay"]
    assert d["distribution"] == "normal" and abs(d["base_ms"] - 40.0) < 0.3 and abs(d["jitter_ms"] - 5.0) < 0.3

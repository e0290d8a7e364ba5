"""Scheduled faults (swarm_emu/scenario/faultspec.py): each has an observable effect in the recorded data
and ends when stated, is judged, fails the run when recovery is slower than stated, is validated with
path-qualified errors, and (slow) lockstep `up` with faults equals `sim`."""

import json
from collections import Counter

import numpy as np
import pytest
import yaml

from link.model import DECISION_DTYPE, REASONS
from swarm_emu.cli import main
from swarm_emu.errors import ScenarioError
from swarm_emu.results.runfolder import read_trajectory
from swarm_emu.scenario import load_scenario
from swarm_emu.sim import simulate
from tests.conftest import SCENARIOS, exit_of, link_records, same_records

SEVEN = yaml.safe_load((SCENARIOS / "seven.yaml").read_text())


def scenario(write_yaml, faults, **top):
    data = {**SEVEN, "faults": faults, "duration_s": 12, "expect": {}, **top}
    data.pop("transport", None)
    return write_yaml(data)


def decisions(path):
    """Every link decision of a run of the scenario, by the reference link model (frame by frame), as
    dicts; and that run's trajectory, which the fast path's (sim's default) and the compiled link
    model's must equal, as their decisions must."""
    blocks, compiled_blocks = [], []
    sc = load_scenario(path)
    res = simulate(sc, engine="reference", on_decisions=blocks.append)
    compiled = simulate(sc, engine="compiled", on_decisions=compiled_blocks.append)
    fast = simulate(sc)
    assert np.array_equal(res.eta, fast.eta) and np.array_equal(res.eta_dot, fast.eta_dot)
    assert np.array_equal(compiled.eta, fast.eta) and np.array_equal(compiled.eta_dot, fast.eta_dot)
    rec = np.concatenate(blocks) if blocks else np.zeros(0, dtype=DECISION_DTYPE)
    assert same_records(rec, np.concatenate(compiled_blocks) if compiled_blocks else rec[:0])
    return [
        {
            "t": float(r["t_send_s"]),
            "src": int(r["src"]),
            "dst": int(r["dst"]),
            "reason": REASONS[r["reason"]],
            "delay_s": float(r["delay_s"]),
            "decision": "deliver" if r["reason"] == 0 else "drop",
        }
        for r in rec
    ], fast


def run_sim(tmp_path, path, *extra):
    out = tmp_path / "sim"
    code = main(["sim", str(path), "--out", str(out), "-q", "--no-plots", *extra])
    return code, out, json.loads((out / "summary.json").read_text())


def test_a_partition_delivers_nothing_across_it_and_heals_when_stated(tmp_path, write_yaml):
    path = scenario(
        write_yaml,
        [{"type": "partition", "at_s": 2, "until_s": 6, "groups": [[1, 2, 3], [4, 5, 6, 7]]}],
        link={"range_m": 1000},
    )  # (at 30 m the two halves drift out of range of each other for good)
    code, out, s = run_sim(tmp_path, path)
    ev, _ = decisions(path)
    a = {1, 2, 3}
    across = [e for e in ev if (e["src"] in a) != (e["dst"] in a)]
    inside = [e for e in across if 2.0 <= e["t"] < 6.0]
    assert inside and all(e["reason"] in ("partition", "out_of_range") for e in inside)
    assert Counter(e["reason"] for e in inside)["partition"] > 100
    assert any(e["decision"] == "deliver" for e in across if e["t"] >= 6.0)  # healed
    assert any(e["decision"] == "deliver" for e in across if e["t"] < 2.0)
    within = [e for e in ev if (e["src"] in a) == (e["dst"] in a) and 2.0 <= e["t"] < 6.0]
    assert not any(e["reason"] == "partition" for e in within)
    (f,) = s["faults"]
    assert (f["t0_s"], f["t1_s"], f["type"]) == (2.0, 6.0, "partition")
    books = s["link_accounting"]  # the fast path's books: the same fates, 200 steps x 24 pairs
    assert books["balanced"] and books["totals"]["partition"] == 200 * 24 == sum(e["reason"] == "partition" for e in ev)
    assert f["formation_error_m_peak_during"] > s["tolerances"]["position_m"]


def test_a_one_way_link_delivers_one_way_only(tmp_path, write_yaml):
    path = scenario(write_yaml, [{"type": "one_way", "at_s": 1, "duration_s": 4, "src": [1], "dst": [2]}])
    recs, _ = decisions(path)
    ev = [e for e in recs if 1.0 <= e["t"] < 5.0]
    one_two = Counter(e["reason"] for e in ev if (e["src"], e["dst"]) == (1, 2))
    two_one = Counter(e["reason"] for e in ev if (e["src"], e["dst"]) == (2, 1))
    assert set(one_two) == {"one_way"} and two_one["delivered"] == 200


def test_a_blackout_silences_a_vehicle_both_ways_and_its_neighbours_states_of_it_age(tmp_path, write_yaml):
    path = scenario(write_yaml, [{"type": "blackout", "at_s": 2, "duration_s": 3, "vehicles": [4]}])
    recs, _ = decisions(path)
    ev = [e for e in recs if 2.0 <= e["t"] < 5.0 and 4 in (e["src"], e["dst"])]
    assert ev and {e["reason"] for e in ev} == {"blackout"} and len(ev) == 150 * 12
    after = [e for e in recs if e["t"] >= 5.0 and e["src"] == 4 and e["decision"] == "deliver"]
    assert after


def test_a_loss_burst_loses_its_share_of_frames(tmp_path, write_yaml):
    path = scenario(write_yaml, [{"type": "loss_burst", "at_s": 2, "duration_s": 6, "loss": 0.3}])
    _, out, _ = run_sim(tmp_path, path)
    ev = [e for e in link_records(out) if 2.0 <= e["t"] < 8.0 and e["reason"] != "out_of_range"]
    n = len(ev)
    lost = sum(e["reason"] == "loss_burst" for e in ev)
    assert n > 3000 and abs(lost / n - 0.3) < 4 * np.sqrt(0.3 * 0.7 / n)  # a binomial's 4 sigma
    assert not any(e["reason"] == "loss_burst" for e in link_records(out) if not 2.0 <= e["t"] < 8.0)


def test_a_delay_spike_adds_its_delay_to_those_frames_only(tmp_path, write_yaml):
    path = scenario(
        write_yaml, [{"type": "delay_spike", "at_s": 2, "duration_s": 2, "extra_delay_ms": 150, "vehicles": [3]}]
    )
    _, out, _ = run_sim(tmp_path, path)
    ev = [e for e in link_records(out) if e["decision"] == "deliver"]
    spiked = {round(e["delay_s"], 9) for e in ev if e["dst"] == 3 and 2.0 <= e["t"] < 4.0}
    assert spiked == {0.15}
    assert {round(e["delay_s"], 9) for e in ev if not (e["dst"] == 3 and 2.0 <= e["t"] < 4.0)} == {0.0}


def test_reorder_holds_back_its_share_and_duplicate_delivers_copies_all_in_the_books(tmp_path, write_yaml):
    path = scenario(
        write_yaml,
        [
            {
                "type": "reorder",
                "at_s": 2,
                "duration_s": 4,
                "probability": 0.25,
                "extra_delay_ms": 100,
                "vehicles": [3],
            },
            {"type": "duplicate", "at_s": 2, "duration_s": 4, "probability": 0.4, "gap_ms": 30, "vehicles": [5]},
        ],
    )
    _, out, s = run_sim(tmp_path, path)
    ev = [e for e in link_records(out) if e["decision"] == "deliver"]
    held = [e for e in ev if e["dst"] == 3 and 2.0 <= e["t"] < 6.0]
    late = sum(round(e["delay_s"], 9) == 0.1 for e in held)
    assert len(held) >= 1000 and abs(late / len(held) - 0.25) < 4 * np.sqrt(0.25 * 0.75 / len(held))
    assert {round(e["delay_s"], 9) for e in ev if e["dst"] != 3 or not 2.0 <= e["t"] < 6.0} == {0.0}
    books = s["link_accounting"]
    assert books["balanced"]  # a copy is on top of the fates, never one of them
    copies = sum(r.get("duplicate", 0) for p, r in books["pairs"].items() if p.endswith("->5"))
    made = sum(1 for e in link_records(out) if e["dst"] == 5 and 2.0 <= e["t"] < 6.0 and e["decision"] == "deliver")
    assert made >= 1000 and abs(copies / made - 0.4) < 4 * np.sqrt(0.4 * 0.6 / made)
    assert not any(r.get("duplicate") for p, r in books["pairs"].items() if not p.endswith("->5"))


def test_vehicle_faults_change_the_run_from_their_step_on_and_thruster_holds_the_limit(write_yaml):
    base = load_scenario(scenario(write_yaml, [], limits={"max_accel_mps2": 2.0}))
    plain = simulate(base)
    for fault in (
        {"type": "wrong", "at_s": 3, "duration_s": 3, "vehicles": [2], "bias_m": [8, 0, 0]},
        {"type": "stuck", "at_s": 3, "duration_s": 3, "vehicles": [2]},
        {"type": "thruster", "at_s": 3, "duration_s": 3, "vehicles": [2], "fraction": 0.1},
    ):
        got = simulate(load_scenario(scenario(write_yaml, [fault], limits={"max_accel_mps2": 2.0})))
        k = 150  # 3 s at 50 Hz: sample k is the state before step k, the first under the fault
        assert np.array_equal(got.eta[: k + 1], plain.eta[: k + 1]), fault["type"]
        assert not np.array_equal(got.eta[k + 2 :], plain.eta[k + 2 :]), fault["type"]
        if fault["type"] == "thruster":
            dv = np.linalg.norm(np.diff(got.eta_dot[:, 1, :3], axis=0), axis=1) / base.h_s
            assert dv[k : k + 150].max() <= 0.2 + 1e-9 and dv[:k].max() > 0.5  # 10% of 2 m/s^2, and more before


def test_a_slow_recovery_fails_the_run_and_its_junit_case(tmp_path, write_yaml):
    path = scenario(
        write_yaml,
        [
            {
                "name": "split",
                "type": "partition",
                "at_s": 1,
                "until_s": 7,
                "groups": [[1, 2, 3], [4, 5, 6, 7]],
                "expect": {"recovers_within_s": 0.01},
            }
        ],
        duration_s=14,
    )
    code, out, s = run_sim(tmp_path, path, "--junit", str(tmp_path / "j.xml"))
    assert code == 1 and not s["passed"]
    (case,) = [e for e in s["expectations"] if e["name"] == "fault split"]
    assert not case["passed"] and case["expected"] == {"recovers_within_s": 0.01}
    xml = (tmp_path / "j.xml").read_text()
    assert 'name="fault split"' in xml and "<failure" in xml
    names = [json.loads(x)["event"] for x in (out / "events.jsonl").read_text().splitlines()]
    assert "fault_start" in names and "fault_end" in names


@pytest.mark.parametrize(
    "fault,where,fragment",
    [
        (
            {"type": "blackout", "at_s": 1, "duration_s": 1, "vehicles": [9]},
            "faults[0].vehicles[0]",
            "not a vehicle id",
        ),
        (
            {"type": "partition", "at_s": 1, "duration_s": 1, "groups": [[1, 2], [2, 3]]},
            "faults[0].groups[1][0]",
            "two groups",
        ),
        (
            {"type": "thruster", "at_s": 1, "duration_s": 1, "vehicles": [1], "fraction": 0.5},
            "faults[0].fraction",
            "max_accel_mps2",
        ),
        ({"type": "blackout", "at_s": 5, "until_s": 3, "vehicles": [1]}, "faults[0].until_s", "after at_s"),
        (
            {"type": "blackout", "at_s": 1, "until_s": 3, "duration_s": 2, "vehicles": [1]},
            "faults[0].until_s",
            "not both",
        ),
        ({"type": "meteor", "at_s": 1}, "faults[0].type", "valid"),
        ({"type": "loss_burst", "at_s": 1, "loss": 1.5}, "faults[0].loss", "<= 1"),
    ],
)
def test_bad_faults_are_path_qualified_errors(write_yaml, fault, where, fragment):
    with pytest.raises(ScenarioError) as e:
        load_scenario(scenario(write_yaml, [fault]))
    assert where in str(e.value) and fragment in str(e.value)


@pytest.mark.parametrize(
    "name", ["partition-heals.yaml", "loss-storm.yaml", "one-way.yaml", "blackout.yaml", "stuck-and-thruster.yaml"]
)
def test_the_shipped_fault_scenarios_pass_their_expectations(tmp_path, name):
    code, out, s = run_sim(tmp_path, SCENARIOS / "faults" / name)
    assert code == 0 and s["passed"], s["expectations"]
    assert all(f["recovered"] for f in s["faults"])


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.parametrize("transport", ["zenoh", "mavlink"])
def test_lockstep_up_with_faults_equals_sim(tmp_path, write_yaml, transport):
    faults = [
        {"type": "partition", "at_s": 1, "until_s": 3, "groups": [[1, 2, 3]]},
        {"type": "loss_burst", "at_s": 2, "duration_s": 2, "loss": 0.4, "vehicles": [5, 6]},
        {"type": "wrong", "at_s": 4, "duration_s": 1, "vehicles": [7], "bias_m": [0, 5, 0]},
        {"type": "thruster", "at_s": 5, "duration_s": 1, "vehicles": [1], "fraction": 0.3},
    ]
    path = scenario(write_yaml, faults, duration_s=7, limits={"max_accel_mps2": 3.0})
    out = tmp_path / "up"
    assert main(
        ["up", str(path), "--clock", "lockstep", "--transport", transport, "--out", str(out), "-q", "--no-plots"]
    ) == exit_of(out)
    sim = simulate(load_scenario(path))
    _, _, eta, eta_dot = read_trajectory(out / "trajectory.csv")
    assert np.array_equal(eta, sim.eta) and np.array_equal(eta_dot, sim.eta_dot)
    s = json.loads((out / "summary.json").read_text())
    assert [f["name"] for f in s["faults"]] == ["partition-0", "loss_burst-1", "wrong-2", "thruster-3"]
    assert s["faults"][0]["link"]["partition"] > 0 and s["faults"][1]["link"]["loss_burst"] > 0

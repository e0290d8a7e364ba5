"""Process faults and adversaries (swarm_emu/up/procfaults.py), carried out by `up` on real OS processes:
a killed vehicle's samples stop and a new process's resume on the stated steps, exactly and identically
in lockstep, and its neighbours take it back; a frozen vehicle goes silent at its neighbours and resumes
at the current time; a scheduled spoofer steers an unsigned swarm and is refused by a signed one."""

import json

import numpy as np
import pytest
import yaml

from swarm_emu.cli import main
from tests.conftest import SCENARIOS, exit_of

pytestmark = [pytest.mark.slow, pytest.mark.network]

SEVEN = yaml.safe_load((SCENARIOS / "seven.yaml").read_text())


def rows_of(out, vid):
    data = np.loadtxt(out / "vehicles" / f"{vid}.csv", delimiter=",", skiprows=1, ndmin=2)
    return np.round(data[:, 0] * 50).astype(int)  # the steps it recorded


def summary(out):
    return json.loads((out / "summary.json").read_text())


def actions(s):
    return [(a["op"], a["vehicle"], a["k"]) for a in s["process_faults"]["actions"]]


def test_kill_then_restart_in_lockstep_is_exact_to_the_step_identical_twice_and_the_swarm_reforms(tmp_path):
    path = SCENARIOS / "faults" / "kill-restart.yaml"  # kill 4 at 26 s for 5 s; restart 6 at 42 s
    outs = [tmp_path / "a", tmp_path / "b"]
    for out in outs:
        assert main(["up", str(path), "--out", str(out), "-q", "--no-plots"]) == 0
    a, b = (o / "trajectory.csv" for o in outs)
    assert a.read_bytes() == b.read_bytes()  # same faults, same seed: the same run
    s = summary(outs[0])
    assert s["passed"] and not s["died"] and all(f["recovered"] for f in s["faults"])
    assert actions(s) == [("kill", 4, 1300), ("spawn", 4, 1550), ("kill", 6, 2100), ("spawn", 6, 2100)]
    k4 = rows_of(outs[0], 4)
    assert k4.max() == 2750 and not ((k4 >= 1300) & (k4 < 1550)).any()  # dead from its step to its end
    assert set(range(1300)) <= set(k4) and set(range(1550, 2751)) <= set(k4)  # nothing recorded was lost
    assert set(rows_of(outs[0], 1)) == set(range(2751))  # the others went on
    assert 4.9 < s["silence_max_s"]["4->1"] < 5.1  # its neighbours heard nothing of it for the 5 s
    procs = s["process_faults"]["processes"]
    assert [p["exit"] for p in procs["4"]] == [-9, 0] and [p["exit"] for p in procs["6"]] == [-9, 0]
    rejoin = {r["vehicle"]: r for r in s["process_faults"]["rejoins"]}
    assert rejoin[4]["first_frame_k"] == 1550 and rejoin[6]["first_frame_k"] == 2100
    # restart_from last: the new process starts from the state the killed one was in at its last step
    tr = np.loadtxt(outs[0] / "vehicles" / "4.csv", delimiter=",", skiprows=1, ndmin=2)
    steps = np.round(tr[:, 0] * 50).astype(int)
    before, after = tr[steps == 1299][0], tr[steps == 1550][0]
    assert np.linalg.norm(after[2:5] - before[2:5]) < 0.2  # (one step of motion at most between them)
    assert s["faults"][0]["others_formation_error_m_peak_during"] < 1.0


def test_a_frozen_vehicle_goes_silent_at_its_neighbours_and_resumes_at_the_current_time(tmp_path, write_yaml):
    data = {
        **SEVEN,
        "duration_s": 10,
        "expect": {},
        "faults": [{"name": "ice", "type": "freeze", "at_s": 4, "duration_s": 2, "vehicles": [3]}],
    }
    out = tmp_path / "up"
    assert main(["up", str(write_yaml(data)), "--out", str(out), "-q", "--no-plots"]) == exit_of(out)
    s = summary(out)
    assert not s["died"] and not s.get("unfinished")
    assert actions(s) == [("stop", 3, 200), ("cont", 3, 300)]
    for pair, silent_s in s["silence_max_s"].items():
        if pair.startswith("3->"):
            assert 1.8 < silent_s < 2.5, pair  # its state aged at every neighbour
        elif not pair.endswith("->3"):
            assert silent_s < 0.5, pair  # and no one else's did
    k3 = rows_of(out, 3)
    assert not ((k3 > 205) & (k3 < 295)).any() and k3.max() == 500  # no steps while stopped; on to the end
    resumed = [
        json.loads(x) for x in (out / "vehicles" / "3.events.jsonl").read_text().splitlines() if '"resumed"' in x
    ]
    assert len(resumed) == 1
    r = resumed[0]
    # on from the step of the time it ran again, not from the one it stopped at (continued at step 300; a
    # loaded machine may run it a few steps later: CI's once did at 310, 2.2 s after it stopped)
    assert 295 <= r["k"] <= 325 and 195 <= r["k_from"] <= 205
    assert abs(r["k"] - (r["k_from"] + r["stopped_s"] * 50)) <= 2
    assert s["process_faults"]["onset_late_ms"]["max"] < 100  # (the benchmark measures it properly)


def test_a_vehicle_restarted_in_real_time_sends_again_and_is_taken_back(tmp_path, write_yaml):
    data = {**SEVEN, "duration_s": 10, "expect": {}, "faults": [{"type": "restart", "at_s": 4, "vehicles": [5]}]}
    out = tmp_path / "up"
    assert main(["up", str(write_yaml(data)), "--out", str(out), "-q", "--no-plots"]) == exit_of(out)
    s = summary(out)
    assert not s["died"]
    (r,) = s["process_faults"]["rejoins"]
    assert r["kill_to_first_frame_s"] is not None and r["first_frame_k"] > 200
    k5 = rows_of(out, 5)
    assert k5.max() == 500 and (k5 > r["first_frame_k"]).sum() > 100  # its new process ran to the end
    acc = s["link_accounting"]["pairs"]["5->1"]
    assert acc["admitted"] > 450  # its neighbours took its frames again (both lives: ~10 s at 50 Hz)


@pytest.mark.realtime
@pytest.mark.parametrize("signed", [False, True])
def test_a_scheduled_spoofer_steers_an_unsigned_swarm_and_a_signed_one_refuses_it(tmp_path, signed):
    out = tmp_path / "up"
    args = [
        "up",
        str(SCENARIOS / "faults" / "spoof-replay.yaml"),
        "--duration-s",
        "42",
        "--out",
        str(out),
        "-q",
        "--no-plots",
    ]
    if signed:
        key = tmp_path / "swarm.key"
        assert main(["keygen", str(key)]) == 0
        args += ["--signing-key", str(key)]
    code = main(args)
    s = summary(out)
    spoofed_to = [v["rejected"].get("from_future", 0) for v in s["vehicles_detail"] if v["id"] in (1, 2)]
    if not signed and min(spoofed_to) > 300:
        # Known intermittent fault of the attacker (seen once in six clean-clone runs, 2026-12-18): every
        # spoofed frame reached its targets more than their 0.14 s window ahead of their clocks, so nothing
        # was spoofed.  The swarm's own refusal is not what is tested here: run the demonstration once more,
        # and say so.
        print(f"the spoofer's frames all came from the future ({spoofed_to}): running the unsigned case again")
        args[args.index("--out") + 1] = str(tmp_path / "again")
        code, out = main(args), tmp_path / "again"
        s = summary(out)
    spoof = s["faults"][0]
    sent = {a["fault"]: a.get("sent") for a in s["process_faults"]["actions"] if a["op"] == "end_attack"}
    assert sent["spoof-3"]["spoof"] > 300 and sent["replay-5"]["replay"] > 100
    if signed:
        assert code == 0 and s["passed"]
        assert spoof["drift_m_peak_during"] < 0.5
        assert s["frames_rejected"]["unsigned"] > 300 and s["frames_rejected"].get("replayed", 0) > 0
    else:
        assert code == 1 and not s["passed"]
        # the swarm followed the forged vehicle 3: some 7 m in the 8 s (CI once 1.3 m, many of the spoofed
        # frames late), where the expectation allows 1 m
        assert spoof["drift_m_peak_during"] > 1.0, (spoof, s["frames_rejected"], spoofed_to)
        case = next(c for c in s["expectations"] if c["name"] == "fault spoof-3")
        assert not case["passed"]

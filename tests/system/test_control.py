"""Live control of a running swarm: `swarm-emu status`, `inject` and `clear` through the run's router,
checked by the orchestrator, taken by the vehicles at a recorded step, and reproduced by the replay."""

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from swarm_emu.results.runfolder import read_trajectory
from swarm_emu.scenario import load_scenario
from swarm_emu.sim import simulate
from tests.conftest import SCENARIOS, exit_of

pytestmark = [pytest.mark.network, pytest.mark.slow]


def cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "swarm_emu", *map(str, args)], capture_output=True, text=True, timeout=60
    )


@pytest.fixture
def start_up(running_up):
    """`swarm-emu up seven.yaml` for 20 s, once it has started (ended with the test, whatever happens).  The
    tests' commands take about 5 s here; a 10 s run once ended before the last of them on a slow host."""
    return lambda out: running_up(SCENARIOS / "seven.yaml", out, "--duration-s", "20", "-q", "--no-plots")


def test_inject_status_and_clear_on_a_running_swarm(tmp_path, start_up):
    out = tmp_path / "run"
    proc = start_up(out)
    st = cli("status", out)
    assert st.returncode == 0, st.stderr
    status = json.loads(st.stdout)
    assert status["running"] == list(range(1, 8)) and all(isinstance(k, int) for k in status["k"].values())
    ok = cli("inject", out, "thruster", "--vehicles", 2, "--fraction", 0)
    assert ok.returncode == 0 and "takes effect" in ok.stdout, ok.stderr
    bad = cli("inject", out, "thruster", "--vehicles", 9, "--fraction", 0)
    assert bad.returncode == 2 and "no running vehicle 9" in bad.stderr and "Traceback" not in bad.stderr
    bad = cli("inject", out, "thruster", "--vehicles", 2, "--fraction", 0.5)  # no acceleration limit to cut
    assert bad.returncode == 2 and "max_accel_mps2" in bad.stderr
    bad = cli("inject", out, "partition", "--vehicles", 2)
    assert bad.returncode == 2 and "--groups is required" in bad.stderr
    bad = cli("inject", out, "loss_burst", "--loss", 0.5)  # over an ideal link: the fast path, no link model
    assert bad.returncode == 2 and "needs the link model" in bad.stderr
    ok = cli("inject", out, "wrong", "--vehicles", 5, "--bias-m", 4, 0, 0)
    assert ok.returncode == 0, ok.stderr
    time.sleep(1.0)
    ok = cli("clear", out, "wrong", "--vehicles", 5)
    assert ok.returncode == 0, ok.stderr
    assert proc.wait(timeout=60) == exit_of(out), proc.stderr.read()
    late = cli("status", out)
    assert late.returncode == 3 and "still running" in late.stderr
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    (thr,) = [e for e in events if e.get("event") == "fault_injected" and e["fault"] == "thruster"]
    (wrong,) = [e for e in events if e.get("event") == "fault_injected" and e["fault"] == "wrong"]
    (cleared,) = [e for e in events if e.get("event") == "fault_cleared"]
    assert thr["vehicle"] == 2 and thr["at_k"] == thr["k"] + 2 and cleared["k0"] == wrong["at_k"] < cleared["k1"]
    t, ids, _, eta_dot = read_trajectory(out / "trajectory.csv")
    k = thr["at_k"]
    dv = np.abs(np.diff(eta_dot[:, list(ids).index(2), :3], axis=0)).max(axis=1)
    assert dv[:k].max() > 1e-3 and dv[k:].max() == 0.0  # its motors off from the recorded step on
    replay = load_scenario(out / "scenario-replay.yaml")
    assert sorted(f.__struct_config__.tag for f in replay.faults) == ["thruster", "wrong"]
    w = next(f for f in replay.faults if f.__struct_config__.tag == "wrong")
    assert (round(w.at_s * 50), round(w.until_s * 50)) == (cleared["k0"], cleared["k1"])
    again = simulate(replay)
    dv = np.abs(np.diff(again.eta_dot[:, 1, :3], axis=0)).max(axis=1)
    assert dv[k:].max() == 0.0 and dv[:k].max() > 1e-3


def test_a_live_partition_is_taken_by_every_vehicle_from_one_step_and_replays(tmp_path, start_up):
    out = tmp_path / "run"
    proc = start_up(out)
    time.sleep(2.0)
    bad = cli("inject", out, "partition", "--groups", "1,2,9")
    assert bad.returncode == 2 and "9 is not a vehicle" in bad.stderr
    ok = cli("inject", out, "partition", "--groups", "1,2,3")
    assert ok.returncode == 0 and "for frames sent from step" in ok.stdout, ok.stderr
    time.sleep(2.0)
    ok = cli("clear", out, "partition")
    assert ok.returncode == 0, ok.stderr
    assert proc.wait(timeout=60) == exit_of(out), proc.stderr.read()
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    took = [e for e in events if e.get("event") == "link_fault_injected"]
    ended = [e for e in events if e.get("event") == "link_fault_cleared"]
    assert sorted(e["vehicle"] for e in took) == list(range(1, 8)) and len(ended) == 7
    (k0,), (k1,) = {e["at_k"] for e in took}, {e["k1"] for e in ended}  # one step for the whole swarm
    assert not any(e["late"] for e in took + ended) and k1 - k0 > 50
    s = json.loads((out / "summary.json").read_text())
    dropped = s["link_accounting"]["totals"].get("partition", 0)
    assert abs(dropped - (k1 - k0) * 24) <= 0.02 * (k1 - k0) * 24  # every frame across it in the window
    replay = load_scenario(out / "scenario-replay.yaml")
    (f,) = replay.faults
    assert f.__struct_config__.tag == "partition" and f.groups == [[1, 2, 3]]
    assert (round(f.at_s * 50), round(f.until_s * 50)) == (k0, k1)


def test_a_folder_that_is_no_run_is_a_clear_error(tmp_path):
    r = cli("status", tmp_path)
    assert r.returncode == 2 and "not a run folder" in r.stderr

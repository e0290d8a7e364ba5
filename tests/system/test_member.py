"""A real vehicle as a member of the formation (vehicles.external): a script running the project's own law on
pymavlink plays it over UDP; the swarm with it forms the V as `sim` of the same swarm does, its state is in
trajectory.csv and judged; its silence is a blackout in the books and events, never a crash; garbage
from it is counted; sim and lockstep refuse it, saying why."""

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from swarm_emu.cli import main
from swarm_emu.errors import ScenarioError
from swarm_emu.results.runfolder import read_trajectory
from swarm_emu.scenario import load_scenario
from tests.conftest import SCENARIOS

pytestmark = [pytest.mark.slow, pytest.mark.network]

PLAYER = Path(__file__).with_name("real_vehicle.py")


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def scenario(write_yaml, port: int, duration_s: float = 15.0, name: str = "member.yaml", external=True):
    data = yaml.safe_load((SCENARIOS / "seven.yaml").read_text())
    data.update(duration_s=duration_s, expect={}, clock="realtime")
    data["mavlink"] = {"gcs": "none"}
    if external:
        data["vehicles"]["external"] = [{"id": 7, "endpoint": f"udpin:127.0.0.1:{port}", "silent_after_s": 0.5}]
    return write_yaml(data, name)


def run_with_player(sc_path, port, out, *player_args) -> dict:
    player = subprocess.Popen(
        [sys.executable, str(PLAYER), str(sc_path), "7", str(port), *player_args], stderr=subprocess.PIPE, text=True
    )
    try:
        assert main(["up", str(sc_path), "--out", str(out), "-q", "--no-plots"]) == 0  # (no expectations: it finishes)
        player.wait(timeout=30)
    finally:
        if player.poll() is None:
            player.kill()
            player.wait()
    assert player.returncode == 0, player.stderr.read()
    return json.loads((out / "summary.json").read_text())


def test_a_real_vehicle_in_the_formation_forms_the_v_as_sim_says(tmp_path, write_yaml):
    port = free_udp_port()
    sc = scenario(write_yaml, port)
    s = run_with_player(sc, port, tmp_path / "up")
    assert s["converged"] and not s["died"], s.get("unfinished")
    ext = s["external_vehicles"]["7"]
    assert ext["states"] >= 0.8 * 50 * 15 and ext["blackouts"] == 0
    # it hears the swarm through the link model: each state delivered to it (in range of it) sent on to it
    # once, the newest of each neighbour at each step (a step run late takes two of one and sends the newer:
    # 99.7-99.9% of them here, 88.6% in one loaded CI run)
    to_it = sum(p["delivered"] for k, p in s["link_accounting"]["pairs"].items() if k.endswith("->7"))
    assert 0.8 * to_it <= ext["forwarded"] <= to_it and to_it > 1000
    assert s["link_accounting"]["sent"]["7"] >= 0.9 * 50 * 15  # and the swarm hears it like any member
    assert ext["noise_bytes"] == 0 and ext["undecodable"] == 0
    t, ids, eta, _ = read_trajectory(tmp_path / "up" / "trajectory.csv")
    assert 7 in [int(v) for v in ids]  # its state recorded, and judged in the formation error
    sim = write_yaml(
        {
            **yaml.safe_load(Path(sc).read_text()),
            "vehicles": {**yaml.safe_load(Path(sc).read_text())["vehicles"], "external": []},
        },
        "sim.yaml",
    )
    assert main(["sim", str(sim), "--out", str(tmp_path / "sim"), "-q", "--no-plots"]) == 0
    ref = json.loads((tmp_path / "sim" / "summary.json").read_text())
    assert abs(s["convergence_time_s"] - ref["convergence_time_s"]) <= max(1.5, 0.3 * ref["convergence_time_s"])
    assert s["final_formation_error_m"] <= 10 * max(ref["final_formation_error_m"], 0.01)


def test_its_silence_is_a_blackout_and_its_garbage_is_counted(tmp_path, write_yaml):
    port = free_udp_port()
    sc = scenario(write_yaml, port)
    s = run_with_player(sc, port, tmp_path / "up", "--silent", "6", "9", "--garbage", "2", "3")
    assert not s["died"] and not s.get("stalled") and not s.get("interrupted")
    ext = s["external_vehicles"]["7"]
    assert ext["blackouts"] == 1 and 2.0 <= ext["blackout_s"] <= 4.0, ext
    assert ext["noise_bytes"] > 0 and ext["bad_frame"] > 0  # its garbage, found and counted
    assert ext["states"] >= 0.6 * 50 * 15
    events = [json.loads(line) for line in (tmp_path / "up" / "events.jsonl").read_text().splitlines() if line]
    gone = [e for e in events if e.get("event") == "external_silent"]
    back = [e for e in events if e.get("event") == "external_back"]
    assert len(gone) == 1 and len(back) == 1 and 6.0 <= gone[0]["t"] <= 7.5 and 2.0 <= back[0]["silent_s"] <= 4.0
    # nothing was sent for it meanwhile (the books count only what was), and they balance
    books = s["link_accounting"]
    assert books["balanced"] and 0.75 * 750 <= books["sent"]["7"] <= 0.9 * 750, books["sent"]
    # its neighbours heard nothing from it meanwhile: the gap is in every one's books
    gaps = [x for k, x in s["silence_max_s"].items() if k.startswith("7->")]
    assert len(gaps) == 6 and all(2.0 <= g <= 3.5 for g in gaps), gaps  # (3 s, less the 0.5 s it is held)


def test_sim_and_lockstep_refuse_a_real_vehicle_saying_why(tmp_path, write_yaml):
    sc = scenario(write_yaml, 14570)
    with pytest.raises(ScenarioError, match="needs clock: realtime"):
        load_scenario(write_yaml({**yaml.safe_load(Path(sc).read_text()), "clock": "lockstep"}, "l.yaml"))
    assert main(["sim", str(sc), "--out", str(tmp_path / "sim"), "-q"]) == 2
    data = yaml.safe_load(Path(sc).read_text())
    data["vehicles"]["external"][0]["endpoint"] = "udpclient:127.0.0.1:14570"
    with pytest.raises(ScenarioError, match="vehicles.external"):
        load_scenario(write_yaml(data, "u.yaml"))
    data["vehicles"]["external"][0].update(endpoint="udpin:127.0.0.1:14570", id=9)
    with pytest.raises(ScenarioError, match="not a vehicle id"):
        load_scenario(write_yaml(data, "i.yaml"))

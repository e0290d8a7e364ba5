"""`swarm-emu up`: real OS processes, real Zenoh sessions on loopback, supervision, clean stops.

All marked ``network`` (they open sockets on 127.0.0.1) and most ``slow``.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from swarm_emu.cli import main
from swarm_emu.results.runfolder import read_trajectory
from swarm_emu.scenario import load_scenario
from swarm_emu.sim import simulate
from swarm_emu.up.orchestrator import free_port
from tests.conftest import ROOT, SCENARIOS, exit_of, link_records, misses_said, misses_within

pytestmark = pytest.mark.network


def up_cmd(*args):
    return [sys.executable, "-m", "swarm_emu", "up", *map(str, args)]


def wait_for(path: Path, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        assert time.monotonic() < deadline, f"{path} never appeared"
        time.sleep(0.05)


def wait_running(folder: Path, timeout_s: float = 60.0) -> None:
    events = folder / "events.jsonl"
    deadline = time.monotonic() + timeout_s
    while True:
        if events.exists() and '"run_start"' in events.read_text():
            return
        assert time.monotonic() < deadline, "the run never started"
        time.sleep(0.05)


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            return "State:\tZ" not in f.read()
    except FileNotFoundError:
        return False


def events(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]


@pytest.mark.slow
@pytest.mark.parametrize("spawn", ["fork", "exec"])
def test_lockstep_up_equals_sim_bit_for_bit(tmp_path, monkeypatch, spawn):
    """Vehicles forked from the warm fork server (the default), and each its own interpreter."""
    monkeypatch.setenv("SWARM_EMU_SPAWN", spawn)
    out = tmp_path / "up"
    assert (
        main(["up", str(SCENARIOS / "seven.yaml"), "--clock", "lockstep", "--out", str(out), "-q", "--no-plots"]) == 0
    )
    t, ids, eta, eta_dot = read_trajectory(out / "trajectory.csv")
    sim = simulate(load_scenario(SCENARIOS / "seven.yaml"))
    assert list(ids) == list(range(1, 8))
    assert np.array_equal(t, sim.t)
    assert np.array_equal(eta, sim.eta) and np.array_equal(eta_dot, sim.eta_dot)
    s = json.loads((out / "summary.json").read_text())
    assert s["converged"] and s["passed"] and s["clock"] == "lockstep"
    # the close's own arrays (from the vehicles' binary records) made the summary: sim's figures
    assert main(["sim", str(SCENARIOS / "seven.yaml"), "--out", str(tmp_path / "sim"), "-q", "--no-plots"]) == 0
    s_sim = json.loads((tmp_path / "sim" / "summary.json").read_text())
    for key in ("final_formation_error_m", "final_velocity_spread_mps", "min_separation_m", "convergence_time_s"):
        assert s[key] == s_sim[key], key
    assert not list((out / "vehicles").glob("*.bin"))  # (records for the close alone, removed by it)
    ep = json.loads((out / "endpoints.json").read_text())
    assert (ep["fork_server_pid"] is not None) == (spawn == "fork") and len({v["pid"] for v in ep["vehicles"]}) == 7
    if spawn == "fork":  # (main() in this process: no swarm_emu.__main__ before it, so nothing prestarted)
        assert [e["prestarted"] for e in events(out) if e["event"] == "fork_server"] == [False]
    loads = [v["kernel_loads"] for v in s["vehicles_detail"]]  # compiler-lock takes: kernels loaded
    assert loads == [0] * 7 if spawn == "fork" else all(n > 0 for n in loads), loads


@pytest.mark.realtime
@pytest.mark.slow
def test_realtime_up_converges_with_distinct_processes_and_real_zenoh_samples(tmp_path, spawn):
    """An outside Zenoh client sees every vehicle's MAVLink frames on its own key, from its own process."""
    import zenoh

    from vehicle.codec import Decoder, Heard

    port = free_port()
    out = tmp_path / "rt"
    proc = spawn(
        up_cmd(SCENARIOS / "seven.yaml", "--out", out, "-q", "--listen", f"tcp/127.0.0.1:{port}"),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        wait_for(out / "endpoints.json")
        seen: dict[str, int] = {}
        sysids: dict[str, set] = {}
        dec = Decoder()

        def on(sample):
            key = str(sample.key_expr)
            seen[key] = seen.get(key, 0) + 1
            for item in dec.decode(sample.payload.to_bytes()):
                if isinstance(item, Heard):
                    sysids.setdefault(key, set()).add(item.sysid)

        # the run's own client configuration for tools, opened as it is (the router refuses anonymous sessions)
        with zenoh.open(zenoh.Config.from_file(str(out / "private" / "zenoh-external.json5"))) as s:
            s.declare_subscriber("swarm/seven/*/mavlink", on)
            wait_running(out)
            pinned = {
                v["pid"]: (v["cpu"], os.sched_getaffinity(v["pid"]))
                for v in json.loads((out / "endpoints.json").read_text())["vehicles"]
            }
            policies = {os.sched_getscheduler(pid) for pid in pinned}
            names = {
                pid: {Path(t, "comm").read_text().strip() for t in Path(f"/proc/{pid}/task").iterdir()}
                for pid in pinned
            }
            router_names = {Path(t, "comm").read_text().strip() for t in Path(f"/proc/{proc.pid}/task").iterdir()}
            time.sleep(3.0)
        assert proc.wait(timeout=90) == 0, proc.stderr.read().decode()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert sorted(seen) == sorted(f"swarm/seven/{i}/mavlink" for i in range(1, 8))
    assert all(n > 100 for n in seen.values())  # ~50 Hz each for 3 s
    assert policies == {os.SCHED_OTHER}  # (real time keeps wake-up preemption: batch is lockstep's)
    # a pinned vehicle's Zenoh runtime on one thread under either clock; the router keeps Zenoh's threads
    if len(os.sched_getaffinity(0)) >= 2:  # (pinned)
        assert all(not [n for n in v if n.split("-")[0] in ("net", "rx", "tx", "acc")] for v in names.values()), names
    assert any(n.startswith("rx-") for n in router_names), router_names
    assert all(sysids[f"swarm/seven/{i}/mavlink"] == {i} for i in range(1, 8))
    ep = json.loads((out / "endpoints.json").read_text())
    pids = [v["pid"] for v in ep["vehicles"]]
    assert len(set(pids)) == 7 and proc.pid not in pids
    if len(os.sched_getaffinity(0)) >= 2:  # each vehicle on the one CPU it was placed on, spread over them
        assert all(cpu is not None and mask == {cpu} for cpu, mask in pinned.values())
        assert len({cpu for cpu, _ in pinned.values()}) == min(7, len(os.sched_getaffinity(0)))
        assert ep["router_cpu"] is not None
    s = json.loads((out / "summary.json").read_text())
    assert s["converged"] and s["passed"] and s["clock"] == "realtime"
    assert misses_within(s, 0.05), misses_said(s)
    cpu = s["host_cpu"]  # the machine's cores over the run: seven vehicles at 50 Hz keep some of them busy
    assert cpu["cores"] == os.cpu_count() and 0 < cpu["busy_pct"] <= 100 and 0 <= cpu["steal_pct"] < 100
    (said,) = [e for e in events(out) if e.get("event") == "host_cpu"]
    assert {k: said[k] for k in cpu} == cpu
    for v in s["vehicles_detail"]:
        assert v["exit"] == 0 and v["rx"] > 6 * 1400  # heard the six others nearly every step
        assert 0 < v["uss_mb"] <= v["pss_mb"] <= v["rss_mb"]  # (a forked vehicle shares pages: PSS below RSS)
        # what the fork server made stays shared: its objects are frozen out of the vehicles' collections,
        # which would write to every page of them (a vehicle's own pages were 38% of its RSS so, 11% now)
        assert v["uss_mb"] < 0.25 * v["rss_mb"], (v["uss_mb"], v["rss_mb"])
    mem = s["memory"]
    assert mem["pss_mb"]["sum"] < mem["rss_mb"]["sum"] and mem["machine_available_mb"] > 0
    assert len(mem["rss_series_mb"]) >= 20 and abs(mem["rss_growth_pct"]) < 20  # (a minute: a bucket a 0.6 s)
    for name in ("trajectory.csv", "summary.json", "events.jsonl", "formation_3d.png", "endpoints.json"):
        assert (out / name).exists()
    assert (out / "vehicle-1.tlog").stat().st_size > 1500 * 245
    # the command started its fork server before reading the scenario (swarm_emu.__main__), and it served
    assert [(e["pid"], e["prestarted"]) for e in events(out) if e["event"] == "fork_server"] == [
        (ep["fork_server_pid"], True)
    ]
    assert (out / "vehicles" / "zygote.log").exists()


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="vehicles are pinned only with two CPUs or more")
def test_pinned_lockstep_vehicles_forked_by_a_prestarted_server_run_zenoh_on_one_thread(tmp_path, spawn):
    """Their Zenoh runtime comes with each spawn request (the server was started before the scenario was
    read): without it a vehicle has Zenoh's net, rx and tx threads beside its own.  And every thread is
    batch-scheduled (lockstep: throughput, not wake-up latency)."""
    out = tmp_path / "one"
    proc = spawn(
        up_cmd(SCENARIOS / "seven.yaml", "--clock", "lockstep", "--duration-s", "600", "--out", out, "-q"),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        wait_running(out)
        threads, policies = {}, set()
        for v in json.loads((out / "endpoints.json").read_text())["vehicles"]:
            tasks = list(Path(f"/proc/{v['pid']}/task").iterdir())
            threads[v["id"]] = sorted(Path(t, "comm").read_text().strip() for t in tasks)
            policies |= {os.sched_getscheduler(int(t.name)) for t in tasks}
        router_threads = sorted(Path(t, "comm").read_text().strip() for t in Path(f"/proc/{proc.pid}/task").iterdir())
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 130
    finally:
        if proc.poll() is None:
            proc.kill()
    assert len(threads) == 7
    for vid, names in threads.items():
        assert any(n.startswith("app-") for n in names), (vid, names)  # (a Zenoh session is open)
        assert not [n for n in names if n.split("-")[0] in ("net", "rx", "tx", "acc")], (vid, names)
    assert [e["prestarted"] for e in events(out) if e["event"] == "fork_server"] == [True]
    assert policies == {os.SCHED_BATCH}  # every thread of every vehicle, Zenoh's too (up.placement.batch_scheduling)
    # the embedded router's runtime on one thread but its tx (up.placement.ROUTER_ZENOH)
    assert [n for n in router_threads if n.split("-")[0] == "tx"] == ["tx-0"], router_threads
    assert not [n for n in router_threads if n.split("-")[0] in ("net", "rx", "acc")], router_threads


def _short(tmp_path, write_yaml, duration_s=12.0, clock="realtime"):
    sc = {
        "name": "short",
        "seed": 2,
        "duration_s": duration_s,
        "rate_hz": 20,
        "clock": clock,
        "vehicles": {"count": 4, "initial": {"box_m": [[-5, -5, 0], [5, 5, 5]], "speed_mps": 0.5}},
        "formation": {"shape": "line", "unit_m": 4},
        "link": {"range_m": 100},
    }
    return write_yaml(sc, "short.yaml")


@pytest.mark.slow
def test_kill_9_of_a_vehicle_is_reported_and_the_run_completes(tmp_path, write_yaml, spawn):
    path = _short(tmp_path, write_yaml)
    out = tmp_path / "k"
    proc = spawn(
        up_cmd(path, "--out", out, "-q", "--no-plots"), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    try:
        wait_running(out)
        time.sleep(2.0)
        victim = next(v for v in json.loads((out / "endpoints.json").read_text())["vehicles"] if v["id"] == 3)
        os.kill(victim["pid"], signal.SIGKILL)
        code = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 1  # a vehicle died: the run did not pass
    ev = [e for e in events(out) if e["event"] == "vehicle_exited" and e["id"] == 3]
    assert ev and ev[0]["what"] == "killed by SIGKILL"
    s = json.loads((out / "summary.json").read_text())
    assert s["died"] == [{"id": 3, "exit": -9, "what": "killed by SIGKILL"}]
    assert s["survivors"] == [1, 2, 4] and s["passed"] is False
    data = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    last = {int(v): data[data[:, 1] == v, 0].max() for v in (1, 2, 3, 4)}
    assert last[3] < 6.0 and all(last[v] == pytest.approx(12.0) for v in (1, 2, 4))


@pytest.mark.slow
def test_ctrl_c_leaves_a_complete_run_folder(tmp_path, write_yaml, spawn):
    path = _short(tmp_path, write_yaml, duration_s=60)
    out = tmp_path / "c"
    proc = spawn(up_cmd(path, "--out", out, "-q"), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        wait_running(out)
        time.sleep(2.0)
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 130
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] is True and s["passed"] is False and s["samples"] > 20
    for name in ("trajectory.csv", "events.jsonl", "formation_3d.png", "consensus_x.png", "scenario.yaml"):
        assert (out / name).exists(), name
    from mcap.reader import make_reader

    with open(out / "run.mcap", "rb") as f:  # whole: its summary, and a pose per sample of each vehicle
        counts = make_reader(f).get_summary()
    per_topic = {c.topic: counts.statistics.channel_message_counts.get(i, 0) for i, c in counts.channels.items()}
    assert per_topic["/vehicle/1/pose"] == s["samples"] and per_topic["/vehicle/1/mavlink"] > 0
    assert any(e["event"] == "interrupted" for e in events(out))
    pids = [v["pid"] for v in json.loads((out / "endpoints.json").read_text())["vehicles"]]
    assert not any(alive(p) for p in pids)


def test_kill_9_of_the_orchestrator_leaves_no_process_behind(tmp_path, write_yaml, spawn):
    path = _short(tmp_path, write_yaml, duration_s=60)
    out = tmp_path / "o"
    proc = spawn(up_cmd(path, "--out", out, "-q"), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_for(out / "endpoints.json")
    ep = json.loads((out / "endpoints.json").read_text())
    pids = [v["pid"] for v in ep["vehicles"]] + [ep["fork_server_pid"]]  # the vehicles' parent too
    assert all(alive(p) for p in pids)
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 10
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(alive(p) for p in pids), [_described(p) for p in pids if alive(p)]


def _described(pid: int) -> str:
    """A process still there: which it is and what state it is in (for the failure message)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return f"{pid}: gone"
    keep = [ln for ln in status.splitlines() if ln.split(":")[0] in ("State", "PPid", "SigBlk", "SigCgt")]
    return f"{pid} {cmd.strip()} {'; '.join(keep)}"


def test_port_in_use_is_a_clear_error(tmp_path, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        code = main(
            [
                "up",
                str(SCENARIOS / "line-five.yaml"),
                "--listen",
                f"tcp/127.0.0.1:{port}",
                "--out",
                str(tmp_path / "p"),
                "-q",
            ]
        )
    err = capsys.readouterr().err
    assert code == 3 and "cannot listen on" in err and str(port) in err and "Traceback" not in err


def test_unreachable_router_is_a_clear_error(tmp_path, capsys):
    port = free_port()  # nothing listens there
    t0 = time.monotonic()
    code = main(
        [
            "up",
            str(SCENARIOS / "line-five.yaml"),
            "--connect",
            f"tcp/127.0.0.1:{port}",
            "--out",
            str(tmp_path / "u"),
            "-q",
        ]
    )
    err = capsys.readouterr().err
    assert code == 3 and "cannot reach the Zenoh router" in err and "Traceback" not in err
    assert time.monotonic() - t0 < 30  # no hang


def test_too_many_vehicles_for_mavlink_is_a_clear_error(tmp_path, write_yaml, capsys):
    sc = {
        "name": "big",
        "duration_s": 1,
        "vehicles": {"count": 300, "initial": {"box_m": [[0, 0, 0], [50, 50, 50]]}},
        "formation": {"shape": "grid", "unit_m": 2},
    }
    code = main(["up", str(write_yaml(sc)), "-q", "--out", str(tmp_path / "b")])
    assert code == 3 and "sysids" in capsys.readouterr().err


@pytest.mark.slow
def test_malformed_frames_are_counted_not_fed_to_the_law(tmp_path, write_yaml, spawn):
    """A rogue publisher injects garbage, NaN states and a frame claiming another sysid; the lockstep run
    is still bit-identical to sim and the rejections are counted by reason."""
    import math

    import zenoh
    from pymavlink.dialects.v20 import common as mavlink2

    # long enough in sim time that the run is still going when the rogue frames come (lockstep runs at
    # ~2000 steps/s here)
    path = _short(tmp_path, write_yaml, duration_s=400, clock="lockstep")
    port = free_port()
    out = tmp_path / "m"
    # the experiment lets outsiders publish frames (not the clock): the rogue uses the run's credentials
    proc = spawn(
        up_cmd(
            path, "--out", out, "-q", "--no-plots", "--listen", f"tcp/127.0.0.1:{port}", "--allow-publish", "*/mavlink"
        ),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        wait_running(out)
        mav = mavlink2.MAVLink(None, srcSystem=2, srcComponent=1)
        nan_frame = mav.odometry_encode(
            0,
            mavlink2.MAV_FRAME_LOCAL_NED,
            mavlink2.MAV_FRAME_BODY_FRD,
            math.nan,
            0,
            0,
            [1, 0, 0, 0],
            0,
            0,
            0,
            0,
            0,
            0,
            [0] * 21,
            [0] * 21,
        ).pack(mav)
        with zenoh.open(zenoh.Config.from_file(str(out / "private" / "zenoh-external.json5"))) as s:
            time.sleep(0.5)
            s.put("swarm/short/2/mavlink", b"\xfd\x20garbage-not-mavlink")
            s.put("swarm/short/2/mavlink", nan_frame)
            valid = mav.odometry_encode(
                0,
                mavlink2.MAV_FRAME_LOCAL_NED,
                mavlink2.MAV_FRAME_BODY_FRD,
                1.0,
                0,
                0,
                [1, 0, 0, 0],
                0,
                0,
                0,
                0,
                0,
                0,
                [0] * 21,
                [0] * 21,
            ).pack(mav)
            s.put("swarm/short/3/mavlink", valid)  # sysid 2 on vehicle 3's key
            time.sleep(0.5)
        code = proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 0, proc.stderr.read().decode()
    s = json.loads((out / "summary.json").read_text())
    rej = s["frames_rejected"]
    assert rej.get("non_finite", 0) >= 3 and rej.get("sysid_mismatch", 0) >= 3
    t, _, eta, _ = read_trajectory(out / "trajectory.csv")
    assert np.array_equal(eta, simulate(load_scenario(path)).eta)


@pytest.mark.slow
def test_lockstep_up_over_a_lossy_link_equals_sim_events_and_all(tmp_path):
    path = SCENARIOS / "seven-lossy-ramp.yaml"
    up, sim = tmp_path / "up", tmp_path / "sim"
    assert main(["up", str(path), "--out", str(up), "-q", "--no-plots", "--duration-s", "10"]) == exit_of(up)
    assert main(["sim", str(path), "--out", str(sim), "-q", "--no-plots", "--duration-s", "10"]) == exit_of(sim)
    _, _, e1, d1 = read_trajectory(up / "trajectory.csv")
    _, _, e2, d2 = read_trajectory(sim / "trajectory.csv")
    assert np.array_equal(e1, e2) and np.array_equal(d1, d2)

    def link(folder):
        return sorted((r["t"], r["src"], r["dst"], r["reason"], r["delay_s"] or -1.0) for r in link_records(folder))

    assert link(up) == link(sim) and len(link(up)) > 5000
    # the ages of the states used, from each vehicle's final status and from the model's nodes
    s_up, s_sim = (json.loads((f / "summary.json").read_text()) for f in (up, sim))
    ages = [(s["state_age_p50_ms"], s["state_age_p99_ms"]) for s in (s_up, s_sim)]
    assert ages[0] == ages[1] and ages[0][1] > ages[0][0] > 0


@pytest.mark.realtime
@pytest.mark.slow
def test_realtime_delivered_delay_matches_the_model(tmp_path, write_yaml):
    """With a 200 ms link delay, the states a vehicle acts on are 200 ms old, plus at most a few steps."""
    sc = {
        "name": "delay",
        "seed": 2,
        "duration_s": 6,
        "rate_hz": 20,
        "clock": "realtime",
        "vehicles": {"count": 3, "initial": {"box_m": [[-5, -5, 0], [5, 5, 5]], "speed_mps": 0.5}},
        "formation": {"shape": "line", "unit_m": 4},
        "link": {"range_m": 100, "delay": {"base_ms": 200}},
    }
    out = tmp_path / "d"
    main(["up", str(write_yaml(sc)), "--out", str(out), "-q", "--no-plots"])
    s = json.loads((out / "summary.json").read_text())
    recs = link_records(out)
    assert recs and all(r["delay_s"] == pytest.approx(0.2, abs=1e-9) for r in recs if r["decision"] == "deliver")
    aoi = s["age_of_information"]
    h = 1 / 20
    assert 0.2 - 1e-9 <= aoi["mean_s"] <= 0.2 + 3 * h, aoi
    assert aoi["max_s"] <= 0.2 + 6 * h


@pytest.mark.slow
def test_up_over_an_external_router(tmp_path, write_yaml):
    """--connect: the vehicles and the orchestrator are clients of a router that somebody else runs."""
    from link.zenoh_transport import open_router

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    try:
        path = _short(tmp_path, write_yaml, duration_s=5, clock="lockstep")
        out = tmp_path / "ext"
        assert main(["up", str(path), "--connect", endpoint, "--out", str(out), "-q", "--no-plots"]) == exit_of(out)
    finally:
        router.close()
    ep = json.loads((out / "endpoints.json").read_text())
    assert ep["router"] == endpoint
    t, _, eta, _ = read_trajectory(out / "trajectory.csv")
    assert np.array_equal(eta, simulate(load_scenario(path)).eta)


def test_routers_whose_picked_ports_were_taken_meanwhile_open_on_others(tmp_path, write_yaml, monkeypatch):
    """A port is free only until something else takes it: the embedded routers' own picks move; a port
    the user gave (--listen) does not, and is a one-line error."""
    import socket

    import swarm_emu.up.orchestrator as orch

    blockers = []
    for _ in range(2):  # listening, so no router can bind them
        b = socket.socket()
        b.bind(("127.0.0.1", 0))
        b.listen()
        blockers.append(b)
    taken = [b.getsockname()[1] for b in blockers]
    picks = iter(taken)
    monkeypatch.setattr(orch, "free_port", lambda: next(picks, None) or free_port())  # (the core's, the gate's)
    try:
        path = _short(tmp_path, write_yaml, duration_s=2, clock="lockstep")
        out = tmp_path / "moved"
        assert main(["up", str(path), "--out", str(out), "-q", "--no-plots"]) == exit_of(out) == 0
        moved = [e for e in events(out) if e["event"] == "router_port_taken"]
        assert sorted(int(e["endpoint"].rsplit(":", 1)[1]) for e in moved) == sorted(taken)
        ep = json.loads((out / "endpoints.json").read_text())
        assert {ep["router"], ep["vehicles_router"]} == {e["instead"] for e in moved}
        given = tmp_path / "given"
        code = main(["up", str(path), "--out", str(given), "-q", "--listen", f"tcp/127.0.0.1:{taken[0]}"])
        assert code == 3 and "router_port_taken" not in (given / "events.jsonl").read_text()
    finally:
        for b in blockers:
            b.close()


def test_a_single_vehicle_swarm_runs_in_lockstep(tmp_path, write_yaml):
    """Nobody else talks before the start: the ready phase must not block waiting for a message."""
    sc = {
        "name": "solo",
        "duration_s": 1,
        "rate_hz": 20,
        "clock": "lockstep",
        "vehicles": {"count": 1, "initial": {"box_m": [[0, 0, 0], [1, 1, 1]]}},
        "formation": {"shape": "line"},
    }
    out = tmp_path / "solo"
    assert main(["up", str(write_yaml(sc)), "--out", str(out), "-q", "--no-plots"]) == 0
    t, ids, eta, _ = read_trajectory(out / "trajectory.csv")
    assert list(ids) == [1] and len(t) == 21

"""`up` over MAVLink 2/UDP: lockstep equality with `sim`, a pymavlink ground station on the GCS port,
signing under attack, hostile datagrams, two swarms side by side, ports in use, tlog clocks.

Real vehicle processes, real UDP sockets and real pymavlink frames, on 127.0.0.1 only.
"""

import json
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from swarm_emu.cli import main
from swarm_emu.results.runfolder import read_trajectory
from swarm_emu.scenario import load_scenario
from swarm_emu.sim import simulate
from tests.conftest import SCENARIOS, end_group, exit_of, misses_said, misses_within

pytestmark = [pytest.mark.network, pytest.mark.slow]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def summary(folder: Path) -> dict:
    return json.loads((folder / "summary.json").read_text())


def events(folder: Path) -> list[dict]:
    return [json.loads(x) for x in (folder / "events.jsonl").read_text().splitlines()]


_STARTED: list[subprocess.Popen] = []


def up(*args) -> subprocess.Popen:
    """`swarm-emu up ARGS` in a session of its own, ended with its group when the test ends (``_end_swarms``)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "swarm_emu", "up", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    _STARTED.append(proc)
    return proc


@pytest.fixture(autouse=True)
def _end_swarms():
    """Every swarm a test of this file started is ended when the test ends, passed or failed."""
    yield
    while _STARTED:
        end_group(_STARTED.pop())


def wait_started(folder: Path, timeout_s: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ev = folder / "events.jsonl"
        if ev.exists() and '"run_start"' in ev.read_text():
            return json.loads((folder / "endpoints.json").read_text())
        time.sleep(0.05)
    raise AssertionError("the run never started")


@pytest.mark.parametrize(
    "scenario,fanout", [("seven.yaml", "multicast"), ("seven.yaml", "unicast"), ("seven-lossy-ramp.yaml", "multicast")]
)
def test_lockstep_over_mavlink_equals_sim_bit_for_bit(tmp_path, write_yaml, scenario, fanout):
    import yaml

    data = yaml.safe_load((SCENARIOS / scenario).read_text())
    data["mavlink"] = {"fanout": fanout, "gcs": "none"}
    path = write_yaml(data)
    out = tmp_path / "up"
    code = main(
        [
            "up",
            str(path),
            "--transport",
            "mavlink",
            "--clock",
            "lockstep",
            "--duration-s",
            "10",
            "--out",
            str(out),
            "-q",
            "--no-plots",
        ]
    )
    assert code == exit_of(out)
    sc = load_scenario(path)
    from swarm_emu.scenario import with_overrides

    sim = simulate(with_overrides(sc, duration_s=10.0))
    t, ids, eta, eta_dot = read_trajectory(out / "trajectory.csv")
    assert np.array_equal(t, sim.t) and np.array_equal(eta, sim.eta) and np.array_equal(eta_dot, sim.eta_dot)
    s = summary(out)
    assert s["transport"] == "mavlink" and s["frames_rejected"] == {} and s["link_accounting"]["balanced"]
    ep = json.loads((out / "endpoints.json").read_text())["mavlink"]
    assert ep["vehicles"]["3"] == f"127.0.0.1:{ep['base_port'] + 3}" and ep["fanout"].startswith(fanout)
    if scenario == "seven.yaml" and fanout == "multicast":  # run.mcap: the frames as the tlogs have them
        from mcap.reader import make_reader

        from swarm_emu.results.mcapmerge import tlog_frames

        with open(out / "run.mcap", "rb") as f:
            got: dict[str, list] = {}
            for _, ch, m in make_reader(f).iter_messages(log_time_order=False):
                got.setdefault(ch.topic, []).append((m.log_time, m.data))
        for vid in ids:
            assert got[f"/vehicle/{vid}/mavlink"] == [
                (us * 1000, fr) for us, fr in tlog_frames(out / f"vehicle-{vid}.tlog")
            ]
            poses = [json.loads(d)["pose"]["position"] for _, d in got[f"/vehicle/{vid}/pose"]]
            assert np.array_equal([[p[a] for a in "xyz"] for p in poses], sim.eta[:, vid - 1, :3])


def test_lockstep_with_a_parameter_schedule_and_signing_equals_sim(tmp_path, write_yaml):
    import yaml

    data = yaml.safe_load((SCENARIOS / "seven.yaml").read_text())
    data["parameters"] = [
        {"at_s": 2.0, "vehicle": 3, "name": "FORM_A", "value": 0.5},
        {"at_s": 3.5, "vehicle": 5, "name": "LINK_RANGE_M", "value": 12.0},
    ]
    data["duration_s"] = 8
    path = write_yaml(data)
    key = tmp_path / "k"
    assert main(["keygen", str(key)]) == 0
    out = tmp_path / "up"
    assert main(
        [
            "up",
            str(path),
            "--transport",
            "mavlink",
            "--clock",
            "lockstep",
            "--signing-key",
            str(key),
            "--out",
            str(out),
            "-q",
            "--no-plots",
        ]
    ) == exit_of(out)
    sim = simulate(load_scenario(path))
    plain = simulate(load_scenario(SCENARIOS / "seven.yaml"), steps=400)
    _, _, eta, _ = read_trajectory(out / "trajectory.csv")
    assert np.array_equal(eta, sim.eta) and not np.array_equal(sim.eta, plain.eta)
    sets = [e for e in events(out) if e.get("event") == "param_set"]
    assert [(e["vehicle"], e["name"], e["k"]) for e in sets] == [(3, "FORM_A", 100), (5, "LINK_RANGE_M", 175)]
    assert summary(out)["frames_rejected"] == {}


def test_lockstep_tlogs_follow_the_scenario_clock(tmp_path):
    out = tmp_path / "up"
    assert main(
        [
            "up",
            str(SCENARIOS / "seven.yaml"),
            "--transport",
            "mavlink",
            "--clock",
            "lockstep",
            "--duration-s",
            "6",
            "--out",
            str(out),
            "-q",
            "--no-plots",
        ]
    ) == exit_of(out)  # (6 s: too short to converge)
    from vehicle.clock import LOCKSTEP_TLOG_EPOCH_UNIX_S

    mlog = mavutil.mavlink_connection(str(out / "vehicle-2.tlog"))
    stamps, odometry = [], 0
    while (m := mlog.recv_match()) is not None:
        stamps.append(m._timestamp)
        odometry += m.get_type() == "ODOMETRY"
    assert stamps[0] == pytest.approx(LOCKSTEP_TLOG_EPOCH_UNIX_S, abs=1e-6)
    assert stamps[-1] - stamps[0] == pytest.approx(6.0, abs=0.05)  # scenario time, not the ~0.3 s of wall time
    assert odometry == summary(out)["link_accounting"]["sent"]["2"]  # every state frame sent is in the tlog


class GroundStation:
    """A pymavlink mavutil client on the GCS port: it listens, heartbeats every vehicle, and asks them things."""

    def __init__(self, port: int):
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
        self.mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.msgs: list = []
        self.addrs: dict[int, tuple] = {}
        self.stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop:
            m = self.conn.recv_match(blocking=True, timeout=0.2)
            if m is not None and m.get_type() != "BAD_DATA":
                self.msgs.append(m)

    def learn(self, endpoints: dict) -> None:
        """Each vehicle's address, from the run's endpoints.json."""
        for v, a in endpoints["mavlink"]["vehicles"].items():
            host, port = a.rsplit(":", 1)
            self.addrs[int(v)] = (host, int(port))

    def send(self, sysid: int, msg) -> None:
        self.conn.port.sendto(msg.pack(self.mav), self.addrs[sysid])

    def heartbeat_all(self) -> None:
        for s in list(self.addrs):
            self.send(s, self.mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0))

    def of(self, sysid: int, mtype: str) -> list:
        return [m for m in list(self.msgs) if m.get_srcSystem() == sysid and m.get_type() == mtype]

    def close(self):
        self.stop = True
        self.thread.join()
        self.conn.close()


@pytest.mark.parametrize("transport", ["mavlink", "zenoh"])
def test_a_ground_station_sees_the_swarm_downloads_parameters_and_sets_one(tmp_path, transport):
    """In both transports every vehicle is a MAVLink system on UDP that a ground station reaches."""
    port = free_udp_port()
    out = tmp_path / "up"
    gcs = GroundStation(port)
    try:
        proc = up(
            SCENARIOS / "seven.yaml",
            "--transport",
            transport,
            "--gcs",
            f"udpout:127.0.0.1:{port}",
            "--gcs-control",
            "open",
            "--duration-s",
            "16",
            "--out",
            out,
            "-q",
            "--no-plots",
        )
        gcs.learn(wait_started(out))
        deadline = time.monotonic() + 10
        while len({m.get_srcSystem() for m in gcs.msgs if m.get_type() == "HEARTBEAT"}) < 7:
            assert time.monotonic() < deadline, "not every vehicle's HEARTBEAT reached the ground station"
            time.sleep(0.1)
        gcs.heartbeat_all()
        time.sleep(0.3)
        gcs.send(2, gcs.mav.param_request_list_encode(2, 1))
        deadline = time.monotonic() + 5
        while len({m.param_id for m in gcs.of(2, "PARAM_VALUE")}) < 13:
            assert time.monotonic() < deadline, "the parameter list did not arrive whole"
            time.sleep(0.05)
        values = {m.param_id: m.param_value for m in gcs.of(2, "PARAM_VALUE")}
        assert (
            values["FORM_A"] == 1.0
            and values["LINK_RANGE_M"] == 30.0
            and struct.unpack("<i", struct.pack("<f", values["SYSID_THISMAV"]))[0] == 2
        )
        gcs.send(2, gcs.mav.param_set_encode(2, 1, b"LIM_SPEED_MPS", 0.05, mavlink2.MAV_PARAM_TYPE_REAL32))
        for _ in range(20):
            gcs.heartbeat_all()
            time.sleep(0.25)
        assert proc.wait(timeout=60) == exit_of(out), proc.stderr.read()
    finally:
        gcs.close()
    hb = gcs.of(4, "HEARTBEAT")[-1]
    assert hb.type == mavlink2.MAV_TYPE_SUBMARINE and hb.autopilot == mavlink2.MAV_AUTOPILOT_GENERIC
    assert hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED and gcs.of(4, "SYS_STATUS")
    # the positions a ground station sees are the trajectory's (float32 of the recorded state, at its time)
    t, ids, eta, _ = read_trajectory(out / "trajectory.csv")
    for sysid in range(1, 8):
        lpn = gcs.of(sysid, "LOCAL_POSITION_NED")
        assert len(lpn) > 30
        col = list(ids).index(sysid)
        for m in lpn[5::10]:
            row = int(np.argmin(np.abs(t - m.time_boot_ms / 1000)))
            assert abs(t[row] - m.time_boot_ms / 1000) < 0.001
            assert np.allclose([m.x, m.y, m.z], eta[row, col, :3], atol=1e-4)
        assert gcs.of(sysid, "GLOBAL_POSITION_INT") and gcs.of(sysid, "ATTITUDE")
    # the parameter set was echoed, recorded with its step, and holds vehicle 2's speed from that step on
    echo = [m for m in gcs.of(2, "PARAM_VALUE") if m.param_id == "LIM_SPEED_MPS"]
    assert echo and echo[-1].param_value == pytest.approx(0.05)
    (ev,) = [e for e in events(out) if e.get("event") == "param_set"]
    assert ev["vehicle"] == 2 and ev["name"] == "LIM_SPEED_MPS" and 0 < ev["k"] < 16 * 50
    col = list(ids).index(2)
    _, _, _, eta_dot = read_trajectory(out / "trajectory.csv")
    speed = np.linalg.norm(eta_dot[:, col, :3], axis=1)
    k = int(np.searchsorted(t, ev["t"]))
    assert speed[:k].max() > 0.5 and speed[k + 1 :].max() <= 0.05 + 1e-9
    s = summary(out)
    assert s["ground_station"]["params_set"][0]["name"] == "LIM_SPEED_MPS"
    # the live set, as a schedule: scenario-replay.yaml sets it at the same step in sim
    assert s["replay"] == "scenario-replay.yaml"
    replay = load_scenario(out / "scenario-replay.yaml")
    (p,) = replay.parameters
    assert (p.vehicle, p.name, p.value, round(p.at_s * 50)) == (2, "LIM_SPEED_MPS", pytest.approx(0.05), ev["k"])
    again = simulate(replay)
    speed = np.linalg.norm(again.eta_dot[:, 1, :3], axis=1)
    assert speed[: ev["k"]].max() > 0.5 and speed[ev["k"] + 1 :].max() <= 0.05 + 1e-9
    assert s["ground_station"]["links_up"] >= 7 and s["ground_station"]["frames_sent"] > 7 * 16 * 4 * 3


def _attacked_run(tmp_path, name, kinds, *extra, rate_hz=50):
    out = tmp_path / name
    proc = up(
        SCENARIOS / "attacks" / "spoof.yaml",
        "--duration-s",
        "20",
        "--out",
        out,
        "-q",
        "--no-plots",
        "--gcs",
        "none",
        *extra,
    )
    attacker = subprocess.run(
        [
            sys.executable,
            "-m",
            "swarm_emu",
            "attack",
            str(out),
            "--duration-s",
            "14",
            "--rate-hz",
            str(rate_hz),
            *sum((["--kind", k] for k in kinds), []),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert attacker.returncode == 0, attacker.stderr
    code = proc.wait(timeout=90)
    return code, summary(out), json.loads(attacker.stdout)


@pytest.mark.realtime
def test_signing_refuses_every_attack_while_the_swarm_forms_and_without_it_a_spoof_breaks_the_formation(tmp_path):
    key = tmp_path / "swarm.key"
    assert main(["keygen", str(key)]) == 0
    code, s, sent = _attacked_run(
        tmp_path, "signed", ["spoof", "forged", "huge", "replay", "fuzz"], "--signing-key", key
    )
    assert code == 0 and s["passed"] and not s["died"]
    assert all(n > 100 for n in sent["sent"].values())
    rejected = s["frames_rejected"]
    for reason in ("unsigned", "bad_signature", "replayed", "bad_frame", "truncated"):
        assert rejected.get(reason, 0) > 0, (reason, rejected)
    assert all(d["steps"] == 20 * 50 for d in s["vehicles_detail"])  # nobody stalled
    assert key.read_text().strip() not in "".join(
        p.read_text(errors="replace") for p in (tmp_path / "signed").rglob("*") if p.is_file()
    )

    # twice vehicle 3's rate: each spoofed state, stamped ahead, makes vehicle 3's own next ones old, so at
    # its rate the frames booked as 3's are about as many as it sent (seen +21 of 1000, and once none over)
    code, s, _ = _attacked_run(tmp_path, "unsigned", ["spoof"], rate_hz=100)
    assert code == 1 and not s["passed"]
    assert s["final_formation_error_m"] > 1.0  # vehicle 3's neighbours steered by a vehicle 3 that is not there
    over = s["link_accounting"]["admitted_over_sent"]  # the forged frames, booked as vehicle 3's, are said to be more
    assert over and all(pair.startswith("3->") and n > 300 for pair, n in over.items()), over
    assert s["frames_rejected"]["duplicate_or_old"] > 1000  # vehicle 3's own, behind the spoofer's stamps
    (ev,) = [e for e in events(tmp_path / "unsigned") if e.get("event") == "admitted_over_sent"]
    assert ev["pairs"] == over


def test_two_swarms_side_by_side_take_different_ports_and_do_not_hear_each_other(tmp_path):
    procs = [
        up(
            SCENARIOS / "seven.yaml",
            "--transport",
            "mavlink",
            "--clock",
            "lockstep",
            "--duration-s",
            "8",
            "--out",
            tmp_path / f"run{i}",
            "-q",
            "--no-plots",
        )
        for i in range(2)
    ]
    for p in procs:
        assert p.wait(timeout=120) == exit_of(tmp_path / f"run{procs.index(p)}"), (
            p.stderr.read()
        )  # (8 s: too short to converge)
    bases = {
        json.loads((tmp_path / f"run{i}" / "endpoints.json").read_text())["mavlink"]["base_port"] for i in range(2)
    }
    assert len(bases) == 2
    from swarm_emu.scenario import with_overrides

    sim = simulate(with_overrides(load_scenario(SCENARIOS / "seven.yaml"), duration_s=8.0))
    for i in range(2):
        _, _, eta, _ = read_trajectory(tmp_path / f"run{i}" / "trajectory.csv")
        assert np.array_equal(eta, sim.eta)  # a frame of the other swarm would have changed it
        s = summary(tmp_path / f"run{i}")
        assert s["frames_rejected"] == {} and "unfinished" not in s


def test_a_port_in_use_is_a_one_line_error_exit_3(tmp_path, capsys):
    base = free_udp_port()
    squat = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        squat.bind(("127.0.0.1", base + 3))
    except OSError:
        pytest.skip("the port next to a free one is taken")
    try:
        code = main(
            [
                "up",
                str(SCENARIOS / "seven.yaml"),
                "--transport",
                "mavlink",
                "--base-port",
                str(base),
                "--out",
                str(tmp_path / "up"),
                "-q",
                "--no-plots",
            ]
        )
    finally:
        squat.close()
    err = capsys.readouterr().err.strip()
    assert code == 3 and len(err.splitlines()) == 1
    assert f"127.0.0.1:{base + 3} (vehicle 3) is in use" in err and "base_port" in err


@pytest.mark.realtime
def test_fuzzed_datagrams_are_counted_and_the_swarm_keeps_its_deadlines(tmp_path):
    code, s, sent = _attacked_run(tmp_path, "fuzz", ["fuzz"])
    assert code == 0 and s["passed"] and not s["died"]
    assert sent["sent"]["fuzz"] > 1000
    r = s["frames_rejected"]
    assert r.get("bad_frame", 0) + r.get("truncated", 0) + r.get("flood", 0) + r.get("malformed", 0) > 0
    assert misses_within(s, 0.05), misses_said(s)


class Router:
    """A MAVLink router of the simplest kind, outside swarm-emu: every datagram to every vehicle but its
    sender, each ODOMETRY's arrival noted (wall clock, sysid, time_usec)."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.vehicles: dict[int, tuple] = {}
        self.arrivals: list[tuple[float, int, int]] = []
        self.stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop:
            try:
                data, _ = self.sock.recvfrom(65535)
            except OSError:
                continue
            now = time.time()
            sysid, msgid = data[5], data[7] | data[8] << 8 | data[9] << 16
            if msgid == mavlink2.MAVLINK_MSG_ID_ODOMETRY:
                self.arrivals.append((now, sysid, int.from_bytes(data[10:18], "little")))
            for v, addr in list(self.vehicles.items()):
                if v != sysid:
                    self.sock.sendto(data, addr)

    def learn(self, endpoints: dict) -> None:
        for v, a in endpoints["mavlink"]["vehicles"].items():
            host, port = a.rsplit(":", 1)
            self.vehicles[int(v)] = (host, int(port))

    def close(self):
        self.stop = True
        self.thread.join()
        self.sock.close()


@pytest.mark.realtime
@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_an_external_router_between_the_vehicles_and_nothing_leaves_before_its_sample_time(tmp_path, clock):
    router = Router()
    out = tmp_path / "up"
    try:
        proc = up(
            SCENARIOS / "seven.yaml",
            "--transport",
            "mavlink",
            "--via",
            f"127.0.0.1:{router.port}",
            "--clock",
            clock,
            "--duration-s",
            "8",
            "--out",
            out,
            "-q",
            "--no-plots",
            "--gcs",
            "none",
        )
        deadline = time.monotonic() + 60
        while not (out / "endpoints.json").exists():
            assert time.monotonic() < deadline and proc.poll() is None, proc.stderr.read() if proc.poll() else ""
            time.sleep(0.02)
        router.learn(json.loads((out / "endpoints.json").read_text()))
        assert proc.wait(timeout=120) == exit_of(out), proc.stderr.read()
    finally:
        router.close()
    s = summary(out)
    assert "unfinished" not in s and s["link_accounting"]["balanced"]
    assert len(router.arrivals) >= 7 * 8 * 50
    if clock == "lockstep":
        from swarm_emu.scenario import with_overrides

        sim = simulate(with_overrides(load_scenario(SCENARIOS / "seven.yaml"), duration_s=8.0))
        _, _, eta, _ = read_trajectory(out / "trajectory.csv")
        assert np.array_equal(eta, sim.eta)
    else:
        (start,) = [e["start_wall"] for e in events(out) if e.get("event") == "run_start"]
        early = [(t - start) - tus * 1e-6 for t, _, tus in router.arrivals]
        assert min(early) >= -0.002  # (the wall clocks of two processes: a millisecond or two of reading)
        assert misses_within(s, 0.05), misses_said(s)


def test_mav_cmd_inject_failure_from_a_ground_station_takes_effect_is_acknowledged_and_replays(tmp_path):
    port = free_udp_port()
    out = tmp_path / "up"
    gcs = GroundStation(port)
    try:
        proc = up(
            SCENARIOS / "seven.yaml",
            "--transport",
            "mavlink",
            "--gcs",
            f"udpout:127.0.0.1:{port}",
            "--gcs-control",
            "open",
            "--duration-s",
            "8",
            "--out",
            out,
            "-q",
            "--no-plots",
        )
        gcs.learn(wait_started(out))
        time.sleep(2.0)
        gcs.heartbeat_all()
        time.sleep(0.2)
        gcs.send(
            4,
            gcs.mav.command_long_encode(
                4,
                1,
                mavlink2.MAV_CMD_INJECT_FAILURE,
                0,
                mavlink2.FAILURE_UNIT_SYSTEM_MOTOR,
                mavlink2.FAILURE_TYPE_OFF,
                0,
                0,
                0,
                0,
                0,
            ),
        )
        deadline = time.monotonic() + 3
        while not [m for m in gcs.of(4, "COMMAND_ACK") if m.command == mavlink2.MAV_CMD_INJECT_FAILURE]:
            assert time.monotonic() < deadline, "no COMMAND_ACK"
            time.sleep(0.05)
        assert proc.wait(timeout=60) == exit_of(out), proc.stderr.read()
    finally:
        gcs.close()
    (ack,) = [m for m in gcs.of(4, "COMMAND_ACK") if m.command == mavlink2.MAV_CMD_INJECT_FAILURE]
    assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
    (ev,) = [e for e in events(out) if e.get("event") == "fault_injected"]
    assert ev["vehicle"] == 4 and ev["fault"] == "thruster" and ev["at_k"] == ev["k"] + 2 and ev["k"] > 50
    t, ids, _, eta_dot = read_trajectory(out / "trajectory.csv")
    col, k = list(ids).index(4), ev["at_k"]
    dv = np.abs(np.diff(eta_dot[:, col, :3], axis=0)).max(axis=1)
    assert dv[:k].max() > 1e-3 and dv[k:].max() == 0.0  # motors off: its velocity holds from that step
    replay = load_scenario(out / "scenario-replay.yaml")
    (f,) = replay.faults
    assert (f.__struct_config__.tag, f.vehicles, f.fraction, round(f.at_s * 50)) == ("thruster", [4], 0.0, k)
    again = simulate(replay)
    dv = np.abs(np.diff(again.eta_dot[:, 3, :3], axis=0)).max(axis=1)
    assert dv[k:].max() == 0.0 and dv[:k].max() > 1e-3


def _send_as_another_user(frames: list[tuple[bytes, tuple[str, int]]]) -> str:
    """Send datagrams from a forked child running as ``nobody`` (where this test may change uid), as a
    hostile local user would; returns who sent them."""
    if os.geteuid() != 0:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for data, addr in frames:
                s.sendto(data, addr)
        return f"uid {os.getuid()} (not root: the same user)"
    pid = os.fork()
    if pid == 0:  # the child: another user, no HEARTBEAT, no credentials, one datagram each
        try:
            os.setgid(65534)
            os.setuid(65534)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for data, addr in frames:
                    s.sendto(data, addr)
        finally:
            os._exit(0)
    os.waitpid(pid, 0)
    return "uid 65534"


def test_a_default_run_cannot_be_steered_by_a_stranger_and_says_so(tmp_path):
    port = free_udp_port()
    out = tmp_path / "up"
    gcs = GroundStation(port)
    mav = mavlink2.MAVLink(None, srcSystem=200, srcComponent=1)
    proc = None
    try:
        proc = up(
            SCENARIOS / "seven.yaml",
            "--transport",
            "mavlink",
            "--gcs",
            f"udpout:127.0.0.1:{port}",
            "--duration-s",
            "6",
            "--out",
            out,
            "-q",
            "--no-plots",
        )
        ep = wait_started(out)
        assert ep["access"]["mavlink_control"] == "read_only" and ep["mavlink"]["gcs_control"] == "read_only"
        host, base = ep["mavlink"]["host"], ep["mavlink"]["base_port"]
        time.sleep(1.0)
        _send_as_another_user(
            [
                (
                    mav.command_long_encode(
                        2,
                        1,
                        mavlink2.MAV_CMD_INJECT_FAILURE,
                        0,
                        mavlink2.FAILURE_UNIT_SYSTEM_MOTOR,
                        mavlink2.FAILURE_TYPE_OFF,
                        0,
                        0,
                        0,
                        0,
                        0,
                    ).pack(mav),
                    (host, base + 2),
                ),
                (
                    mav.param_set_encode(6, 1, b"LINK_RANGE_M", 0.01, mavlink2.MAV_PARAM_TYPE_REAL32).pack(mav),
                    (host, base + 6),
                ),
            ]
        )
        deadline = time.monotonic() + 3
        while not (gcs.of(2, "COMMAND_ACK") and gcs.of(6, "STATUSTEXT")):
            assert time.monotonic() < deadline, "the refusals were not answered"
            time.sleep(0.05)
        assert proc.wait(timeout=60) == 1  # (6 s: too short to converge)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
        gcs.close()
    (ack,) = gcs.of(2, "COMMAND_ACK")
    assert ack.command == mavlink2.MAV_CMD_INJECT_FAILURE and ack.result == mavlink2.MAV_RESULT_DENIED
    assert [m.param_value for m in gcs.of(6, "PARAM_VALUE") if m.param_id == "LINK_RANGE_M"] == [30.0]
    assert "--gcs-control open" in gcs.of(2, "STATUSTEXT")[0].text
    ev = events(out)
    assert not [e for e in ev if e.get("event") in ("fault_injected", "param_set")]
    assert sorted((e["vehicle"], e["what"]) for e in ev if e.get("event") == "gcs_control_refused") == [
        (2, f"COMMAND {mavlink2.MAV_CMD_INJECT_FAILURE}"),
        (6, "PARAM_SET LINK_RANGE_M"),
    ]
    s = summary(out)
    assert s["access"]["mavlink_control"] == "read_only"
    assert s["ground_station"]["control"] == "read_only" and s["ground_station"]["control_refused"] == 2
    assert s["replay"] is None  # nothing changed live
    t, ids, _, eta_dot = read_trajectory(out / "trajectory.csv")
    dv = np.abs(np.diff(eta_dot[:, list(ids).index(2), :3], axis=0)).max(axis=1)
    assert dv[-50:].max() > 1e-4  # its thrusters still work


def test_squatted_ports_cannot_stop_a_run_and_the_ground_stations_holder_is_named(tmp_path):
    from swarm_emu.up.mavlink_plan import AUTO_BASE_PORT, AUTO_BLOCK, AUTO_BLOCKS

    squats = []
    for k in range(AUTO_BLOCKS):  # every block's lock, as another user could hold them all
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind(("127.0.0.1", AUTO_BASE_PORT + AUTO_BLOCK * k))
            squats.append(s)
        except OSError:
            s.close()
    gcs_port = free_udp_port()
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # another user listening on the ground station's port
        try:
            os.close(r)
            if os.geteuid() == 0:
                os.setgid(65534)
                os.setuid(65534)
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", gcs_port))
            os.write(w, b"1")
            time.sleep(60)
        finally:
            os._exit(0)
    os.close(w)
    try:
        assert os.read(r, 1) == b"1"
        out = tmp_path / "up"
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "swarm_emu",
                "up",
                str(SCENARIOS / "seven.yaml"),
                "--transport",
                "mavlink",
                "--clock",
                "lockstep",
                "--duration-s",
                "2",
                "--out",
                str(out),
                "--no-plots",
                "--gcs",
                f"udpout:127.0.0.1:{gcs_port}",
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        held = {s.getsockname()[1] for s in squats}
        for s in squats:
            s.close()
    assert done.returncode == 1, done.stderr  # (2 s: too short to converge), not 3
    base = json.loads((out / "endpoints.json").read_text())["mavlink"]["base_port"]
    assert base not in held and len(held) > AUTO_BLOCKS // 2
    (ev,) = [e for e in events(out) if e.get("event") == "gcs_port"]
    holder = ev["holder"]
    assert holder is not None and holder["addr"] == f"127.0.0.1:{gcs_port}"
    assert summary(out)["ground_station"]["port_holder"] == holder
    if os.geteuid() == 0:
        assert holder["uid"] == 65534 and not holder["mine"] and holder["pid"] == pid
        assert "held by another user" in done.stderr


def test_the_mavlink_face_on_a_real_run_as_a_pymavlink_ground_station_sees_it(tmp_path):
    """The conformance rows (tests/unit/test_gcs_conformance.py) on a real `up`: one ground station, seven
    vehicles, each row asked of a real vehicle process."""
    port = free_udp_port()
    out = tmp_path / "up"
    gcs = GroundStation(port)
    proc = None
    try:
        proc = up(
            SCENARIOS / "seven.yaml",
            "--transport",
            "mavlink",
            "--gcs",
            f"udpout:127.0.0.1:{port}",
            "--duration-s",
            "10",
            "--out",
            out,
            "-q",
            "--no-plots",
        )
        gcs.learn(wait_started(out))
        time.sleep(1.0)
        gcs.heartbeat_all()
        deadline = time.monotonic() + 3
        while len({m.get_srcSystem() for m in gcs.msgs if m.get_type() == "HOME_POSITION"}) < 7:
            assert time.monotonic() < deadline, "home was not sent as the links came up"
            gcs.heartbeat_all()
            time.sleep(0.2)
        mav = gcs.mav
        gcs.send(
            4,
            mav.command_long_encode(
                4, 1, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0
            ),
        )
        gcs.send(
            4,
            mav.command_long_encode(
                4,
                100,
                mavlink2.MAV_CMD_REQUEST_MESSAGE,
                0,  # for a camera: unanswered
                mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                0,
                0,
                0,
                0,
                0,
                0,
            ),
        )
        gcs.send(4, mav.mission_count_encode(4, 1, 1, mavlink2.MAV_MISSION_TYPE_MISSION))
        gcs.send(4, mav.mission_clear_all_encode(4, 1, mavlink2.MAV_MISSION_TYPE_MISSION))
        gcs.send(
            4,
            mav.command_long_encode(
                4,
                1,
                mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                0,
                mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                100_000,
                0,
                0,
                0,
                0,
                0,
            ),
        )
        gcs.send(4, mav.command_long_encode(4, 1, mavlink2.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0))
        for _ in range(12):
            gcs.heartbeat_all()
            time.sleep(0.25)
        assert proc.wait(timeout=60) == 1  # (10 s: short of seven.yaml's 11.7 s to converge)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
        gcs.close()
    for sysid in range(1, 8):  # each vehicle's ground-station link: one consecutive sequence, nothing lost
        seqs = [m.get_seq() for m in gcs.msgs if m.get_srcSystem() == sysid]
        gaps = sum((b - a) % 256 - 1 for a, b in zip(seqs, seqs[1:]))
        assert len(seqs) > 150 and gaps == 0, (sysid, gaps)
        hb = gcs.of(sysid, "HEARTBEAT")[-1]
        assert mavutil.mode_string_v10(hb) == "GUIDED"
        for t in ("EXTENDED_SYS_STATE", "GPS_RAW_INT", "VFR_HUD", "SYS_STATUS", "GLOBAL_POSITION_INT"):
            assert gcs.of(sysid, t), (sysid, t)
    acks = {m.command: m.result for m in gcs.of(4, "COMMAND_ACK")}
    assert acks == {
        mavlink2.MAV_CMD_REQUEST_MESSAGE: mavlink2.MAV_RESULT_ACCEPTED,  # (the camera's: no ACK)
        mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL: mavlink2.MAV_RESULT_ACCEPTED,
        mavlink2.MAV_CMD_GET_HOME_POSITION: mavlink2.MAV_RESULT_ACCEPTED,
    }
    assert len(gcs.of(4, "AUTOPILOT_VERSION")) == 1
    missions = [(m.type, m.mission_type) for m in gcs.of(4, "MISSION_ACK")]
    assert missions == [(mavlink2.MAV_MISSION_UNSUPPORTED, 0), (mavlink2.MAV_MISSION_ACCEPTED, 0)]
    # GLOBAL_POSITION_INT at 10 Hz from vehicle 4 once asked, 4 Hz from the others
    fast = [m.time_boot_ms for m in gcs.of(4, "GLOBAL_POSITION_INT")][-20:]
    assert np.median(np.diff(fast)) == pytest.approx(100, abs=25)
    slow = [m.time_boot_ms for m in gcs.of(5, "GLOBAL_POSITION_INT")][-10:]
    assert np.median(np.diff(slow)) == pytest.approx(250, abs=30)

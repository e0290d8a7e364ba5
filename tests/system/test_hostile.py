"""Hostile input on a real run: only the run steers it, and one bad frame harms no more than itself.

Each test is a real `up` over the embedded Zenoh router on a fixed loopback port, and a real
zenoh-python client doing what an attacker or a careless tool would.
"""

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from swarm_emu.bench.hostile import pymavlink_odometry
from swarm_emu.up.orchestrator import free_port
from tests.conftest import SCENARIOS, exit_of, misses_said, misses_within

pytestmark = [pytest.mark.network, pytest.mark.slow]


def client(endpoint: str, user: str | None = None, password: str | None = None) -> zenoh.Session:
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    if user:
        c.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    return zenoh.open(c)


def external_credentials(folder: Path) -> tuple[str, str]:
    text = re.sub(r"^//.*$", "", (folder / "private" / "zenoh-external.json5").read_text(), flags=re.M)
    auth = json.loads(text)["transport"]["auth"]["usrpwd"]
    return auth["user"], auth["password"]


@pytest.fixture
def start_up(running_up):
    """`swarm-emu up seven.yaml` with a known --listen endpoint: (proc, out, endpoint), once it has started
    (ended with the test, whatever happens)."""

    def start(tmp_path, *extra, duration_s=6):
        port = free_port()
        out = tmp_path / "run"
        proc = running_up(
            SCENARIOS / "seven.yaml",
            out,
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--duration-s",
            str(duration_s),
            "-q",
            "--no-plots",
            *extra,
        )
        return proc, out, f"tcp/127.0.0.1:{port}"

    return start


def summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def test_only_the_run_steers_the_run(tmp_path, start_up):
    """Anonymous and wrong-password sessions are refused; the external (read-only) session's forged
    clock stop and forged frames are dropped at the router; the run completes every step and passes."""
    proc, out, ep = start_up(tmp_path)
    with pytest.raises(zenoh.ZError):
        client(ep)
    with pytest.raises(zenoh.ZError):
        client(ep, "vehicle-3", "not-its-password")
    user, password = external_credentials(out)
    assert oct((out / "private" / "zenoh-external.json5").stat().st_mode & 0o777) == "0o600"
    core = json.loads((out / "endpoints.json").read_text())["vehicles_router"]
    assert core != ep
    for who in ((), (user, password), ("vehicle-3", "not-its-password")):  # the vehicles' router: theirs only
        with pytest.raises(zenoh.ZError):
            client(core, *who)
    s = client(ep, user, password)
    seen = []
    s.declare_subscriber("swarm/seven/*/mavlink", lambda sample: seen.append(str(sample.key_expr)))
    time.sleep(1.0)
    for _ in range(20):
        s.put("swarm/seven/clock", json.dumps({"stop": True}).encode())
        s.put("swarm/seven/3/mavlink", b"\xfd\x10" + bytes(30))
        time.sleep(0.05)
    assert proc.wait(timeout=60) == exit_of(out), proc.communicate()  # (6 s is short of seven.yaml's expectations)
    s.close()
    sm = summary(out)
    assert "unfinished" not in sm  # the stop never reached a vehicle
    assert all(d["steps"] == 300 for d in sm["vehicles_detail"])
    assert sm["frames_rejected"].get("bad_frame", 0) == 0  # the forged frames never reached a vehicle
    assert len(seen) > 100  # yet the external session could watch the swarm
    books = sm["link_accounting"]
    assert books["balanced"] and len(books["pairs"]) == 42 and books["totals"]["admitted"] > 0
    assert sm["access"]["mode"] == "authenticated"


def test_an_experiment_lets_an_outsider_publish_where_the_scenario_says(tmp_path, start_up):
    proc, out, ep = start_up(tmp_path, "--allow-publish", "3/mavlink")
    user, password = external_credentials(out)
    s = client(ep, user, password)
    time.sleep(0.5)
    for _ in range(20):
        s.put("swarm/seven/3/mavlink", b"\xfd\x10" + bytes(30))  # allowed: it reaches the vehicles, counted
        s.put("swarm/seven/clock", json.dumps({"stop": True}).encode())  # still not allowed
        time.sleep(0.05)
    assert proc.wait(timeout=60) == exit_of(out), proc.communicate()
    s.close()
    sm = summary(out)
    assert "unfinished" not in sm and sm["frames_rejected"].get("bad_frame", 0) >= 6 * 10
    assert "3/mavlink" in (out / "scenario.yaml").read_text()  # the experiment reproduces from its folder


def test_an_insecure_run_says_so_and_a_forged_stop_is_never_a_pass(tmp_path, start_up):
    """The issue's first row: one forged stop ended a run early, reported PASSED, exit 0."""
    proc, out, ep = start_up(tmp_path, "--insecure", duration_s=20)
    s = client(ep)  # anonymous: the router is open
    time.sleep(1.0)
    s.put("swarm/seven/clock", json.dumps({"stop": True}).encode())
    code = proc.wait(timeout=60)
    s.close()
    sm = summary(out)
    assert code == 1 and not sm["passed"] and sm["access"]["mode"] == "insecure"
    assert any("stopped after" in u for u in sm["unfinished"])


def test_up_never_imports_from_where_the_user_stands(tmp_path):
    """A folder holding its own link/ and vehicle/ (a checkout of something else, a trap): the fork
    server and the vehicles import the installed packages, not these."""
    for pkg in ("link", "vehicle", "swarm_emu"):
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text("raise ImportError('imported from the working directory')\n")
    out = tmp_path / "out"
    command = Path(sys.executable).parent / "swarm-emu"  # the installed command, as a user runs it
    done = subprocess.run(
        [
            str(command),
            "up",
            str(SCENARIOS / "seven.yaml"),
            "--out",
            str(out),
            "--clock",
            "lockstep",
            "--duration-s",
            "2",
            "-q",
            "--no-plots",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == exit_of(out), done.stderr
    sm = summary(out)
    assert "unfinished" not in sm and all(d["steps"] == 100 for d in sm["vehicles_detail"])
    assert "working directory" not in (out / "vehicles" / "zygote.log").read_text()


def test_the_fork_servers_death_is_reported_as_such(tmp_path, start_up):
    import os
    import signal

    proc, out, _ = start_up(tmp_path, duration_s=20)
    ep = json.loads((out / "endpoints.json").read_text())
    os.kill(ep["fork_server_pid"], signal.SIGKILL)
    code = proc.wait(timeout=60)
    sm = summary(out)
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    died = [e for e in events if e["event"] == "fork_server_died"]
    assert code == 1 and not sm["passed"]
    assert len(died) == 1 and died[0]["vehicles"] == list(range(1, 8)) and "SIGKILL" in died[0]["what"]
    assert all("with the fork server" in d["what"] for d in sm["died"])


def test_one_future_stamped_frame_silences_nobody(tmp_path, start_up):
    """The issue's second row: one frame of sysid 3 stamped with the wall clock made every later frame
    of vehicle 3 'old' for the rest of the run."""
    proc, out, ep = start_up(tmp_path, "--allow-publish", "3/mavlink")
    user, password = external_credentials(out)
    with client(ep, user, password) as s:
        time.sleep(1.0)
        s.put("swarm/seven/3/mavlink", pymavlink_odometry(3, int(time.time() * 1e6)))
        time.sleep(0.5)
    assert proc.wait(timeout=60) == exit_of(out)
    sm = summary(out)
    assert sm["frames_rejected"].get("from_future") == 6  # judged by the six others, changing nothing
    books = sm["link_accounting"]
    assert books["balanced"]
    for i in (1, 2, 4, 5, 6, 7):
        assert books["pairs"][f"3->{i}"]["admitted"] == 300 and books["pairs"][f"3->{i}"]["not_heard"] == 0


@pytest.mark.realtime
def test_a_flood_costs_the_flooded_key_and_leaves_the_swarm_in_its_deadlines(tmp_path, start_up):
    import numpy as np

    proc, out, ep = start_up(tmp_path, "--allow-publish", "3/mavlink", duration_s=8)
    user, password = external_credentials(out)
    rng = np.random.default_rng(1)
    blobs = [rng.integers(0, 256, 64, dtype=np.uint8).tobytes() for _ in range(64)]
    sent = 0
    with client(ep, user, password) as s:
        time.sleep(1.0)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 4.0:  # ~20 kHz, in 10 ms bursts
            for b in blobs * 3:
                s.put("swarm/seven/3/mavlink", b)
            sent += 3 * len(blobs)
            time.sleep(0.01)
    assert proc.wait(timeout=60) == exit_of(out)
    sm = summary(out)
    assert "unfinished" not in sm and sm["frames_rejected"]["flood"] > 7 * sent // 2
    # the flood is taken off the step's path: a swarm that paid for it on its steps would miss most of them
    # (bench hostile has the figures: 0.3% on a quiet machine; CI has seen 9.5% with its CPU stolen)
    assert misses_within(sm, 0.2), misses_said(sm)
    assert all(d["maxrss_mb"] < 200 for d in sm["vehicles_detail"])  # ~100 MB each unflooded
    books = sm["link_accounting"]
    assert books["balanced"]
    others = [row for k, row in books["pairs"].items() if not k.startswith("3->")]
    assert all(row["not_heard"] == 0 for row in others)  # only the flooded key paid for the flood


def test_signing_over_zenoh_refuses_what_an_outsider_puts_on_a_vehicles_key(tmp_path, start_up):
    """The same signing over Zenoh as over UDP: an outsider allowed on 3/mavlink (an experiment) puts
    unsigned, forged (another key) and replayed frames; every one is refused by reason, and vehicle 3's
    own signed frames are all taken."""
    import numpy as np

    from swarm_emu.cli import main
    from vehicle.codec import Encoder
    from vehicle.signing import Signer

    key = tmp_path / "swarm.key"
    assert main(["keygen", str(key)]) == 0
    proc, out, ep = start_up(tmp_path, "--allow-publish", "3/mavlink", "--signing-key", str(key), duration_s=6)
    user, password = external_credentials(out)
    forger = Signer(bytes(32), link_id=3)
    enc = Encoder(3)
    eta = np.array([60.0, 60.0, 0.0, 0.0, 0.0, 0.0])
    start = next(
        json.loads(x)["start_wall"] for x in (out / "events.jsonl").read_text().splitlines() if '"run_start"' in x
    )
    with client(ep, user, password) as s:
        time.sleep(1.0)
        got = []
        # vehicle 3's own frames (REMOTE: not this session's puts, which it would hear too)
        s.declare_subscriber(
            "swarm/seven/3/mavlink",
            lambda sample: got.append(sample.payload.to_bytes()),
            allowed_origin=zenoh.Locality.REMOTE,
        )
        for _ in range(40):  # (a round in 5 steps: well inside vehicle 3's key's budget, so none is a flood)
            f = enc.odometry(time.time() - start + 0.05, eta, np.zeros(6))
            s.put("swarm/seven/3/mavlink", f)  # unsigned
            s.put("swarm/seven/3/mavlink", forger.sign(f))  # signed with the wrong key
            if got:
                s.put("swarm/seven/3/mavlink", got[0])  # one of vehicle 3's own, again
            time.sleep(0.1)
    assert proc.wait(timeout=60) == exit_of(out)  # (6 s: too short to converge)
    sm = summary(out)
    r = sm["frames_rejected"]
    assert r.get("unsigned", 0) >= 6 * 35 and r.get("bad_signature", 0) >= 6 * 35 and r.get("replayed", 0) >= 6 * 25
    assert "unfinished" not in sm and not sm["died"] and sm["link_accounting"]["balanced"]
    for i in (1, 2, 4, 5, 6, 7):
        assert sm["link_accounting"]["pairs"][f"3->{i}"]["not_heard"] == 0

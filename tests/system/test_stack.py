"""A comms stack under test in the loop (link.external): swarm-emu's own channel with a known link is
measured from outside and fitted back to that link, and `sim` of the fit forms as the run did; a stack
that duplicates, reorders and corrupts has every fate counted and crashes nothing; a silent stack is a
reported blackout, never a hang; a real kernel path (network namespaces, a veth with tbf) measurably
delays more at a lower rate."""

import json
import math
import shutil
import socket
import subprocess
import sys
import textwrap
import time

import pytest
import yaml

from swarm_emu.cli import main
from tests.conftest import SCENARIOS, exit_of

pytestmark = [pytest.mark.slow, pytest.mark.network]

LOADED_MAX_MS = 47.0  # the channel's 40 ms median delay as measured on a loaded machine, at most


def free_udp_ports(n: int) -> list[int]:
    """n consecutive free UDP ports (a vehicle port block), found by binding them."""
    for base in range(20000, 60000, 97):
        socks = []
        try:
            for p in range(base, base + n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", p))
            return list(range(base, base + n))
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free ports")


def external(write_yaml, duration_s=20.0, **link):
    ports = free_udp_ports(10)
    data = yaml.safe_load((SCENARIOS / "stack" / "seven-external.yaml").read_text())
    data.update(duration_s=duration_s, expect={})
    data["mavlink"] = {"base_port": ports[0], "gcs": "none"}
    data["link"] = {
        "range_m": 30,
        "external": {"send_to": f"127.0.0.1:{ports[8]}", "truth_to": f"127.0.0.1:{ports[9]}"},
        **link,
    }
    return write_yaml(data), ports


@pytest.mark.realtime
def test_the_channel_in_the_loop_is_measured_and_fitted_back_to_its_link(tmp_path, write_yaml):
    path, _ = external(write_yaml)
    model = SCENARIOS / "stack" / "channel-model.yaml"  # 30 m, 40 ms + N(0, 5 ms), Gilbert p 0.03 r 0.3
    ch = subprocess.Popen(
        [sys.executable, "-m", "swarm_emu", "channel", str(path), "--model", str(model)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        time.sleep(1.5)
        out = tmp_path / "up"
        assert main(["up", str(path), "--out", str(out), "-q", "--no-plots"]) == 0
    finally:
        ch.terminate()
        counts = json.loads(ch.communicate(timeout=10)[0])["counts"]
    s = json.loads((out / "summary.json").read_text())
    assert s["converged"] and not s["died"]
    st = s["stack"]
    assert st["sent"] == 7 * 6 * 1000 and st["duplicated"] == 0 and st["corrupted"] == 0
    assert abs(st["delivered"] - counts["delivered"]) <= 0.01 * counts["delivered"]  # both sides' books agree
    # the model's 40 ms, within four standard errors of a median of N(0, 5 ms) over what was delivered
    # (about 0.05 ms: once seen 39.975) below; above, the hops' fraction of a millisecond and what a loaded
    # machine adds to a Python stack's forwarding, which only ever adds: 41.5-42.0 ms here on a quiet
    # machine, 41.4 and 44.1 ms in CI runs.  A frame stamped when a step takes it instead of when it
    # arrives, or held a period, would measure 50 ms and more
    se_ms = math.sqrt(math.pi / 2) * 5.0 / math.sqrt(st["delivered"])
    assert 40.0 - 4 * se_ms <= st["delay_p50_ms"] <= LOADED_MAX_MS
    near = [p for p in st["pairs"].values() if p["beyond_range"] == 0 and p["delay_p50_ms"] is not None]
    assert all(38.5 <= p["delay_p50_ms"] <= LOADED_MAX_MS + 2.0 for p in near)
    fit = subprocess.run(
        [sys.executable, "-m", "swarm_emu", "fit-link", str(out)], capture_output=True, text=True, timeout=120
    )
    assert fit.returncode == 0, fit.stderr
    link = yaml.safe_load(fit.stdout.split("\n{")[0])["link"]
    assert abs(link["range_m"] - 30.0) <= 1.0
    d = link["delay"]
    # base: the median of the same delays, so the bounds of their p50 above (CI once fitted 41.427 ms); the
    # spread within 0.5 ms below the model's 5 ms and, load only adding to it, 2.5 ms above (CI: 5.637)
    assert 40.0 - 4 * se_ms <= d["base_ms"] <= LOADED_MAX_MS and -0.5 <= d["jitter_ms"] - 5.0 <= 2.5, d
    assert d["distribution"] == "normal"
    assert "acoustic" not in d  # no distance term where there is none
    loss = link["loss"]
    assert loss["model"] == "gilbert-elliott"
    assert abs(loss["p"] - 0.03) <= 0.3 * 0.03 and abs(loss["r"] - 0.3) <= 0.3 * 0.3
    assert main(["sim", str(out / "fitted-link.yaml"), "--out", str(tmp_path / "sim"), "-q", "--no-plots"]) == 0
    again = json.loads((tmp_path / "sim" / "summary.json").read_text())
    assert abs(again["convergence_time_s"] - s["convergence_time_s"]) <= 0.2 * s["convergence_time_s"]
    assert (out / "stack_frames.npz").exists()


BAD_STACK = textwrap.dedent("""
    import random, socket, sys, time
    listen, base, n, t_end = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), time.time() + float(sys.argv[4])
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", listen))
    s.settimeout(0.1)
    rng = random.Random(1)
    held = {}
    while time.time() < t_end:
        try:
            data = s.recv(65535)
        except socket.timeout:
            continue
        src = data[5] if len(data) > 5 else 0
        out = [data]
        if rng.random() < 0.2:
            out.append(data)                      # a duplicate
        if rng.random() < 0.05 and len(data) > 20:
            b = bytearray(data)
            b[14] ^= 0xFF                         # corrupted in its payload
            out = [bytes(b)]
        if src not in held and rng.random() < 0.1:
            held[src] = out                       # held back: its sender's next frame overtakes it
            continue
        out = out + held.pop(src, [])
        for d in out:
            for v in range(1, n + 1):
                if v != src:
                    s.sendto(d, ("127.0.0.1", base + v))
""")


def test_a_stack_that_duplicates_reorders_and_corrupts_has_every_fate_counted(tmp_path, write_yaml):
    path, ports = external(write_yaml, duration_s=8.0)
    stack = subprocess.Popen([sys.executable, "-c", BAD_STACK, str(ports[8]), str(ports[0]), "7", "14"])
    try:
        time.sleep(0.5)
        out = tmp_path / "up"
        assert main(["up", str(path), "--out", str(out), "-q", "--no-plots"]) == exit_of(out)
    finally:
        stack.kill()
        stack.wait()
    s = json.loads((out / "summary.json").read_text())
    assert not s["died"] and not s.get("unfinished")
    st = s["stack"]
    assert st["duplicated"] > 500 and st["reordered"] > 100 and st["corrupted"] > 100
    assert st["lost"] < 0.1 * st["sent"]  # (the corrupted ones are lost, and counted apart)
    rejected = s["frames_rejected"]
    assert rejected.get("bad_crc", 0) + rejected.get("bad_frame", 0) > 0 and rejected.get("duplicate_or_old", 0) > 0


def test_a_silent_stack_is_a_reported_blackout_and_never_a_hang(tmp_path, write_yaml):
    path, _ = external(write_yaml, duration_s=4.0)  # nothing listens at send_to
    out = tmp_path / "up"
    t0 = time.monotonic()
    code = main(["up", str(path), "--out", str(out), "-q", "--no-plots"])
    assert time.monotonic() - t0 < 60 and code == exit_of(out)
    s = json.loads((out / "summary.json").read_text())
    st = s["stack"]
    assert st["sent"] == 7 * 6 * 200 and st["delivered"] == 0 and st["lost"] == st["sent"]
    assert s["link"]["delivery_ratio"] == 0.0  # the link figures' books say it too


NS, VETH, PEER = "swarmemu-t", "seveth0", "seveth1"


def _ip(*args, check=True):
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


@pytest.fixture
def kernel_path():
    """A network namespace behind a veth pair (10.77.0.1 here, 10.77.0.2 there), made and removed here."""
    if shutil.which("ip") is None or shutil.which("tc") is None:
        pytest.skip("no ip or tc command: the namespace test needs iproute2")
    _ip("link", "del", VETH, check=False)  # (what an interrupted earlier run may have left)
    _ip("netns", "del", NS, check=False)
    if _ip("netns", "add", NS, check=False).returncode != 0:
        pytest.skip("cannot make a network namespace here (needs root or CAP_NET_ADMIN)")
    try:
        try:
            _ip("link", "add", VETH, "type", "veth", "peer", "name", PEER)
            _ip("link", "set", PEER, "netns", NS)
            _ip("addr", "add", "10.77.0.1/24", "dev", VETH)
            _ip("link", "set", VETH, "up")
            _ip("netns", "exec", NS, "ip", "addr", "add", "10.77.0.2/24", "dev", PEER)
            _ip("netns", "exec", NS, "ip", "link", "set", PEER, "up")
            _ip("netns", "exec", NS, "ip", "link", "set", "lo", "up")
            if (
                subprocess.run(
                    [
                        "tc",
                        "qdisc",
                        "replace",
                        "dev",
                        VETH,
                        "root",
                        "tbf",
                        "rate",
                        "1mbit",
                        "burst",
                        "1600",
                        "latency",
                        "100ms",
                    ],
                    capture_output=True,
                ).returncode
                != 0
            ):
                pytest.skip("tc cannot put a tbf qdisc on a veth here")
        except subprocess.CalledProcessError as e:
            pytest.skip(f"cannot make the veth pair here: {' '.join(e.cmd)}: {e.stderr.strip()}")
        yield
    finally:
        _ip("link", "del", VETH, check=False)
        _ip("netns", "del", NS, check=False)


RELAY = textwrap.dedent("""
    import select, socket, sys, time
    listen, base, n, t_end = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), time.time() + float(sys.argv[4])
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); a.bind(("127.0.0.1", listen))
    back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); back.bind(("10.77.0.1", 47001))
    while time.time() < t_end:
        r, _, _ = select.select([a, back], [], [], 0.1)
        for s in r:
            data = s.recv(65535)
            if s is a:    # to the far side of the veth, through its tbf
                back.sendto(data, ("10.77.0.2", 47000))
            else:         # come back: to every vehicle but its sender
                for v in range(1, n + 1):
                    if v != data[5]:
                        a.sendto(data, ("127.0.0.1", base + v))
""")
REFLECT = textwrap.dedent("""
    import socket, sys, time
    t_end = time.time() + float(sys.argv[1])
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("10.77.0.2", 47000)); s.settimeout(0.1)
    while time.time() < t_end:
        try:
            s.sendto(s.recv(65535), ("10.77.0.1", 47001))
        except socket.timeout:
            pass
""")


@pytest.mark.realtime
def test_a_kernel_path_with_a_lower_tbf_rate_measurably_delays_more(tmp_path, write_yaml, kernel_path):
    p50 = {}
    for rate in ("10mbit", "300kbit"):
        subprocess.run(
            ["tc", "qdisc", "replace", "dev", VETH, "root", "tbf", "rate", rate, "burst", "1600", "latency", "300ms"],
            check=True,
            capture_output=True,
        )
        path, ports = external(write_yaml, duration_s=6.0)
        procs = [
            subprocess.Popen(["ip", "netns", "exec", NS, sys.executable, "-c", REFLECT, "14"]),
            subprocess.Popen([sys.executable, "-c", RELAY, str(ports[8]), str(ports[0]), "7", "14"]),
        ]
        try:
            time.sleep(1.0)
            out = tmp_path / rate
            assert main(["up", str(path), "--out", str(out), "-q", "--no-plots"]) == exit_of(out)
        finally:
            for p in procs:
                p.kill()
                p.wait()
        st = json.loads((out / "summary.json").read_text())["stack"]
        assert st["delivered"] > 0.5 * st["sent"] or rate == "300kbit"
        p50[rate] = st["delay_p50_ms"]
    assert p50["300kbit"] > p50["10mbit"] + 5.0, p50  # the kernel's queue is what the swarm lives with


def test_ctrl_c_with_a_stack_in_the_loop_still_writes_the_folder_and_the_measurement(tmp_path, write_yaml, running_up):
    import signal

    path, _ = external(write_yaml, duration_s=60.0)  # (no stack: everything lost, nothing hangs)
    out = tmp_path / "up"
    proc = running_up(path, out, "-q", "--no-plots")
    time.sleep(2.0)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=60) == 130, proc.stderr.read()
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] and s["stack"]["sent"] > 0 and s["stack"]["delivered"] == 0
    assert (out / "stack_frames.npz").exists()


@pytest.mark.realtime
def test_the_zenoh_form_carries_the_frames_through_a_stack_on_tx_and_rx_keys(tmp_path, write_yaml):
    data = yaml.safe_load((SCENARIOS / "stack" / "seven-external-zenoh.yaml").read_text())
    data.update(duration_s=12.0, expect={})
    path = write_yaml(data)
    out = tmp_path / "up"
    model = SCENARIOS / "stack" / "channel-model.yaml"
    ch = subprocess.Popen(
        [sys.executable, "-m", "swarm_emu", "channel", str(path), "--model", str(model), "--run", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert main(["up", str(path), "--out", str(out), "-q", "--no-plots"]) == exit_of(out)
    finally:
        ch.terminate()
        got, err = ch.communicate(timeout=20)
    counts = json.loads(got)["counts"]
    s = json.loads((out / "summary.json").read_text())
    st = s["stack"]
    assert counts["delivered"] > 10000 and st["delivered"] > 0.9 * counts["delivered"], (counts, err)
    # the model's 40 ms, through the router twice; a loaded machine adds to it (CI once 65 ms: the channel, one
    # Python process for 2,100 frames a second, starved), but a stack that held frames a whole delay more fails
    assert 40.0 <= st["delay_p50_ms"] <= 80.0
    assert st["corrupted"] == 0 and not s["died"]
    bad = subprocess.run(
        [sys.executable, "-m", "swarm_emu", "channel", str(path), "--model", str(model)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and "--run RUN" in bad.stderr

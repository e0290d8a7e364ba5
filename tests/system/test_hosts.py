"""One swarm across several hosts (`swarm-emu up --scheduler`): network namespaces stand in for the hosts,
each with a `dask worker` against a scheduler in this namespace, joined by veth on a bridge (where this
machine lets us make them; on loopback otherwise, and the test says why)."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest
import yaml

from swarm_emu.bench import netns
from swarm_emu.bench.hosts import Cluster, dask_cluster
from swarm_emu.results.runfolder import read_trajectory
from tests.conftest import SCENARIOS, end_group, misses_said, misses_within

pytestmark = pytest.mark.network

CLI = [sys.executable, "-m", "swarm_emu"]


@contextlib.contextmanager
def cluster(tmp: Path, n: int) -> Iterator[Cluster]:
    """A scheduler here and ``n`` workers, each in a namespace of its own (named h1..hn) whose link is shaped
    by a 100 Mbit/s token bucket where the kernel has one, and one namespace more with no worker (a foreign
    host); all ended after."""
    ok, why = netns.available()
    if not ok:
        print(f"the hosts run on loopback: {why}")
    with netns.hosts(n + 1, rate_mbit=100) if ok else contextlib.nullcontext() as net:
        if net:
            print(net.shaped)
        with dask_cluster(tmp, n, net) as c:
            yield c


def _up(scenario, out: Path, *flags, timeout: float = 300) -> tuple[int, dict, str]:
    """`swarm-emu up` to its end: (exit status, summary, stderr)."""
    r = subprocess.run(
        [*CLI, "up", str(scenario), "--out", str(out), "--no-plots", "--gcs", "none", "-q", *map(str, flags)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    s = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    return r.returncode, s, r.stderr


@pytest.mark.realtime
def test_lockstep_over_three_hosts_equals_sim_and_realtime_over_two_converges_with_clocks_measured(
    tmp_path, write_yaml
):
    seven = SCENARIOS / "seven.yaml"
    placed = write_yaml({**yaml.safe_load(seven.read_text()), "placement": {"h3": [1]}})  # the rest dealt in turn
    with cluster(tmp_path, 3) as c:
        code, s, err = _up(placed, tmp_path / "lockstep", "--clock", "lockstep", "--scheduler", c.address)
        assert code == 0, err[-3000:]
        assert sorted(s["hosts"]) == ["h1", "h2", "h3"]
        assert [s["hosts"][h]["vehicles"] for h in ("h1", "h2", "h3")] == [[2, 3, 4], [5, 6, 7], [1]]
        assert all(not h["lost"] and h["files"] > 0 for h in s["hosts"].values())
        ep = json.loads((tmp_path / "lockstep" / "endpoints.json").read_text())
        assert [h["vehicles"] for h in ep["hosts"]] == [[2, 3, 4], [5, 6, 7], [1]]
        if c.net:  # the core router where the namespaces reach it, and each worker behind its own address
            assert ep["vehicles_router"].startswith(f"tls/{c.net.ip}:") and ep["vehicles_router_ca"]
            assert [h["worker"].split("//")[1].rsplit(":", 1)[0] for h in ep["hosts"]] == [
                h.ip for h in c.net.hosts[:3]
            ]
        sim = subprocess.run(
            [*CLI, "sim", str(seven), "--out", str(tmp_path / "sim"), "--no-plots", "-q"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert sim.returncode == 0, sim.stderr
        assert (tmp_path / "lockstep" / "trajectory.csv").read_bytes() == (
            tmp_path / "sim" / "trajectory.csv"
        ).read_bytes()
        assert s["link_accounting"]["balanced"]
        for v in range(1, 8):  # every vehicle's records came home
            assert (tmp_path / "lockstep" / f"vehicle-{v}.tlog").stat().st_size > 0
            assert (tmp_path / "lockstep" / "vehicles" / f"{v}.stats.json").exists()

        # real time over two of them (four a host), and meanwhile, from a foreign namespace, sessions
        # without the run's credentials at its core router
        out = tmp_path / "rt"
        proc = _start(out, "--duration-s", "20", "--scheduler", c.address, "--per-host", 4)
        try:
            ep = json.loads((out / "endpoints.json").read_text())
            core, ca = ep["vehicles_router"], ep["vehicles_router_ca"]
            plain = "tcp/" + core.split("/", 1)[1]
            # plain TCP to a TLS port; TLS without the run's authority; and under TLS that checks, no
            # credentials, or a host's or a vehicle's user with a wrong password
            for endpoint, user, with_ca in (
                (plain, "", False),
                (core, "", False),
                (core, "", True),
                (core, "host-h1", True),
                (core, "vehicle-1", True),
            ):
                argv = [sys.executable, "-c", PROBE, endpoint, user, ca if with_ca else ""]
                r = subprocess.run(c.net.argv(3, argv) if c.net else argv, capture_output=True, text=True, timeout=60)
                assert r.returncode == 0 and "refused" in r.stdout, (endpoint, user, with_ca, r.stdout, r.stderr)
            _, err = proc.communicate(timeout=120)
        finally:
            end_group(proc)
        assert proc.returncode == 0, err[-3000:]
        s = json.loads((out / "summary.json").read_text())
        assert s["converged"] and not s["died"]
        assert sorted(s["hosts"]) == ["h1", "h2"]  # four a host: two are enough
        for h in s["hosts"].values():  # one kernel's clock: what is measured is the hop, and it is small
            assert h["clock_samples"] >= 6 and abs(h["clock_offset_ms"]) < 5 and 0 < h["clock_uncertainty_ms"] < 5
        # (misses: a bound for a loaded 2-core machine running 3 workers and a scheduler beside the swarm;
        # a clean-clone CI in a noisy hour saw 5.6%; bench hosts has the figures)
        assert misses_within(s, 0.15) and s["state_age_p99_ms"] < 100, (misses_said(s), s["state_age_p99_ms"])


PROBE = """import sys, zenoh
from link.transport import TransportError
from link.zenoh_transport import zenoh_config
extra = {"transport/link/tls/root_ca_certificate_base64": sys.argv[3]} if sys.argv[3] else {}
try:
    zenoh.open(zenoh_config("client", connect=[sys.argv[1]], user=sys.argv[2] or None,
                            password="wrong" if sys.argv[2] else None, extra=extra))
except zenoh.ZError as e:
    print("refused:", e)
    sys.exit(0)
sys.exit(1)
"""


def _start(out: Path, *flags, quiet: bool = True) -> subprocess.Popen:
    """`swarm-emu up seven.yaml` in a session of its own, returned once its swarm has started."""
    proc = subprocess.Popen(
        [
            *CLI,
            "up",
            str(SCENARIOS / "seven.yaml"),
            "--out",
            str(out),
            "--no-plots",
            "--gcs",
            "none",
            *(["-q"] if quiet else []),
            *map(str, flags),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    events = out / "events.jsonl"
    deadline = time.monotonic() + 90
    while not (events.exists() and '"run_start"' in events.read_text()):
        if proc.poll() is not None or time.monotonic() > deadline:
            end_group(proc)
            raise AssertionError(f"the run never started: {proc.communicate()}")
        time.sleep(0.2)
    return proc


def test_a_host_killed_mid_run_is_reported_by_name_the_rest_go_on_and_ctrl_c_stops_every_host(tmp_path):
    with cluster(tmp_path, 3) as c:
        out = tmp_path / "run"
        events = out / "events.jsonl"
        proc = _start(out, "--duration-s", "20", "--scheduler", c.address, quiet=False)
        try:
            time.sleep(6)
            os.killpg(c.workers[1].pid, signal.SIGKILL)  # host h2, vehicles 4, 5 and 6, gone mid-run
            _, err = proc.communicate(timeout=120)
        finally:
            end_group(proc)
        assert proc.returncode == 1 and (out / "summary.json").exists(), err[-3000:]  # vehicles died: not passed
        s = json.loads((out / "summary.json").read_text())
        assert s["hosts"]["h2"]["lost"] and not s["hosts"]["h1"]["lost"] and not s["hosts"]["h3"]["lost"]
        assert [d["id"] for d in s["died"]] == [4, 5, 6] and all("with host h2" in d["what"] for d in s["died"])
        (ev,) = [json.loads(line) for line in events.read_text().splitlines() if '"host_lost"' in line]
        assert ev["host"] == "h2" and ev["vehicles"] == [4, 5, 6]
        assert "host h2 (tcp://" in err and "took vehicles [4, 5, 6]" in err
        survivors = {d["id"]: d for d in s["vehicles_detail"] if d.get("steps") is not None}
        assert all(survivors[v]["steps"] == 20 * 50 for v in (1, 2, 3, 7)), survivors  # they went on to the end
        for v in (4, 5, 6):  # what the lost host had recorded until then came home as it grew
            rows = (out / "vehicles" / f"{v}.csv").read_text().splitlines()
            assert len(rows) > 3 * 50, (v, len(rows))
            assert (out / f"vehicle-{v}.tlog").stat().st_size > 0
        t, ids, eta, _ = read_trajectory(out / "trajectory.csv", ids=[1, 2, 3, 7])
        assert t[-1] == pytest.approx(20.0 - 0.02, abs=0.03)
        assert np.isfinite(eta).all()

        # Ctrl-C over the two hosts left: every host's vehicles stopped, their records home, the folder written
        out = tmp_path / "interrupted"
        proc = _start(out, "--duration-s", "30", "--scheduler", c.address, "--per-host", 4)
        try:
            time.sleep(4)
            proc.send_signal(signal.SIGINT)
            _, err = proc.communicate(timeout=120)
        finally:
            end_group(proc)
        assert proc.returncode == 130, err[-3000:]
        s = json.loads((out / "summary.json").read_text())
        assert s["interrupted"] and sorted(s["hosts"]) == ["h1", "h3"] and not s["died"]
        assert all(d["exit"] == 0 and 0 < d["steps"] < 30 * 50 for d in s["vehicles_detail"]), s["vehicles_detail"]
        assert all((out / "vehicles" / f"{v}.stats.json").exists() for v in range(1, 8))


def test_a_scheduler_that_is_not_there_or_has_no_worker_is_one_line_and_exit_3(tmp_path):
    code, _, err = _up(SCENARIOS / "seven.yaml", tmp_path / "none", "--scheduler", "tcp://127.0.0.1:1", timeout=120)
    assert code == 3 and "Traceback" not in err, err[-2000:]
    assert "--scheduler tcp://127.0.0.1:1: cannot reach it" in err and "dask worker ADDRESS" in err
    with dask_cluster(tmp_path, 0, None) as c:
        code, _, err = _up(SCENARIOS / "seven.yaml", tmp_path / "empty", "--scheduler", c.address, timeout=120)
    assert code == 3 and "the Dask cluster has no worker: start one on each host with `dask worker" in err, err[-2000:]


def test_an_orchestrator_killed_outright_leaves_its_hosts_free_for_the_next_run(tmp_path):
    """kill -9 of `up`: nobody says stop, so each host, asked nothing for 10 s, ends its vehicles itself."""
    with cluster(tmp_path, 1) as c:
        proc = _start(tmp_path / "killed", "--clock", "lockstep", "--duration-s", "300", "--scheduler", c.address)
        time.sleep(2)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        end_group(proc)
        t0 = time.monotonic()
        code, s, err = _up(
            SCENARIOS / "seven.yaml",
            tmp_path / "next",
            "--clock",
            "lockstep",
            "--duration-s",
            "5",
            "--scheduler",
            c.address,
            timeout=180,
        )
        assert code == 1 and s, err[-3000:]  # (5 s is too short to converge: the run itself is whole)
        assert all(d["steps"] == 5 * 50 for d in s["vehicles_detail"]) and not s["died"]
        assert time.monotonic() - t0 < 60  # the host let the killed run's vehicles go after about 10 s

"""`swarm-emu sweep` as users run it: real Dask clusters (the embedded one, and a scheduler with two
worker processes started here), real points, Ctrl-C and --resume, a worker killed mid-campaign, and
every shipped campaign on its reduced grid.  Everything on loopback; every process started is ended."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from swarm_emu.bench import netns
from swarm_emu.campaign.table import VOLATILE, read_table
from swarm_emu.up.orchestrator import free_port

ROOT = Path(__file__).resolve().parents[2]
SEVEN = (ROOT / "scenarios" / "seven.yaml").as_posix()
PARTITION = (ROOT / "scenarios" / "faults" / "partition-heals.yaml").as_posix()
CLI = [sys.executable, "-m", "swarm_emu"]
DASK = str(Path(sys.executable).parent / "dask")

pytestmark = [pytest.mark.slow]


def _write(tmp_path: Path, text: str, name: str = "c.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text.replace("SEVEN", SEVEN).replace("PARTITION", PARTITION), encoding="utf-8")
    return p


def _sweep(*args, timeout: float = 600, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*CLI, "sweep", *map(str, args)], capture_output=True, text=True, timeout=timeout, cwd=kw.pop("cwd", ROOT), **kw
    )


def _stable(folder: Path) -> dict[str, list]:
    """The table without the columns that differ between two runs (wall time, worker)."""
    cols, _ = read_table(folder / "results.parquet")
    return {k: v for k, v in cols.items() if k not in VOLATILE}


def _journal(folder: Path) -> list[dict]:
    p = folder / "points.jsonl"
    return [json.loads(line) for line in p.read_text().splitlines()] if p.is_file() else []


LOSSY = """
name: lossy
scenario: PARTITION
set: {duration_s: 25, link.loss.model: bernoulli}
axes:
  link.loss.p: [0.0, 0.1, 0.2]
seeds: 2
expect:
  - {name: recovers, metric: faults.split.recovery_s, stat: max, at_most: 20, per: cell}
"""


def test_the_same_campaign_gives_the_same_table_on_one_worker_and_on_two(tmp_path):
    c = _write(tmp_path, LOSSY)
    one = _sweep(c, "--out", tmp_path / "one", "--workers", 1, "--no-plots")
    two = _sweep(c, "--out", tmp_path / "two", "--workers", 2, "--no-plots")
    assert one.returncode == 0, one.stdout + one.stderr[-3000:]
    assert two.returncode == 0, two.stderr[-3000:]
    a, b = _stable(tmp_path / "one"), _stable(tmp_path / "two")
    assert a == b
    assert a["point"] == list(range(6)) and a["status"] == ["ok"] * 6
    assert a["link.loss.p"] == [0.0, 0.0, 0.1, 0.1, 0.2, 0.2] and a["seed"] == [7, 8] * 3
    assert all(r is not None and 0 < r < 20 for r in a["faults.split.recovery_s"])
    assert len(set(_stable(tmp_path / "one")["scenario_hash"])) == 6
    workers = set(read_table(tmp_path / "two" / "results.parquet")[0]["worker"])
    assert len(workers) == 2, "two workers shared the points"
    summary = json.loads((tmp_path / "one" / "summary.json").read_text())
    assert summary["passed"] and summary["rows"] == 6 and summary["expectations"][0]["passed"]
    for key in a["scenario_hash"]:  # each point's folder: its scenario (rerunnable) and its summary
        run = tmp_path / "one" / "runs" / key
        assert (run / "scenario.yaml").is_file() and json.loads((run / "summary.json").read_text())["scenario"]


def test_lockstep_points_give_the_same_table_on_one_worker_and_on_two(tmp_path):
    c = _write(
        tmp_path,
        "name: ls\nscenario: SEVEN\nmode: lockstep\nset: {duration_s: 3, transport: mavlink}\n"
        "axes:\n  control.a: [1.0, 1.5]\n",
    )
    one = _sweep(c, "--out", tmp_path / "one", "--workers", 1, "--no-plots")
    two = _sweep(c, "--out", tmp_path / "two", "--workers", 2, "--no-plots")
    # 3 s: no point converges, and the campaign (no expectations of its own) still passes: it ran them all
    assert one.returncode == 0 and two.returncode == 0, one.stderr[-3000:] + two.stderr[-3000:]
    a, b = _stable(tmp_path / "one"), _stable(tmp_path / "two")
    assert a == b and a["status"] == ["ok", "ok"] and a["passed"] == [False, False]
    assert a["final_formation_error_m"][0] != a["final_formation_error_m"][1], "the axis changed the run"
    assert json.loads((tmp_path / "one" / "summary.json").read_text())["errors"] == 0


def test_ctrl_c_writes_what_is_done_and_resume_runs_only_the_rest(tmp_path):
    c = _write(tmp_path, LOSSY.replace("seeds: 2", "seeds: 4"))
    out = tmp_path / "camp"
    p = subprocess.Popen(
        [*CLI, "sweep", str(c), "--out", str(out), "--workers", "1", "--no-plots"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        deadline = time.monotonic() + 120
        while len(_journal(out)) < 2 and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.1)
        assert len(_journal(out)) >= 2, "two points done"
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, err[-3000:]
    cols, _ = read_table(out / "results.parquet")
    done_before = len(_journal(out))
    assert 2 <= done_before < 12 and len(cols["point"]) == done_before, "the table holds every point done"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] and not summary["passed"] and summary["unfinished"]

    again = _sweep(c, "--out", out, "--resume", "--workers", 2, "--no-plots")
    assert again.returncode == 0, again.stderr[-3000:]
    assert "resume:" in again.stderr and f"{done_before} of 12 points have rows" in again.stderr
    rows = _journal(out)
    assert len(rows) == 12, "each point ran exactly once over the two runs"
    assert sorted(r["point"] for r in rows) == list(range(12))
    fresh = _sweep(c, "--out", tmp_path / "fresh", "--workers", 2, "--no-plots")
    assert fresh.returncode == 0, fresh.stderr[-3000:]
    assert _stable(out) == _stable(tmp_path / "fresh"), "interrupted and resumed == run at once"


def test_a_point_that_cannot_run_is_its_row_and_the_campaign_goes_on(tmp_path):
    c = _write(tmp_path, "name: errs\nscenario: SEVEN\nset: {duration_s: 5}\naxes:\n  link.range_m: [30, 0.5]\n")
    r = _sweep(c, "--out", tmp_path / "e", "--workers", 1)
    assert r.returncode == 1, r.stderr[-3000:]
    cols, _ = read_table(tmp_path / "e" / "results.parquet")
    assert cols["status"] == ["ok", "error"] and cols["passed"][1] is False
    assert "never gave a connected graph" in cols["error"][1]
    report = (tmp_path / "e" / "report.md").read_text()
    assert "could not run" in report and "point 1" in report
    assert "campaign FAILED" in r.stdout


def test_report_redraws_the_figures_from_the_table_alone(tmp_path):
    c = _write(tmp_path, LOSSY.replace("seeds: 2", "seeds: 1"))
    r = _sweep(c, "--out", tmp_path / "r", "--workers", 2)
    assert r.returncode == 0, r.stderr[-3000:]
    figs = tmp_path / "r" / "figures"
    names = sorted(p.name for p in figs.glob("*.png"))
    assert "pass_rate.png" in names and "recovery.png" in names
    assert "faults_split_recovery_s__link_loss_p.png" in names
    for p in figs.glob("*.png"):
        p.unlink()
    (tmp_path / "r" / "runs").rename(tmp_path / "gone")  # the table alone
    rep = subprocess.run([*CLI, "report", str(tmp_path / "r")], capture_output=True, text=True, timeout=120)
    assert rep.returncode == 0, rep.stderr
    assert sorted(p.name for p in figs.glob("*.png")) == names
    assert all(f"figures/{n}" in (tmp_path / "r" / "report.md").read_text() for n in names)
    bad = subprocess.run([*CLI, "report", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "results.parquet" in bad.stderr and "Traceback" not in bad.stderr


def test_an_existing_campaign_folder_is_neither_replaced_nor_resumed_by_accident(tmp_path):
    c = _write(tmp_path, "name: one\nscenario: SEVEN\nset: {duration_s: 2}\n")
    assert _sweep(c, "--out", tmp_path / "x", "--no-plots").returncode == 0
    again = _sweep(c, "--out", tmp_path / "x", "--no-plots")
    assert again.returncode == 2 and "--resume continues it, --force replaces it" in again.stderr
    assert _sweep(c, "--out", tmp_path / "x", "--resume", "--force").returncode == 2
    plain = tmp_path / "plain"
    plain.mkdir()
    assert _sweep(c, "--out", plain, "--resume").returncode == 2


def _kill_group(p: subprocess.Popen) -> None:
    if p.poll() is None:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    p.wait(timeout=30)


@pytest.mark.network
def test_an_external_cluster_runs_the_campaign_and_a_worker_killed_mid_campaign_loses_no_point(tmp_path):
    """A `dask scheduler` here and two `dask worker` processes, each in a network namespace of its own
    (a host of its own, joined by veth) where this machine allows it, on loopback otherwise."""
    ok, why = netns.available()
    with netns.hosts(2) if ok else contextlib.nullcontext() as net:
        if not ok:
            print(f"the workers run on loopback: {why}")
        _external_cluster_campaign(tmp_path, net)


def _external_cluster_campaign(tmp_path: Path, net) -> None:
    host = net.ip if net else "127.0.0.1"
    port = free_port()
    addr = f"tcp://{host}:{port}"
    logs = tmp_path / "logs"
    logs.mkdir()
    procs: list[subprocess.Popen] = []

    def start(name: str, argv: list[str]) -> subprocess.Popen:
        f = open(logs / f"{name}.log", "w")
        p = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, start_new_session=True, cwd=tmp_path)
        procs.append(p)
        return p

    try:
        start("scheduler", [DASK, "scheduler", "--host", host, "--port", str(port), "--no-dashboard"])
        workers = []
        for i in range(2):
            argv = [
                DASK,
                "worker",
                addr,
                "--nthreads",
                "1",
                "--nworkers",
                "1",
                "--no-dashboard",
                "--host",
                net.hosts[i].ip if net else "127.0.0.1",
            ]
            workers.append(start(f"worker{i}", net.argv(i, argv) if net else argv))
        c = _write(tmp_path, LOSSY.replace("seeds: 2", "seeds: 3"))
        out = tmp_path / "ext"
        sw = subprocess.Popen(
            [*CLI, "sweep", str(c), "--out", str(out), "--scheduler", addr, "--no-plots"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=ROOT,
            start_new_session=True,
        )
        procs.append(sw)
        deadline = time.monotonic() + 180
        while not _journal(out) and time.monotonic() < deadline and sw.poll() is None:
            time.sleep(0.1)
        assert _journal(out), "a first point done"
        _kill_group(workers[0])  # mid-campaign: the points it held go to the other worker
        stdout, err = sw.communicate(timeout=600)
        assert sw.returncode == 0, err[-3000:] + (logs / "scheduler.log").read_text()[-2000:]
        rows = _journal(out)
        assert sorted(r["point"] for r in rows) == list(range(9)), "every point has exactly one row"
        assert all(r["status"] == "ok" for r in rows)
        assert f"on the Dask cluster at {addr}" in err
        if net:  # the workers joined from their namespaces, behind their own addresses
            joined = (logs / "scheduler.log").read_text()
            assert all(f"tcp://{h.ip}:" in joined for h in net.hosts), joined[-2000:]
        fresh = _sweep(c, "--out", tmp_path / "local", "--workers", 2, "--no-plots")
        assert fresh.returncode == 0
        assert _stable(out) == _stable(tmp_path / "local"), "the external cluster's table == the embedded one's"
    finally:
        for p in reversed(procs):  # each in a session of its own: its whole group goes
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                _kill_group(p)


@pytest.mark.network
def test_the_embedded_cluster_refuses_a_client_without_its_key(tmp_path):
    c = _write(tmp_path, LOSSY)
    sw = subprocess.Popen(
        [*CLI, "sweep", str(c), "--out", str(tmp_path / "s"), "--workers", "1", "--no-plots"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        line = ""
        deadline = time.monotonic() + 60
        while "tls://" not in line and time.monotonic() < deadline:
            line = sw.stderr.readline()
        assert "tls://127.0.0.1:" in line, line
        addr = line.split("(")[1].split(",")[0]
        probe = subprocess.run(
            [
                sys.executable,
                "-c",
                f"""
from distributed import Client
for a in ({addr!r}, {addr.replace("tls://", "tcp://")!r}):
    try:
        Client(a, timeout=3)
        print('CONNECTED', a)
    except Exception as e:
        print('refused', a, type(e).__name__)
""",
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert "CONNECTED" not in probe.stdout and probe.stdout.count("refused") == 2, probe.stdout + probe.stderr
    finally:
        sw.send_signal(signal.SIGINT)
        try:
            sw.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            sw.kill()
            sw.communicate()


SHIPPED = sorted((ROOT / "campaigns").glob("*.yaml"))


@pytest.mark.parametrize("campaign", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_each_shipped_campaign_passes_on_its_reduced_grid(tmp_path, campaign):
    r = _sweep(campaign, "--smoke", "--out", tmp_path / "s", "--no-plots", timeout=900)
    summary = json.loads((tmp_path / "s" / "summary.json").read_text())
    assert r.returncode == 0, json.dumps(summary["expectations"], indent=1)[-3000:] + r.stderr[-2000:]
    assert summary["errors"] == 0 and summary["expectations"] and all(e["passed"] for e in summary["expectations"])


def test_keep_all_leaves_each_point_its_whole_run_folder(tmp_path):
    c = _write(tmp_path, "name: all\nscenario: SEVEN\nset: {duration_s: 2}\nkeep: all\nseeds: 2\n")
    r = _sweep(c, "--out", tmp_path / "k", "--no-plots")
    assert r.returncode == 0, r.stderr[-3000:]
    cols, _ = read_table(tmp_path / "k" / "results.parquet")
    for key in cols["scenario_hash"]:
        run = tmp_path / "k" / "runs" / key
        assert (run / "trajectory.csv").is_file() and (run / "events.jsonl").is_file()
        assert json.loads((run / "summary.json").read_text())["seed"] in (7, 8)


def test_a_scheduler_that_is_not_there_or_not_an_address_is_one_line(tmp_path):
    c = _write(tmp_path, "name: one\nscenario: SEVEN\nset: {duration_s: 2}\n")
    gone = _sweep(c, "--out", tmp_path / "a", "--scheduler", f"tcp://127.0.0.1:{free_port()}")
    assert gone.returncode == 3 and "cannot reach it" in gone.stderr and "Traceback" not in gone.stderr
    bad = _sweep(c, "--out", tmp_path / "b", "--scheduler", "127.0.0.1:8786")
    assert bad.returncode == 2 and "tls://HOST:PORT" in bad.stderr

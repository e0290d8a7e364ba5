"""Shared fixtures (paths, a scenario builder) and the two rooms of the suite, marked by folder:

    tests/unit/     pure code, the in-memory bus, in-process runs: no sockets, no child processes, no
                    wall-clock waits; ``pytest`` alone runs these (pyproject's testpaths), in under a minute
    tests/system/   real processes, real sockets, real time: marked ``system`` here, so no test can forget
                    it; ``python -m pytest tests`` (the README's command, and CI) runs both

A test under tests/unit/ marked slow or network belongs in tests/system/: collecting it is an error.
"""

from __future__ import annotations

import copy
import os
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import settings

# property tests: few examples in the unit loop, more where CI runs everything (CI=true), or as asked
settings.register_profile("dev", max_examples=100)
settings.register_profile("ci", max_examples=400)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "dev"))

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"

BASE = {
    "name": "t",
    "seed": 3,
    "duration_s": 2.0,
    "rate_hz": 50,
    "vehicles": {"count": 4, "initial": {"box_m": [[-5, -5, 0], [5, 5, 10]], "speed_mps": 0.5}},
    "formation": {"shape": "line", "unit_m": 5},
    "link": {"range_m": 50},
}


@pytest.fixture
def base_scenario() -> dict:
    return copy.deepcopy(BASE)


@pytest.fixture
def write_yaml(tmp_path):
    """write_yaml(data_or_text, name='s.yaml') -> Path"""

    def _write(data, name: str = "s.yaml") -> Path:
        p = tmp_path / name
        text = textwrap.dedent(data) if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False)
        p.write_text(text)
        return p

    return _write


SYSTEM_TIMEOUT_S = 600  # a system test's bound (the slowest takes about 100 s): a hang fails that test alone
UNIT_TIMEOUT_S = 120
# A real-time test's wall-clock bounds (deadline misses, delays, state ages) are set for a loaded 2-core
# machine, but a virtual machine whose host steals its CPUs for seconds at a time (CI has: a median delay
# 25 ms over its model, 9.5% of deadlines missed under a flood, in a run the same suite took 30% longer)
# moves them past any bound that still tells a fault from load.  A run says how much its host took
# (summary.json host_cpu.steal_pct, swarm_emu.up.hostcpu), and a bound on misses widens by it
# (misses_within).  Such a test that fails is run again after a pause, up to twice, and the summary says
# so (RERUN); one that fails three times fails.  (Twice was once too few: at a45fdaf CI failed two UDP tests
# twice each, 2 s apart, at 13% and 5.8% misses, tests that miss none here.)  The figures are benchmarks'.
REALTIME_RERUNS = 2
REALTIME_RERUN_DELAY_S = 10


def pytest_collection_modifyitems(config, items):
    reruns = config.pluginmanager.hasplugin("rerunfailures")  # (`-p no:rerunfailures`: every failure counts)
    for item in items:
        room = Path(str(item.fspath)).parent.name
        if not any(m.name == "timeout" for m in item.iter_markers()):  # (pytest-timeout: a test of its own wins)
            item.add_marker(pytest.mark.timeout(SYSTEM_TIMEOUT_S if room == "system" else UNIT_TIMEOUT_S))
        if room == "system":
            item.add_marker(pytest.mark.system)
            if reruns and item.get_closest_marker("realtime") is not None and item.get_closest_marker("flaky") is None:
                item.add_marker(pytest.mark.flaky(reruns=REALTIME_RERUNS, reruns_delay=REALTIME_RERUN_DELAY_S))
        elif room == "unit" and {m.name for m in item.iter_markers()} & {"slow", "network", "realtime"}:
            raise pytest.UsageError(f"{item.nodeid} is marked slow, network or realtime: it belongs in tests/system/")


OURS = ("swarm_emu", "swarm-emu", "zenohd", "mavsdk_server", "mavproxy", "dask", "distributed")
OUTLIVE_GRACE_S = 15.0  # how long what a system test started may take to exit after it


def _ours_running() -> dict[int, tuple[float, str]]:
    """The processes of this project's kind running now (a swarm, a vehicle, a router, a client, a worker)
    from this test run's environment (its interpreter's prefix in the command line: a vehicle, MAVProxy,
    mavsdk_server and a Dask worker all run from it), pytest itself aside: pid -> (start time, command
    line).  Another checkout's swarm on the same machine is not this run's to kill (it once was: two
    tests failed on a developer's experiment)."""
    import psutil

    me, prefix = os.getpid(), sys.prefix
    out = {}
    for p in psutil.process_iter(["pid", "cmdline", "create_time", "status"]):
        cmd = " ".join(p.info["cmdline"] or ())
        if (
            p.info["pid"] != me
            and p.info["status"] != psutil.STATUS_ZOMBIE
            and prefix in cmd
            and any(w in cmd for w in OURS)
        ):
            out[p.info["pid"]] = (p.info["create_time"], cmd)
    return out


@pytest.fixture(autouse=True)
def nothing_outlives_a_system_test(request):
    """A system test that leaves a process running (a swarm, a vehicle, a client) fails, and the process is
    killed: left, it would load the cores under every real-time test after it."""
    if Path(str(request.node.fspath)).parent.name != "system":
        yield
        return
    import signal
    import time

    before = _ours_running()
    yield
    deadline = time.monotonic() + OUTLIVE_GRACE_S
    while True:
        left = {pid: v for pid, v in _ours_running().items() if before.get(pid, (None,))[0] != v[0]}
        if not left or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    assert not left, f"still running {OUTLIVE_GRACE_S:.0f} s after the test: " + "; ".join(
        f"{pid}: {cmd[:160]}" for pid, (_, cmd) in left.items()
    )


def end_group(proc) -> None:
    """End a process started in a session of its own, and everything in its group: SIGTERM (an `up` closes
    its folder on it), then SIGKILL; its pipes closed."""
    import signal
    import subprocess

    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=30)
        except ProcessLookupError:
            pass
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    for pipe in (proc.stdin, proc.stdout, proc.stderr):
        if pipe is not None:
            pipe.close()


@pytest.fixture
def spawn():
    """``spawn(argv, **popen_kw) -> proc``: a process in a session of its own (a swarm, a tool), ended with
    its whole group when the test ends, passed or failed (``end_group``), so no failing test leaves a swarm
    loading the cores for the tests after it."""
    import subprocess

    procs: list = []

    def start(argv, **kw):
        kw.setdefault("start_new_session", True)
        proc = subprocess.Popen([str(a) for a in argv], **kw)
        procs.append(proc)
        return proc

    yield start
    for proc in procs:
        end_group(proc)


@pytest.fixture
def running_up(spawn):
    """``start(scenario, out, *flags) -> proc``: `swarm-emu up` in a process (and session) of its own
    (``spawn``), returned once its run_start event is in events.jsonl; ended when the test ends."""
    import subprocess
    import sys
    import time

    def start(scenario, out, *flags, timeout_s: float = 60.0):
        out = Path(out)
        proc = spawn(
            [sys.executable, "-m", "swarm_emu", "up", scenario, "--out", out, *flags],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        deadline = time.monotonic() + timeout_s
        events = out / "events.jsonl"
        while not (events.exists() and '"run_start"' in events.read_text()):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the run never started"
            time.sleep(0.05)
        return proc

    return start


def exit_of(folder) -> int:
    """The exit code a run's folder says the command must have had: 0 if it passed, 1 if an expectation
    failed or it did not finish, 130 if interrupted (the contract of swarm_emu/errors.py)."""
    import json

    s = json.loads((Path(folder) / "summary.json").read_text())
    if s.get("interrupted"):
        return 130
    return 0 if s["passed"] else 1


def misses_within(summary: dict, base: float) -> bool:
    """Whether a real-time run missed fewer than ``base`` of its deadlines, plus three times the share of the
    machine's CPU time its host took during the run (summary.json ``host_cpu.steal_pct``): a core taken for
    a burst misses every step in it, whatever the run does, and steal on one core crowds the other."""
    steal_pct = (summary.get("host_cpu") or {}).get("steal_pct") or 0.0
    return summary["deadline_miss_rate"] < base + 3.0 * steal_pct / 100.0


def misses_said(summary: dict) -> str:
    """A real-time run's misses and its machine's CPU, for an assertion's message."""
    return f"misses {summary['deadline_miss_rate']:.4f}, host CPU {summary.get('host_cpu')}"


def same_records(a, b) -> bool:
    """Two arrays of link decisions (link.model.DECISION_DTYPE) equal field by field, NaN delays equal."""
    return (
        a.dtype == b.dtype
        and len(a) == len(b)
        and all(np.array_equal(a[f], b[f], equal_nan=a.dtype[f].kind == "f") for f in a.dtype.names)
    )


def link_records(folder) -> list[dict]:
    """A run folder's link decisions (link_decisions.npy) as dicts: t (sent, or arrival for an
    out_of_range_at_arrival record), src, dst, seq, bytes, decision (deliver | drop), reason, delay_s
    (None when dropped), distance_m."""
    from link.model import REASONS
    from swarm_emu.results.linkstats import DECISIONS_FILE, read_decisions

    path = Path(folder) / DECISIONS_FILE
    if not path.exists():
        return []
    out = []
    for r in read_decisions(path).tolist():
        t, delay, dist, src, dst, seq, nbytes, reason = r
        why = REASONS[reason]
        arrival = why == "out_of_range_at_arrival"
        out.append(
            {
                "t": t + delay if arrival else t,
                "src": src,
                "dst": dst,
                "seq": seq,
                "bytes": nbytes,
                "decision": "deliver" if why == "delivered" else "drop",
                "reason": why,
                "delay_s": None if delay != delay else delay,
                "distance_m": dist,
            }
        )
    return out

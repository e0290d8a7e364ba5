"""The fork server: vehicles forked warm, their exits reported as subprocess reports them, and a
broken server noticed at once (the orchestrator then starts each vehicle by its own interpreter)."""

import json
import os
import signal
import time

from swarm_emu.up.spawner import Zygote


def test_a_forked_child_runs_in_its_own_session_and_its_exit_is_reported(tmp_path):
    cfg = tmp_path / "bad.json"
    cfg.write_text(json.dumps({"not": "a vehicle config"}))
    z = Zygote(dict(os.environ, SWARM_EMU_PARENT_PID=str(os.getpid())), tmp_path / "z.log")
    try:
        assert z.wait_ready(60)
        child = z.spawn(5, cfg, tmp_path / "5.log", None)
        deadline = time.monotonic() + 20
        while child.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert child.poll() == 1  # a config it cannot read: a traceback in its log, exit 1
        assert "Traceback" in (tmp_path / "5.log").read_text()
        fifo = tmp_path / "never.json"
        os.mkfifo(fifo)  # a config that never comes: the vehicle waits on it until it is killed
        victim = z.spawn(6, fifo, tmp_path / "6.log", None)
        while os.getsid(victim.pid) != victim.pid and time.monotonic() < deadline:  # (it calls setsid first)
            time.sleep(0.01)
        assert victim.pid != child.pid and os.getsid(victim.pid) == victim.pid  # a session of its own
        os.kill(victim.pid, signal.SIGKILL)
        while victim.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert victim.poll() == -signal.SIGKILL
    finally:
        z.close()
    assert z.proc.returncode == 0


def test_a_server_that_cannot_start_is_noticed_at_once(tmp_path):
    env = dict(os.environ, SWARM_EMU_PARENT_PID="1")  # "the parent is gone": it exits at once (status 4)
    t0 = time.monotonic()
    z = Zygote(env, tmp_path / "z.log")
    assert z.wait_ready(60) is False and time.monotonic() - t0 < 30
    assert z.proc.returncode == 4
    z.close()


def test_a_command_that_fails_before_it_takes_its_prestarted_fork_server_ends_it(tmp_path):
    import subprocess
    import sys

    import psutil

    def servers() -> set[int]:
        return {p.pid for p in psutil.process_iter(["cmdline"]) if "swarm_emu.up.zygote" in (p.info["cmdline"] or [])}

    before = servers()
    proc = subprocess.Popen(
        [sys.executable, "-m", "swarm_emu", "up", str(tmp_path / "missing.yaml")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    started = set()
    while proc.poll() is None:  # (it is there while the command reads the scenario)
        started |= servers() - before
        time.sleep(0.005)
    _, err = proc.communicate()
    assert proc.returncode == 2 and "missing.yaml" in err.decode(), err
    assert started  # (the command had started one)
    assert not (servers() - before)  # none left behind, however far its warm-up had come
    assert all(not psutil.pid_exists(p) or psutil.Process(p).status() == psutil.STATUS_ZOMBIE for p in started)


def test_a_server_started_before_its_log_puts_everything_it_said_in_it(tmp_path):
    # the interpreter's import times go to its stderr from its first import on, long before it is attached
    env = dict(os.environ, SWARM_EMU_PARENT_PID=str(os.getpid()), PYTHONPROFILEIMPORTTIME="1")
    z = Zygote(env, None)  # (as prestart starts it: no run folder yet)
    try:
        assert z.wait_ready(60)
        z.attach(tmp_path / "z.log")
    finally:
        z.close()
    assert z.proc.returncode == 0
    said = (tmp_path / "z.log").read_text().splitlines()
    assert said[0].startswith("import time:") and any(line.endswith("| encodings") for line in said[:40])
    assert any("swarm_emu.up.vehicle_main" in line for line in said)  # (the warm-up's, said before attach)


_READS_SCENARIOS = """
import glob, sys
import yaml
from swarm_emu.scenario import parse_scenario
if sys.argv[2] == "warm":
    from swarm_emu.up import zygote
    zygote._warm()
docs = [yaml.safe_load(open(p)) for p in sorted(glob.glob(sys.argv[1] + "/*.yaml"))]
calls = []
sys.setprofile(lambda f, e, a: calls.append(1) if e == "call" and "msgspec" in f.f_code.co_filename else None)
for d in docs:
    parse_scenario(d)
sys.setprofile(None)
print(len(docs), len(calls))
"""


def test_a_vehicle_forked_warm_reads_its_scenario_without_building_the_decoders_again():
    """msgspec builds a type's decoder in Python (each annotation evaluated) the first time it converts to
    it: 7-16 ms of CPU in every vehicle, unless the fork server did it once, before it forks."""
    import subprocess
    import sys
    from pathlib import Path

    shipped = Path(__file__).resolve().parents[2] / "scenarios"
    seen = {}
    for mode in ("warm", "cold"):
        out = subprocess.run(
            [sys.executable, "-c", _READS_SCENARIOS, str(shipped), mode], capture_output=True, text=True, timeout=120
        )
        assert out.returncode == 0, out.stderr
        docs, calls = map(int, out.stdout.split())
        assert docs >= 5
        seen[mode] = calls
    assert seen["warm"] == 0  # every shipped scenario read with the decoders the warm-up built
    assert seen["cold"] > 100  # (the same reads in a fresh interpreter build them: what the test would see)

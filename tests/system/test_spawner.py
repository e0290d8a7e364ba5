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

"""The vehicles' fork server: one process that has imported and warmed up all a vehicle needs (numpy,
numba's compiled kernels, pymavlink's tables, zenoh's module), forked once per vehicle.

A vehicle started from scratch spends ~0.7 s of CPU before its first step (imports, LLVM, loading the
kernels); seven of them on two cores took 2.5-3.2 s to the first tick, forty ~14 s.  Forked from here,
each starts warm and only opens its own Zenoh session.  Every vehicle is still its own OS process,
with its own session: a fork is taken before any Zenoh runtime exists (this process never opens one).

    python -m swarm_emu.up.zygote      (started by the orchestrator; one line per message)
        -> {"spawn": VID, "config": PATH, "log": PATH, "cpu": N or null, "auth": "user:password" or null,
            "env": {NAME: VALUE}}          fork a vehicle: vehicle_main.main([config]), its output to log,
                                        pinned to cpu, in a session of its own, env in its environment
        <- {"ready": true}              once, when warm
        <- {"vid": VID, "pid": PID}
        <- {"exit": PID, "status": S}   a vehicle ended; S as subprocess gives it (-N: killed by signal N)
    stdin closed: wait for the vehicles still running, report them, exit.

Tied to the orchestrator by PR_SET_PDEATHSIG, and each vehicle to it the same way: a SIGKILL of the
orchestrator still takes every vehicle along.
"""

from __future__ import annotations

import gc
import io
import json
import os
import selectors
import signal
import sys
import traceback

__all__ = ["main"]


from swarm_emu.up.access import AUTH_ENV  # noqa: E402

# the least scenario there is, read once while warming up
WARM_SCENARIO = {
    "name": "warm-up",
    "duration_s": 1,
    "vehicles": {"count": 2, "initial": {"box_m": [[0, 0, 0], [1, 1, 1]]}},
    "formation": {"shape": "grid", "unit_m": 5},
}


def _warm() -> None:
    import importlib

    import numpy as np  # noqa: F401
    import zenoh  # noqa: F401 - the module only: its runtime starts with a session, after the fork

    from swarm_emu.scenario import parse_scenario
    from swarm_emu.up import vehicle_main  # noqa: F401
    from swarm_emu.up.spawner import WARMED
    from vehicle.consensus import Gains
    from vehicle.dynamics import Limits
    from vehicle.node import Node, NodeConfig

    for name in WARMED:  # (the modelled link's too: each vehicle loaded those itself, 73 ms of CPU apiece)
        importlib.import_module(name).warm_up()
    # a vehicle's first act is to read its scenario back (scenario.vehicles.from_child_config): msgspec
    # builds a type's decoder, every annotation evaluated, at its first use, 7-16 ms of CPU a process
    parse_scenario(WARM_SCENARIO)
    cfg = NodeConfig(
        vid=1,
        h_s=0.02,
        steps=2,
        offsets_m={1: (0.0, 0.0, 0.0), 2: (1.0, 0.0, 0.0)},
        gains=Gains(a=1.0, b=1.0, chi_x=0.3, chi_v=0.3),
        limits=Limits(),
    )
    Node(cfg, np.zeros(6), np.zeros(6)).warm_up()


def _child(cfg: str, log: str, cpu: int | None, auth: str | None = None, env: dict | None = None) -> int:
    """In the fork: become the vehicle (``auth``: its session's credentials, only in its environment;
    ``env``: what its scenario sets there, such as its Zenoh runtime, read when its session opens)."""
    os.setsid()
    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
        except OSError:
            pass
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)
    for stream in (sys.stdout, sys.stderr):
        if isinstance(stream, io.TextIOWrapper):
            stream.reconfigure(line_buffering=True)
    os.environ.update({str(k): str(v) for k, v in (env or {}).items()})
    os.environ["SWARM_EMU_PARENT_PID"] = str(os.getppid())  # vehicle_main ties itself to its parent: us
    if auth:
        os.environ[AUTH_ENV] = auth
    from swarm_emu.up import vehicle_main

    return vehicle_main.main([cfg])


def _fork(cfg: str, log: str, cpu: int | None, auth: str | None = None, env: dict | None = None) -> int:
    sys.stdout.flush()
    pid = os.fork()
    if pid:
        return pid
    code = 1
    try:
        code = _child(cfg, log, cpu, auth, env)
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else 1
    except BaseException:  # noqa: BLE001 - a vehicle's crash goes to its log, as an exec'd one's would
        traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)
    return 0  # not reached


def _reap(out, block: bool = False) -> bool:
    """Report the vehicles that ended; False once there are none left to wait for."""
    while True:
        try:
            pid, status = os.waitpid(-1, 0 if block else os.WNOHANG)
        except ChildProcessError:
            return False
        if pid == 0:
            return True
        code = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
        _say(out, {"exit": pid, "status": code})


def _say(out, msg: dict) -> None:
    out.write(json.dumps(msg) + "\n")
    out.flush()


def main() -> int:
    from swarm_emu.up.spawner import die_with_parent

    die_with_parent()  # (before the warm-up: a command that fails at once takes this along at once)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the orchestrator's
    _warm()
    # what the warm-up made lives in every vehicle for its whole run: out of the cyclic collector's reach
    # before the forks, so a vehicle's own collections walk only what it makes (its first full one took
    # 83 ms of a lockstep start, each), and never write to these pages (they stay shared with this one)
    gc.collect()
    gc.freeze()
    out = sys.stdout
    _say(out, {"ready": True})
    sel = selectors.DefaultSelector()
    sel.register(0, selectors.EVENT_READ)
    pending = b""
    while True:
        closed = False
        if sel.select(timeout=0.05):
            data = os.read(0, 65536)
            closed = not data
            pending += data
        *lines, pending = pending.split(b"\n")
        for line in lines:
            try:
                msg = json.loads(line)
                vid, cfg, log, cpu = int(msg["spawn"]), str(msg["config"]), str(msg["log"]), msg.get("cpu")
            except (ValueError, KeyError, TypeError):
                continue  # not a spawn request
            auth, env = msg.get("auth"), msg.get("env")
            pid = _fork(
                cfg,
                log,
                None if cpu is None else int(cpu),
                auth if isinstance(auth, str) else None,
                env if isinstance(env, dict) else None,
            )
            _say(out, {"vid": vid, "pid": pid})
        _reap(out)
        if closed:
            while _reap(out, block=True):
                pass
            return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # every vehicle reported: tearing down numba, zenoh and numpy only made the run wait

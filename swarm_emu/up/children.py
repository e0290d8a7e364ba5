"""The vehicle processes a run of `up` owns: started (forked by the fork server, or each its own
interpreter), pinned, given only their own credentials, polled for their exit, and stopped (the stop
message, then SIGTERM, then SIGKILL).  ``swarm_emu.up.orchestrator`` drives them; the process faults
(``procfaults``) start new lives of them."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from link.transport import Keys
from swarm_emu.results.runfolder import RunFolder
from swarm_emu.scenario import Scenario
from swarm_emu.scenario.vehicles import child_config
from swarm_emu.up.access import AUTH_ENV, Access
from swarm_emu.up.placement import Placement, pin as pin_cpu, zenoh_runtime_env
from swarm_emu.up.runclock import RUN_CLOCKS
from swarm_emu.up.spawner import Forked, Zygote, fork_server_env

__all__ = ["Child", "describe_exit", "poll_children", "child_env", "spawn", "spawn_one", "stop_all", "POLL_S"]

POLL_S = 0.02  # how often the children are looked at while they are waited for
STOP_GRACE_S = 3.0  # after the stop message, before SIGTERM

TERM_GRACE_S = 2.0  # after SIGTERM, before SIGKILL


class Child:
    """One vehicle process: its id, process, log and CPU, and how it ended."""

    def __init__(self, vid: int, proc: subprocess.Popen | Forked, log: Path, cpu: int | None = None):
        self.vid, self.proc, self.log, self.cpu = vid, proc, log, cpu
        self.exit: int | None = None
        self.reported = False
        self.expected = False  # ended by a fault of the scenario (kill, restart): not a death of the run
        self.cause: str | None = None  # what took it, when it was not its own doing

    def what(self) -> str:
        """How it ended, in words (and what took it, when something did)."""
        text = describe_exit(self.exit) if self.exit is not None else "running"
        cause = self.cause or getattr(self.proc, "cause", None)  # (a host lost: swarm_emu.up.hosts)
        return f"{text} ({cause})" if cause else text

    def tail(self, n: int = 5) -> str:
        try:
            return " | ".join(self.log.read_text(errors="replace").strip().splitlines()[-n:])
        except OSError:
            return ""


def describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exited with status {code}"


def poll_children(folder: RunFolder, children: dict[int, Child]) -> list[int]:
    """Newly exited children (reported once, with their exit status)."""
    gone = []
    for c in children.values():
        if c.exit is None:
            code = c.proc.poll()
            if code is not None:
                c.exit = code
        if c.exit is not None and not c.reported:
            c.reported = True
            folder.event(
                "vehicle_exited",
                id=c.vid,
                pid=c.proc.pid,
                exit=c.exit,
                what=c.what(),
                log_tail=c.tail() if c.exit != 0 else "",
            )
            gone.append(c.vid)
    return gone


def spawn_env(sc: Scenario, placement: Placement | None) -> dict[str, str]:
    """What a scenario sets in its vehicles' environment, beyond the fork server's (their Zenoh runtime)."""
    return zenoh_runtime_env(RUN_CLOCKS[sc.clock].one_thread_zenoh, placement is not None)


def child_env(sc: Scenario, placement: Placement | None) -> dict[str, str]:
    """A vehicle's whole environment, when it is an interpreter of its own."""
    return {**fork_server_env(), **spawn_env(sc, placement)}


def spawn(
    sc: Scenario,
    ids: list[int],
    eta0,
    eta_dot0,
    endpoint: str,
    path: Path,
    children: dict[int, Child],
    folder: RunFolder,
    placement: Placement | None,
    env: dict[str, str],
    zygote: Zygote | None = None,
    access: Access | None = None,
) -> None:
    """Start one vehicle process per id (own session; tied to its parent by PR_SET_PDEATHSIG), pinned
    to its CPU at once: forked by the zygote if there is one, else each its own interpreter."""
    for i, vid in enumerate(ids):
        children[vid] = spawn_one(sc, vid, eta0[i], eta_dot0[i], endpoint, path, folder, placement, env, zygote, access)


def spawn_one(
    sc: Scenario,
    vid: int,
    eta0,
    eta_dot0,
    endpoint: str,
    path: Path,
    folder: RunFolder,
    placement: Placement | None,
    env: dict[str, str],
    zygote: Zygote | None,
    access: Access | None,
    join: dict[str, Any] | None = None,
) -> Child:
    """One vehicle process (``join``: a new process of a killed vehicle, its config and log its own)."""
    cfg = child_config(sc, vid, eta0, eta_dot0, endpoint=endpoint, folder=str(path.resolve()), join=join)
    stem = f"{vid}" if join is None else f"{vid}.life{join['life']}"
    cfg_path = path / "vehicles" / f"{stem}.json"
    cfg_path.write_text(json.dumps(cfg))
    log = path / "vehicles" / f"{stem}.log"
    cpu = placement.vehicle_cpus[vid] if placement else None
    if zygote is not None:
        auth = access.vehicle_auth(vid) if access else None
        proc: Forked | subprocess.Popen = zygote.spawn(
            vid, cfg_path.resolve(), log.resolve(), cpu, auth, spawn_env(sc, placement)
        )  # (pins itself)
    else:
        with open(log, "wb") as logf:
            proc = subprocess.Popen(
                [sys.executable, "-P", "-m", "swarm_emu.up.vehicle_main", str(cfg_path)],
                stdout=logf,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
                env=with_auth(env, access, vid),
            )
        if cpu is not None and not pin_cpu(proc.pid, cpu):
            cpu = None
    folder.event("vehicle_started", id=vid, pid=proc.pid, cpu=cpu, **({"life": join["life"]} if join else {}))
    return Child(vid, proc, log, cpu)


def with_auth(env: dict[str, str], access: Access | None, vid: int) -> dict[str, str]:
    """The child's environment, with its credentials (only its own, only there)."""
    auth = access.vehicle_auth(vid) if access else None
    return {**env, AUTH_ENV: auth} if auth else env


def stop_all(swarm: Any, keys: Keys, folder: RunFolder) -> None:
    """Stop message, then SIGTERM, then SIGKILL to the children still alive; each exit reported.  ``swarm``:
    the orchestrator's run (its children, and the transport the stop message goes out on, once it has one)."""
    children = swarm.children
    if not any(c.proc.poll() is None for c in children.values()):
        poll_children(folder, children)
        return
    try:
        if swarm.transport is not None:
            swarm.transport.put(keys.clock, json.dumps({"stop": True}).encode())
    except Exception:  # noqa: BLE001 - shutting down; the signals below still stop them
        pass
    for sig, wait in ((None, STOP_GRACE_S), (signal.SIGTERM, TERM_GRACE_S), (signal.SIGKILL, TERM_GRACE_S)):
        alive = [c for c in children.values() if c.proc.poll() is None]
        if not alive:
            break
        if sig is not None:
            for c in alive:
                try:
                    c.proc.send_signal(sig)
                except ProcessLookupError:
                    pass
            folder.event("signalled", signal=sig.name, ids=[c.vid for c in alive])
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline and any(c.proc.poll() is None for c in alive):
            time.sleep(POLL_S)
    poll_children(folder, children)

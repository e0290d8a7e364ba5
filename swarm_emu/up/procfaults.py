"""The process faults and adversaries of a scenario, carried out by `up`'s orchestrator on OS processes.

    kill      SIGKILL of each target at the fault's first step; when the window ends within the run, a new
              process of the vehicle rejoins from the last state recorded (``restart_from: last``: the
              state the killed one reported last) or from its initial state
    restart   the same with no down time: the new process is started at once
    freeze    SIGSTOP at the first step, SIGCONT at the end (real time only: vehicle.clock resumes it at
              the current step)
    babble, spoof, replay
              an adversary process (``swarm-emu attack``, its own interpreter) from the first step to the
              end, sending to the vehicles' UDP ports; what it sent is in ``vehicles/adversary-<fault>.json``

When.  Lockstep: the orchestrator holds the step budget at an action's step, acts once every live vehicle
is there (each reports its step when held: vehicle.clock), then lets them go on, so a kill or a restart
happens exactly on its step and two runs with the same faults and seed are identical.  Real time: at the
wall-clock time of the step (start_wall + k h), and each action is an event with how late it was
(``late_ms``: the onset error ``swarm-emu bench faults`` reports).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from swarm_emu.errors import RunError
from swarm_emu.results.faults import fault_name
from swarm_emu.scenario import initial_states
from swarm_emu.scenario.faultspec import ADVERSARY_FAULTS, PROCESS_FAULTS
from swarm_emu.scenario.linkspec import fault_steps
from swarm_emu.up.runclock import RUN_CLOCKS

__all__ = ["Action", "ProcessFaults", "drive_faults", "raise_own_priority"]

# what comes first when several actions fall on one step: an adversary or a freeze ends, a process is
# killed, then new processes start (a restart's kill and start on one step), then the rest begins
_ORDER = {"end_attack": 0, "cont": 1, "kill": 2, "spawn": 3, "stop": 4, "attack": 5}
ATTACK_STOP_S = 2.0  # an adversary is asked to stop (SIGTERM), then killed after this
NEW_PROCESS_READY_S = 60.0  # lockstep: a new process of a vehicle ready by then, or the run cannot go on


@dataclass(order=True)
class Action:
    k: int
    order: int
    fault: int
    vid: int = 0
    op: str = field(default="", compare=False)


class ProcessFaults:
    """The actions of a scenario's process and adversary faults, in order, and what they have done."""

    def __init__(self, sc, path: Path, folder):
        self.sc, self.path, self.folder = sc, path, folder
        acts = []
        for i, f in enumerate(sc.faults):
            kind = f.__struct_config__.tag
            if kind not in PROCESS_FAULTS + ADVERSARY_FAULTS:
                continue
            k0, k1 = fault_steps(f, sc.h_s, sc.duration_s)
            if kind == "restart":
                k1 = k0
            if kind in ADVERSARY_FAULTS:
                acts.append(Action(k0, _ORDER["attack"], i, 0, "attack"))
                acts.append(Action(k1, _ORDER["end_attack"], i, 0, "end_attack"))
                continue
            for v in f.vehicles:
                if kind == "freeze":
                    acts += [Action(k0, _ORDER["stop"], i, v, "stop"), Action(k1, _ORDER["cont"], i, v, "cont")]
                else:
                    acts.append(Action(k0, _ORDER["kill"], i, v, "kill"))
                    acts.append(Action(k1, _ORDER["spawn"], i, v, "spawn"))
        # an end past the run's last step never comes (a kill to the end: the vehicle stays dead)
        # (a continue or an adversary's end past it: at the close)
        self.pending = sorted(a for a in acts if a.k < sc.steps)
        self.done: list[dict[str, Any]] = []
        self.down: dict[int, int] = {}  # vehicle -> the fault (index) that killed it, while it is down
        # vehicle -> the state it was killed in (eta, eta_dot, k; None where its last status had none)
        self.saved: dict[int, tuple[Any, Any, Any]] = {}
        self.frozen: set[int] = set()
        self.attackers: dict[int, subprocess.Popen] = {}
        self.lives: dict[int, int] = {}  # vehicle -> processes started after its first

    @property
    def due_any(self) -> bool:
        """Whether any action is still to come (``done`` holds those taken)."""
        return bool(self.pending)

    def next_k(self) -> int | None:
        """The step of the next action, if any is due."""
        return self.pending[0].k if self.pending else None

    def next_wall(self, start_wall: float) -> float | None:
        """Real time: the wall-clock time of the next action."""
        return None if not self.pending else start_wall + self.pending[0].k * self.sc.h_s

    def due(self, k: int) -> list[Action]:
        """The actions of steps up to ``k``, taken off the list."""
        out = []
        while self.pending and self.pending[0].k <= k:
            out.append(self.pending.pop(0))
        return out

    def expected_death(self, vid: int) -> str | None:
        """The fault that killed ``vid``'s current process, if one did."""
        i = self.down.get(vid)
        return None if i is None else fault_name(self.sc.faults[i], i)

    def act(
        self, a: Action, *, children, board, spawn: Callable[..., Any], stated_wall: float | None, roster: list[int]
    ) -> list[int]:
        """Carry out one action; returns the new roster."""
        f = self.sc.faults[a.fault]
        name = fault_name(f, a.fault)
        now = time.time()
        rec = {
            "event": "fault_action",
            "fault": name,
            "op": a.op,
            "k": a.k,
            "t": a.k * self.sc.h_s,
            "vehicle": a.vid or None,
            "wall": now,
        }
        if stated_wall is not None:
            rec["late_ms"] = (now - stated_wall) * 1e3
        roster = list(roster)
        c = children.get(a.vid)
        if a.op == "kill":
            if c is None or c.exit is not None:
                rec["skipped"] = "not running"
            else:
                st = board.latest(a.vid) or {}
                self.saved[a.vid] = (st.get("eta"), st.get("eta_dot"), st.get("k"))
                self.down[a.vid] = a.fault
                c.cause = f"fault {name}"
                c.expected = True
                c.proc.send_signal(signal.SIGKILL)
                roster = [v for v in roster if v != a.vid]
        elif a.op == "spawn":
            if a.vid not in self.down:
                rec["skipped"] = "not down"
            else:
                life = self.lives[a.vid] = self.lives.get(a.vid, 0) + 1
                eta, eta_dot, k_at = self.saved.pop(a.vid, (None, None, None))
                if f.restart_from == "initial" or eta is None:
                    eta = eta_dot = None  # (spawn takes the initial state)
                roster = sorted(set(roster) | {a.vid})
                spawn(a.vid, eta, eta_dot, life, roster)
                del self.down[a.vid]
                rec.update(life=life, restart_from=f.restart_from, state_k=k_at)
        elif a.op in ("stop", "cont"):
            if c is None or c.exit is not None:
                rec["skipped"] = "not running"
            else:
                c.proc.send_signal(signal.SIGSTOP if a.op == "stop" else signal.SIGCONT)
                (self.frozen.add if a.op == "stop" else self.frozen.discard)(a.vid)
        elif a.op == "attack":
            rec["pid"] = self._start_attack(a.fault, f, name)
        elif a.op == "end_attack":
            rec["sent"] = self._end_attack(a.fault, name)
        self._record(rec)
        return roster

    def _record(self, rec: dict[str, Any]) -> None:
        self.done.append(rec)
        self.folder.event(rec["event"], **{k: v for k, v in rec.items() if k != "event"})

    def _start_attack(self, i: int, f, name: str) -> int:
        kind = f.__struct_config__.tag
        span_s = (
            fault_steps(f, self.sc.h_s, self.sc.duration_s)[1] - fault_steps(f, self.sc.h_s, self.sc.duration_s)[0]
        ) * self.sc.h_s
        args = [
            sys.executable,
            "-P",
            "-m",
            "swarm_emu",
            "attack",
            str(self.path),
            "--kind",
            kind,
            "--sysid",
            str(f.sysid),
            "--rate-hz",
            repr(f.rate_hz),
            "--duration-s",
            repr(span_s + 1.0),
            "--wait-s",
            "5",
        ]
        if f.to:
            args += ["--to", *map(str, f.to)]
        if kind == "spoof":
            args += ["--at-m", *map(repr, f.at_m)] if f.at_m is not None else ["--offset-m", *map(repr, f.offset)]
        out = open(self.path / "vehicles" / f"adversary-{name}.json", "wb")  # noqa: SIM115 - the child's stdout
        with out:
            self.attackers[i] = subprocess.Popen(
                args, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True
            )
        return self.attackers[i].pid

    def _end_attack(self, i: int, name: str) -> dict | None:
        p = self.attackers.pop(i, None)
        if p is None:
            return None
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout=ATTACK_STOP_S)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        try:
            return json.loads((self.path / "vehicles" / f"adversary-{name}.json").read_text()).get("sent")
        except (OSError, ValueError):
            return None

    def close(self, children) -> None:
        """The run is ending: frozen vehicles continued (so they can stop), adversaries ended."""
        for v in list(self.frozen):
            c = children.get(v)
            if c is not None and c.proc.poll() is None:
                c.proc.send_signal(signal.SIGCONT)
        self.frozen.clear()
        for i in list(self.attackers):
            f = self.sc.faults[i]
            rec: dict[str, Any] = {
                "event": "fault_action",
                "fault": fault_name(f, i),
                "op": "end_attack",
                "k": None,
                "wall": time.time(),
                "at_close": True,
            }
            rec["sent"] = self._end_attack(i, fault_name(f, i))
            self._record(rec)


KILL_WAIT_S = 5.0  # a SIGKILLed vehicle is gone (its port free again) within this


def drive_faults(
    sc,
    swarm,
    clock: dict[str, Any],
    transport,
    keys,
    folder,
    intr,
    prog,
    spawn_one: Callable[..., Any],
    poll: Callable[..., Any],
) -> dict[str, Any]:
    """Carry out the process faults and adversaries now due; returns the clock message (roster, budget)
    as it now is, put if it changed.  Lockstep: when every live vehicle is held at the budget, the step
    of the next action; real time: at the wall-clock time of its step."""
    pf, children, board = swarm.faults, swarm.children, swarm.board
    roster = clock["roster"]
    rc = RUN_CLOCKS[sc.clock]
    now_due = rc.due(sc, pf, clock, board.min_k, [v for v in roster if children[v].exit is None])
    if now_due is None:
        return clock
    due, walls = now_due
    started: list[int] = []

    def spawn(vid, eta, eta_dot, life, new_roster):
        old = children[vid]
        _wait_gone(old, folder, poll)
        swarm.lives.setdefault(vid, []).append(old)
        board.forget(vid, life)
        i = vid - 1
        eta0, eta_dot0 = initial_states(sc)
        join = {"life": life, "roster": new_roster, **rc.join(clock)}
        children[vid] = spawn_one(
            sc,
            vid,
            eta if eta is not None else eta0[i],
            eta_dot if eta_dot is not None else eta_dot0[i],
            swarm.vehicle_endpoint,
            folder.path,
            folder,
            swarm.placement,
            swarm.env,
            swarm.zygote,
            swarm.access,
            join,
        )
        started.append(vid)
        prog.line(f"vehicle {vid}: a new process (pid {children[vid].proc.pid}), life {life}")

    for a in due:
        roster = pf.act(
            a,
            children=children,
            board=board,
            spawn=spawn,
            stated_wall=None if walls is None else walls + a.k * sc.h_s,
            roster=roster,
        )
        if a.op == "kill":
            prog.line(f"fault {pf.done[-1]['fault']}: vehicle {a.vid} killed (SIGKILL)")

    def wait_ready() -> None:
        for v in started:
            deadline = time.monotonic() + NEW_PROCESS_READY_S
            while not board.ready(v) and children[v].proc.poll() is None and intr.signum is None:
                if time.monotonic() > deadline:
                    raise RunError(
                        f"vehicle {v}'s new process was not ready after {NEW_PROCESS_READY_S:.0f} s "
                        f"(see {children[v].log})"
                    )
                time.sleep(0.02)

    clock = rc.after_faults(sc, pf, clock, roster, wait_ready)
    transport.put(keys.clock, json.dumps(clock).encode())
    return clock


def _wait_gone(c, folder, poll) -> None:
    """A killed vehicle process gone (its port and files free) before a new one is started."""
    deadline = time.monotonic() + KILL_WAIT_S
    while c.proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    poll(folder, {c.vid: c})  # (its exit reported: the new process takes its place in ``children``)


SUPERVISOR_NICE = -10  # real time with process faults: the supervising thread's niceness, if allowed


def raise_own_priority() -> bool:
    """The supervising thread (not the router's threads) ahead of the vehicles when it wakes, so a process
    fault happens when stated on a loaded machine; it sleeps otherwise.  False where not permitted."""
    import threading

    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), SUPERVISOR_NICE)
        return True
    except (OSError, AttributeError):
        return False

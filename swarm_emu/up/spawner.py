"""How the orchestrator starts vehicle processes: forked from a warm fork server (``swarm_emu.up.zygote``),
or, with ``SWARM_EMU_SPAWN=exec`` or if the fork server cannot start, each by its own interpreter.

Either way a vehicle is its own OS process with its own session, pid and log; ``Forked`` answers as
much of ``subprocess.Popen`` as the orchestrator uses (pid, poll, send_signal).
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import BinaryIO

__all__ = [
    "Zygote",
    "Forked",
    "use_zygote",
    "warm_kernels",
    "WARMED",
    "fork_server_env",
    "die_with_parent",
    "prestart",
    "take_prestarted",
    "discard_prestarted",
]

PR_SET_PDEATHSIG = 1


# the modules whose compiled kernels a vehicle calls, each with KERNELS (their names) and warm_up(); the
# fork server warms the same (swarm_emu.up.zygote).  Left out, a vehicle compiles its own copy: sixty
# vehicles of a lossy link doing so at once on a cold cache were not ready after 60 s.
WARMED = ("vehicle.kernels", "vehicle.framing", "vehicle.rxlink", "link.udp_batch")


def warm_kernels() -> None:
    """Compile the compiled kernels once, here, unless numba's cache already holds them: the vehicle
    processes then load them from the cache instead of each compiling."""
    import importlib

    for name in WARMED:
        module = importlib.import_module(name)
        if not kernel_cache_is_warm(str(module.__file__), module.KERNELS):
            module.warm_up()


def kernel_cache_is_warm(source: str, names: tuple[str, ...]) -> bool:
    """Whether numba's on-disk cache holds every kernel of ``source`` and is newer than it (then a new
    process only loads them instead of compiling)."""
    folder = Path(source).resolve().parent / "__pycache__"
    source_mtime = Path(source).stat().st_mtime
    for n in names:
        index = list(folder.glob(f"{Path(source).stem}.{n}-*.nbi"))
        if not index or max(f.stat().st_mtime for f in index) < source_mtime:  # none, or older than the source
            return False
    return True


def use_zygote() -> bool:
    return os.environ.get("SWARM_EMU_SPAWN", "fork") != "exec"


def fork_server_env() -> dict[str, str]:
    """The fork server's environment: this process's, tied to it.  What a scenario adds for its vehicles
    (their Zenoh runtime: up.children.spawn_env) goes with each spawn request, so one server started
    before the scenario is read serves any."""
    # OPENBLAS_NUM_THREADS: no BLAS thread pool in a process that forks (nor do vehicles need one)
    return dict(os.environ, SWARM_EMU_PARENT_PID=str(os.getpid()), PYTHONUNBUFFERED="1", OPENBLAS_NUM_THREADS="1")


def die_with_parent() -> None:
    """This process gets SIGKILL when its parent ends (PR_SET_PDEATHSIG); exit 4 at once if the parent
    named by SWARM_EMU_PARENT_PID is gone already."""
    import ctypes

    parent = os.environ.get("SWARM_EMU_PARENT_PID")
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the orchestrator's process group still ends us
        pass
    if parent and os.getppid() != int(parent):  # the parent died before prctl took effect
        sys.exit(4)


_EARLY: list["Zygote"] = []  # the fork server prestart started, until the orchestrator takes it


def prestart(argv: list[str]) -> None:
    """First thing in ``swarm-emu up`` (``swarm_emu.__main__``), before the command's own imports and the
    scenario: start the fork server, so its ~1 s of warming up begins ~0.25 s sooner (it was what a
    lockstep run waited for before its first step).  Not for ``--help`` nor across hosts (each host
    starts its own); ``take_prestarted`` hands it over, ``discard_prestarted`` ends it if unused."""
    if not argv or argv[0] != "up" or not use_zygote():
        return
    if any(a in ("-h", "--help") or a.startswith("--scheduler") for a in argv[1:]):
        return
    try:
        _EARLY.append(Zygote(fork_server_env(), None))
    except OSError:  # (the orchestrator starts one later, or execs the vehicles)
        pass


def take_prestarted() -> "Zygote | None":
    return _EARLY.pop() if _EARLY else None


def discard_prestarted() -> None:
    """End a prestarted fork server nobody took (the command failed first): it holds no vehicle."""
    while _EARLY:
        z = _EARLY.pop()
        z.proc.kill()
        z.close()


class Forked:
    """A vehicle forked by the zygote."""

    def __init__(self, zygote: "Zygote", pid: int):
        self._zygote, self.pid = zygote, pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            self.returncode = self._zygote.exit_of(self.pid)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass


class Zygote:
    """The fork server, started at once (it warms up while the router comes up).  Its output goes to
    ``log``, or, started before there is a run folder (``log`` None), is held until ``attach``."""

    def __init__(self, env: dict[str, str], log: Path | None, cpus: set[int] | None = None):
        self._log: BinaryIO | None = None
        self._held: list[bytes] = []  # what it wrote before it had a log
        self._log_lock = threading.Lock()
        # -P: never import from where the user stands (a folder holding a link/ or vehicle/ of its own)
        self.proc = subprocess.Popen(
            [sys.executable, "-P", "-m", "swarm_emu.up.zygote"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=env,
            start_new_session=True,
        )
        assert self.proc.stdin is not None and self.proc.stdout is not None and self.proc.stderr is not None
        self._to, self._from = self.proc.stdin, self.proc.stdout
        self._exits: dict[int, int] = {}
        self._pids: queue.SimpleQueue = queue.SimpleQueue()
        self._ready = threading.Event()
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, name="zygote-reader", daemon=True)
        self._reader.start()
        self._copier = threading.Thread(target=self._copy_log, args=(self.proc.stderr,), name="zygote-log", daemon=True)
        self._copier.start()
        if log is not None:
            self.attach(log, cpus)

    def attach(self, log: Path, cpus: set[int] | None = None) -> None:
        """Its output from the start into ``log``, and from now on; ``cpus``: the CPUs it may run on
        (it warms up on every CPU we have, not only the one the orchestrator's thread is pinned to)."""
        with self._log_lock:
            if self._log is None:
                self._log = open(log, "wb")  # noqa: SIM115 - open for the server's life, closed in close()
                self._log.write(b"".join(self._held))
                self._log.flush()
                self._held = []
        if cpus:
            try:
                os.sched_setaffinity(self.proc.pid, cpus)
            except OSError:
                pass

    def _copy_log(self, pipe) -> None:
        for chunk in iter(lambda: pipe.read1(65536), b""):
            with self._log_lock:
                if self._log is None:
                    self._held.append(chunk)
                else:
                    self._log.write(chunk)
                    self._log.flush()

    def _read(self) -> None:
        for line in self._from:
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            if msg.get("ready"):
                self._ready.set()
            elif "pid" in msg:
                self._pids.put((int(msg["vid"]), int(msg["pid"])))
            elif "exit" in msg:
                with self._lock:
                    self._exits[int(msg["exit"])] = int(msg["status"])
        self._pids.put(None)  # the server is gone
        self._ready.set()  # (wait_ready then tells it from a ready one: the process has ended)

    def wait_ready(self, timeout_s: float) -> bool:
        if not self._ready.wait(timeout_s):
            return False
        if self._reader.is_alive():
            return True
        self.proc.wait()  # it ended before being ready
        return False

    def spawn(
        self, vid: int, config: Path, log: Path, cpu: int | None, auth: str | None = None, env: dict | None = None
    ) -> Forked:
        """Vehicle ``vid`` forked; ``auth`` (its credentials) goes through the server's pipe, not a file;
        ``env``: set in the vehicle's environment (the server's own is fork_server_env)."""
        msg = {"spawn": vid, "config": str(config), "log": str(log), "cpu": cpu, "auth": auth, "env": env or {}}
        self._to.write((json.dumps(msg) + "\n").encode())
        self._to.flush()
        got = self._pids.get(timeout=30)
        if got is None or got[0] != vid:
            raise OSError(f"the fork server did not start vehicle {vid}")
        return Forked(self, got[1])

    def exit_of(self, pid: int) -> int | None:
        with self._lock:
            code = self._exits.get(pid)
        if code is None and self.proc.poll() is not None and not self._reader.is_alive():
            # the server is gone and never reported it: its vehicles died with it (PR_SET_PDEATHSIG)
            return -signal.SIGKILL
        return code

    def close(self, timeout_s: float = 5.0) -> None:
        """No more vehicles: the server reports those still ending, then exits."""
        try:
            self._to.close()
        except OSError:
            pass
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(timeout=2.0)
        self._copier.join(timeout=2.0)
        with self._log_lock:
            if self._log is not None:
                self._log.close()

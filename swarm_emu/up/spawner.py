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

__all__ = ["Zygote", "Forked", "use_zygote", "warm_kernels", "WARMED"]


# the modules whose compiled kernels a vehicle calls, each with KERNELS (their names) and warm_up(); the
# fork server warms the same (swarm_emu.up.zygote).  Left out, a vehicle compiles its own copy: sixty
# vehicles of a lossy link doing so at once on a cold cache were not ready after 60 s.
WARMED = ("vehicle.kernels", "vehicle.framing", "vehicle.rxlink")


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
    """The fork server, started at once (it warms up while the router comes up)."""

    def __init__(self, env: dict[str, str], log: Path, cpus: set[int] | None = None):
        self._log = open(log, "wb")  # noqa: SIM115 - open for the server's life, closed in close()
        # -P: never import from where the user stands (a folder holding a link/ or vehicle/ of its own)
        self.proc = subprocess.Popen(
            [sys.executable, "-P", "-m", "swarm_emu.up.zygote"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._log,
            env=env,
            start_new_session=True,
        )
        assert self.proc.stdin is not None and self.proc.stdout is not None  # (both PIPE)
        self._to, self._from = self.proc.stdin, self.proc.stdout
        if cpus:  # it warms up on every CPU we have, not only the one this thread is pinned to
            try:
                os.sched_setaffinity(self.proc.pid, cpus)
            except OSError:
                pass
        self._exits: dict[int, int] = {}
        self._pids: queue.SimpleQueue = queue.SimpleQueue()
        self._ready = threading.Event()
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, name="zygote-reader", daemon=True)
        self._reader.start()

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

    def spawn(self, vid: int, config: Path, log: Path, cpu: int | None, auth: str | None = None) -> Forked:
        """Vehicle ``vid`` forked; ``auth`` (its credentials) goes through the server's pipe, not a file."""
        msg = {"spawn": vid, "config": str(config), "log": str(log), "cpu": cpu, "auth": auth}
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
        self._log.close()

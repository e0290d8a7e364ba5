"""One host of a swarm spread over several machines (``swarm-emu up --scheduler``): the long-running
Dask task that the orchestrator places on a worker (``swarm_emu.up.hosts``; docs/hosts.md).

    router    a Zenoh router on this host's loopback (a free port), joined to the orchestrator's core
              router with this host's credentials; it authenticates this host's vehicles, each with its
              own (a dictionary file in a private folder, removed with the task)
    vehicles  one process each, forked from a fork server of this host's (``swarm_emu.up.zygote``; an
              interpreter each if it cannot start), in a session of its own, tied to its parent
              (PR_SET_PDEATHSIG) and so to this process: a worker that dies takes them along
    status    every STATUS_EVERY_S on swarm/<run>/hosts/<host>/status: each vehicle's pid and exit
    signals   swarm/<run>/hosts/<host>/signal: {"vid", "signal"} (the orchestrator's stop sequence)
    clock     a queryable on swarm/<run>/hosts/<host>/clock, answering with this host's wall clock when
              the query came and when the answer left (NTP's t1 and t2).  The orchestrator asks every
              second while it runs: asked nothing for ORPHAN_S, the host ends its vehicles (the
              orchestrator was killed; nobody will say stop) and its worker is free again
    records   every STREAM_EVERY_S what the vehicles' files grew by, on swarm/<run>/hosts/<host>/files
              (``chunk``): a host that is lost leaves what it had recorded until then; and once every
              vehicle has ended, each file whole, as the task's result.  The orchestrator writes both
              into the one run folder

Only the run's own sessions reach these keys: the core authenticates every session and the tools'
gate lets no tool put or query under ``hosts/``.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

__all__ = ["run_host", "host_keys", "STATUS_EVERY_S"]

STATUS_EVERY_S = 0.25  # how often a host says how its vehicles are
ORPHAN_S = 10.0  # the orchestrator asks for this host's clock every second; silent this long, it is gone
STREAM_EVERY_S = 1.0  # how often it sends what its vehicles' files grew by
CHUNK_BYTES = 128 * 1024  # at most this much of a file a message (the routers take 256 KB)
LOOP_S = 0.02  # how often it looks at them and at the orchestrator's signals
MAX_FILE_BYTES = 1 << 30  # what one host returns at most (its vehicles' records), past which it says so


@functools.cache
def loaded_version() -> str:
    """The code this worker imported, as of its first task (Dask imports this module for it; a worker keeps
    what it imported until it is restarted, whatever is installed since)."""
    from swarm_emu import code_version

    return code_version()


def host_keys(run: str, host: str) -> dict[str, str]:
    base = f"swarm/{run}/hosts/{host}"
    return {"status": f"{base}/status", "signal": f"{base}/signal", "clock": f"{base}/clock", "files": f"{base}/files"}


def chunk(rel: str, offset: int, data: bytes) -> bytes:
    """One piece of a file: its path relative to the run folder, NUL, its offset (8 bytes, little-endian), bytes."""
    return rel.encode() + b"\0" + offset.to_bytes(8, "little") + data


def unchunk(msg: bytes) -> tuple[str, int, bytes]:
    """(path, offset, bytes) of a ``chunk``; ValueError if it is not one."""
    head, sep, rest = msg.partition(b"\0")
    if not sep or len(rest) < 8:
        raise ValueError("not a chunk")
    return head.decode(), int.from_bytes(rest[:8], "little"), rest[8:]


class _Streamer:
    """What each file of ``folder`` grew by since the last call, as chunks."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.sent: dict[Path, int] = {}

    def chunks(self) -> list[bytes]:
        out = []
        for p in sorted(self.folder.rglob("*")):
            if not p.is_file() or p.is_symlink() or p.suffix == ".json":
                continue
            rel, at = p.relative_to(self.folder).as_posix(), self.sent.get(p, 0)
            try:
                with open(p, "rb") as f:
                    f.seek(at)
                    data = f.read()
            except OSError:
                continue
            for i in range(0, len(data), CHUNK_BYTES):
                out.append(chunk(rel, at + i, data[i : i + CHUNK_BYTES]))
            self.sent[p] = at + len(data)
        return out


def _private_file(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)


def _answer_clock(queryable: Any, stop: threading.Event, asked: list[float]) -> None:
    """t1 as the query is taken, t2 as the answer leaves: this host's wall clock (time.time()); ``asked``
    holds when the orchestrator last asked (monotonic): it asks every second while it runs."""
    while not stop.is_set():
        try:
            query = queryable.recv()
        except Exception:  # noqa: BLE001 - undeclared at the end: the channel is closed
            return
        t1 = time.time()
        asked[0] = time.monotonic()
        try:
            with query:  # (its end said at once: the querier waits for it)
                query.reply(query.key_expr, json.dumps({"t1": t1, "t2": time.time()}).encode())
        except Exception:  # noqa: BLE001 - the querier gone: nothing to answer
            pass


def run_host(spec: dict[str, Any]) -> dict[str, Any]:
    """Run this host's vehicles until each has ended; returns {"host", "files": {relative path: bytes},
    "exits": {vid: status}, "router"}.  ``spec``: run, host, core (the core router's endpoint), user and
    password (this host's on the core; None when insecure), vehicles {vid: {"cfg", "auth"}}, deadline_s."""
    from link.endpoint import free_port
    from link.zenoh_transport import ZenohTransport, close_session, open_router
    from swarm_emu.up.access import AUTH_ENV
    from swarm_emu.up.spawner import Zygote
    from swarm_emu.up.tls import connect_config

    run, host = spec["run"], spec["host"]
    if spec.get("version") not in (None, loaded_version()):
        raise RuntimeError(
            f"host {host} runs swarm-emu {loaded_version()}, the orchestrator {spec['version']}: install "
            "the same on every host and restart its worker"
        )
    keys = host_keys(run, host)
    work = Path(tempfile.mkdtemp(prefix=f"swarm-emu-{run}-{host}-"))  # 0700
    folder = work / "run"
    (folder / "vehicles").mkdir(parents=True)
    procs: dict[int, Any] = {}  # subprocess.Popen or spawner.Forked
    exits: dict[int, int | None] = {}
    closers: list[Any] = []
    stop = threading.Event()
    listen = f"tcp/127.0.0.1:{free_port()}"
    zygote: Zygote | None = None
    try:
        env = dict(os.environ, SWARM_EMU_PARENT_PID=str(os.getpid()), PYTHONUNBUFFERED="1", OPENBLAS_NUM_THREADS="1")
        env.pop(AUTH_ENV, None)
        zygote = Zygote(env, folder / "vehicles" / "zygote.log")  # (it warms up while the router comes up)
        extra: dict[str, Any] = {"connect/endpoints": [spec["core"]]}
        if spec.get("tls_ca"):  # the core speaks TLS under the run's own authority: reach it and no other
            extra.update(connect_config(spec["tls_ca"]))
        if spec.get("user"):
            users = "".join(
                f"{v['auth'].partition(':')[0]}:{v['auth'].partition(':')[2]}\n" for v in spec["vehicles"].values()
            )
            _private_file(work / "users.txt", users)
            extra["transport/auth/usrpwd"] = {
                "user": spec["user"],
                "password": spec["password"],
                "dictionary_file": str(work / "users.txt"),
            }
        router = open_router(listen, extra=extra)
        closers.append(lambda: close_session(router))  # (a close Zenoh gave up on: done with all the same)
        transport = ZenohTransport(session=router)
        closers.append(transport.close)
        signals = transport.subscribe_polled(keys["signal"], 64)
        queryable = router.declare_queryable(keys["clock"])  # (a Rust channel: no Python on the router's threads)
        closers.append(queryable.undeclare)
        asked = [0.0]
        threading.Thread(target=_answer_clock, args=(queryable, stop, asked), name="host-clock", daemon=True).start()
        if not zygote.wait_ready(60.0):
            zygote.close()
            zygote = None
        for vid_s, v in sorted(spec["vehicles"].items(), key=lambda kv: int(kv[0])):
            vid = int(vid_s)
            cfg = dict(v["cfg"], endpoint=listen, folder=str(folder), host=host)
            cfg_path = folder / "vehicles" / f"{vid}.json"
            cfg_path.write_text(json.dumps(cfg))
            log = folder / "vehicles" / f"{vid}.log"
            if zygote is not None:
                procs[vid] = zygote.spawn(vid, cfg_path, log, None, v.get("auth"))
            else:
                with open(log, "wb") as logf:
                    procs[vid] = subprocess.Popen(
                        [sys.executable, "-P", "-m", "swarm_emu.up.vehicle_main", str(cfg_path)],
                        stdout=logf,
                        stderr=subprocess.STDOUT,
                        stdin=subprocess.DEVNULL,
                        start_new_session=True,
                        env={**env, AUTH_ENV: v["auth"]} if v.get("auth") else env,
                    )
            exits[vid] = None
        deadline = time.monotonic() + float(spec["deadline_s"])
        last_status = last_stream = 0.0
        streamer = _Streamer(folder)
        while True:
            for vid, p in procs.items():
                if exits[vid] is None:
                    exits[vid] = p.poll()
            for _, data in signals.poll():
                _apply_signal(data, procs, exits)
            now = time.monotonic()
            done = all(e is not None for e in exits.values())
            if done or now - last_status >= STATUS_EVERY_S:
                transport.put(
                    keys["status"],
                    json.dumps(
                        {
                            "host": host,
                            "router": listen,
                            "t": time.time(),
                            "done": done,
                            "vehicles": {str(v): {"pid": procs[v].pid, "exit": exits[v]} for v in procs},
                        }
                    ).encode(),
                )
                last_status = now
            if now - last_stream >= STREAM_EVERY_S:
                for c in streamer.chunks():
                    transport.put(keys["files"], c)
                last_stream = now
            if done:
                break
            orphaned = asked[0] and now - asked[0] > ORPHAN_S  # (its process killed: nobody will say stop)
            if now > deadline or orphaned:  # the orchestrator is gone and never said stop: end what is ours
                for p in procs.values():
                    if p.poll() is None:
                        p.send_signal(signal.SIGKILL)
            time.sleep(LOOP_S)
        if zygote is not None:  # (its log complete before the files are read)
            zygote.close()
            zygote = None
        return {"host": host, "router": listen, "exits": {str(v): e for v, e in exits.items()}, "files": _files(folder)}
    finally:
        stop.set()
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGKILL)
        if zygote is not None:
            zygote.close()
        for p in procs.values():
            if isinstance(p, subprocess.Popen):
                p.wait()
        for close in reversed(closers):
            try:
                close()
            except Exception:  # noqa: BLE001 - closing: the rest still closes
                pass
        shutil.rmtree(work, ignore_errors=True)


def _apply_signal(data: bytes, procs: dict[int, Any], exits: dict[int, int | None]) -> None:
    """The orchestrator's SIGTERM or SIGKILL to one of this host's vehicles; anything else is ignored."""
    try:
        msg = json.loads(data)
        vid, sig = int(msg["vid"]), int(msg["signal"])
    except (ValueError, KeyError, TypeError):
        return
    p = procs.get(vid)
    if p is None or exits.get(vid) is not None or sig not in (signal.SIGTERM, signal.SIGKILL):
        return
    try:
        p.send_signal(sig)
    except ProcessLookupError:
        pass


def _files(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` by its path relative to it (the vehicles' records and logs)."""
    out: dict[str, bytes] = {}
    total = 0
    for p in sorted(folder.rglob("*")):
        if p.is_file() and not p.is_symlink():
            data = p.read_bytes()
            total += len(data)
            if total > MAX_FILE_BYTES:
                raise RuntimeError(
                    f"this host's records are over {MAX_FILE_BYTES >> 20} MB; run fewer vehicles a host, or shorter"
                )
            out[p.relative_to(folder).as_posix()] = data
    return out

"""One swarm across several hosts (``swarm-emu up --scheduler ADDRESS``): the orchestrator's side
(docs/hosts.md).  The host's side is ``swarm_emu.up.hostagent``.

    plan      the Dask cluster's workers are the hosts; the scenario's ``placement`` puts vehicles where
              it says, the rest are dealt to them in id order, ``--per-host`` each, or as many as a worker's
              ``vehicles`` resource, or as evenly as they go; the plan is in endpoints.json and the summary
    start     one long-running task a host (``hostagent.run_host``), pinned to its worker: a Zenoh router
              there, joined to the core router (which listens on the address this machine reaches the
              scheduler from, authenticated), and that host's vehicles
    supervise each host says every STATUS_EVERY_S how its vehicles are; ``RemoteProc`` answers the
              orchestrator's poll and signals from that, as ``subprocess.Popen`` would.  A host silent for
              HOST_SILENT_S (its worker killed, its network gone) is lost: an event naming it and the
              vehicles it took, which leave the roster; the rest go on
    clock     real time needs one timebase: each host's wall-clock offset to this one, NTP-style over a
              Zenoh query every SYNC_EVERY_S (offset of the quickest of the last SYNC_KEEP answers, and
              half its round trip as the uncertainty).  The clock message carries each host's offset, and
              its vehicles start from the origin in their own clock; an offset that moves by more than a
              period is an event
    collect   each host's records stream in as they grow (every second), and at the end come back whole
              (the task's result) into the one run folder, which then reads as a one-host run's, plus
              ``hosts`` in the summary; a lost host leaves what it had recorded until then
"""

from __future__ import annotations

import json
import logging
import math
import re
import socket
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any, Callable

from swarm_emu.errors import InputError, RunError, ScenarioError
from swarm_emu.up.hostagent import STATUS_EVERY_S, host_keys, run_host, unchunk
from swarm_emu.up.runclock import RUN_CLOCKS

__all__ = ["Hosts", "RemoteProc", "HostPlan", "plan_hosts", "check_across_hosts", "check_scheduler", "local_address"]

log = logging.getLogger(__name__)

HOST_SILENT_S = 5.0  # a host that says nothing for this long is lost (it says something every 0.25 s)
SYNC_EVERY_S = 1.0  # how often each host's clock offset is measured
SYNC_KEEP = 8  # the offset of the quickest of this many last answers is the estimate
SYNC_FIRST = 6  # answers each host gives before the swarm starts
COLLECT_TIMEOUT_S = 60.0  # for each host's records, once its vehicles have ended
CONNECT_TIMEOUT_S = 10.0

_SCHEDULER = re.compile(r"^(tcp|tls)://([^\s/:]+|\[[0-9A-Fa-f:]+\]):(\d{1,5})$")


def check_scheduler(address: str) -> str:
    if not _SCHEDULER.match(address or ""):
        raise InputError(
            f"--scheduler {address}: is not a Dask scheduler address; valid: tcp://HOST:PORT or "
            "tls://HOST:PORT (as `dask scheduler` prints it)"
        )
    return address


def check_across_hosts(sc) -> None:
    """What a swarm over several hosts cannot carry out yet, or ScenarioError naming the key."""
    from swarm_emu.scenario.faultspec import ADVERSARY_FAULTS, PROCESS_FAULTS

    def refuse(path: tuple, value: Any, why: str) -> None:
        raise ScenarioError(
            sc.source,
            path,
            f"{why}; across hosts (--scheduler) a swarm runs over Zenoh with link and vehicle faults (docs/hosts.md)",
            value=value,
            has_value=True,
        )

    if sc.transport != "zenoh":
        refuse(("transport",), str(sc.transport), "its frames go over UDP ports of one machine")
    for i, f in enumerate(sc.faults):
        kind = f.__struct_config__.tag
        if kind in PROCESS_FAULTS + ADVERSARY_FAULTS:
            refuse(("faults", i, "type"), kind, "is carried out on the processes of one host")
    if sc.vehicles.external:
        refuse(("vehicles", "external"), "...", "real vehicles are on the orchestrator's lines")
    if sc.link.external is not None:
        refuse(("link", "external"), "...", "a comms stack under test is on the orchestrator's host")
    if sc.mavlink.gcs_addr is not None:
        log.info(
            "across hosts each vehicle's ground-station link is on its own host: udpout:%s:%s there "
            "(--gcs none: no ground-station link)",
            *sc.mavlink.gcs_addr,
        )


def local_address(scheduler: str) -> str:
    """The address of this machine on the way to the scheduler (where the hosts can reach us)."""
    m = _SCHEDULER.match(scheduler)
    assert m is not None
    host, port = m.group(2).strip("[]"), int(m.group(3))
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_DGRAM) as s:
        s.connect((host, port))  # (no datagram is sent: the kernel only picks the route)
        return s.getsockname()[0]


@dataclass
class HostPlan:
    name: str
    worker: str  # the Dask worker's address
    vehicles: list[int]


def plan_hosts(
    workers: dict[str, dict[str, Any]],
    ids: list[int],
    per_host: int | None,
    placement: dict[str, list[int]] | None = None,
) -> list[HostPlan]:
    """Which host runs which vehicle.  The hosts are the workers, in order of name (a worker's --name, else
    its address, made a key-safe word).  ``placement``'s vehicles go where it says; the rest are dealt in
    id order to the hosts in turn, each up to ``per_host``, else the ``vehicles`` resource its worker
    declares (``dask worker --resources vehicles=N``), else as evenly as they go.  A host with none runs
    nothing."""
    if not workers:
        raise RunError(
            "the Dask cluster has no worker: start one on each host with `dask worker ADDRESS` (docs/hosts.md)"
        )
    if per_host is not None and per_host < 1:
        raise InputError(f"--per-host {per_host}: must be >= 1")
    addrs = sorted(workers, key=lambda a: (str(workers[a].get("name") or ""), a))
    names, taken = [], set()
    for i, a in enumerate(addrs):
        given = str(workers[a].get("name") or "")
        base = re.sub(r"[^A-Za-z0-9_-]+", "-", given if given and "://" not in given else a.split("://")[-1])
        base = base.strip("-") or f"host{i + 1}"
        name, n = base, 2
        while name in taken:
            name, n = f"{base}-{n}", n + 1
        taken.add(name)
        names.append(name)
    even = math.ceil(len(ids) / len(addrs))
    room = [per_host or int((workers[a].get("resources") or {}).get("vehicles", 0)) or even for a in addrs]
    chosen: dict[str, list[int]] = {n: [] for n in names}
    for host, placed in (placement or {}).items():
        if host not in chosen:
            raise RunError(
                f"placement.{host}: no worker of the cluster is named {host}; its workers: "
                f"{', '.join(names)} (name them with `dask worker ... --name NAME`)"
            )
        chosen[host] = sorted(placed)
    rest = [v for v in ids if not any(v in c for c in chosen.values())]
    for name, cap in zip(names, room):
        while rest and len(chosen[name]) < cap:
            chosen[name].append(rest.pop(0))
    if rest:
        how = f"at --per-host {per_host}" if per_host else "with the room their workers declare"
        raise RunError(
            f"{len(ids)} vehicles do not fit the cluster's {len(addrs)} workers {how}: vehicles {rest} "
            f"are left over (workers: {', '.join(addrs)})"
        )
    return [HostPlan(n, a, sorted(chosen[n])) for n, a in zip(names, addrs) if chosen[n]]


class RemoteProc:
    """A vehicle process on another host, as the orchestrator's supervision sees it (``pid``, ``poll``,
    ``send_signal``, as ``subprocess.Popen``), from what its host says."""

    def __init__(self, hosts: "Hosts", host: str, vid: int):
        self._hosts, self.host, self.vid = hosts, host, vid
        self.pid: int | None = None
        self.returncode: int | None = None
        self.cause: str | None = None  # what took it, when its host was lost

    def poll(self) -> int | None:
        self._hosts.pump()
        return self.returncode

    def send_signal(self, sig: int) -> None:
        self._hosts.signal(self.host, self.vid, int(sig))


@dataclass
class _Host:
    plan: HostPlan
    future: Any = None
    keys: dict[str, str] = field(default_factory=dict)
    heard_at: float | None = None  # monotonic time of its last status
    router: str | None = None
    lost: bool = False
    done: bool = False
    samples: list[tuple[float, float]] = field(default_factory=list)  # (round trip s, offset s)
    first_offset_s: float | None = None
    drifted: bool = False
    files: int = 0
    bytes: int = 0


class Hosts:
    """The hosts of one run: their tasks, statuses, clocks and records."""

    def __init__(
        self, scheduler: str, sc, per_host: int | None, event: Callable[..., None], say: Callable[[str], None]
    ):
        from distributed import Client

        self.sc, self.event, self.say = sc, event, say
        self.procs: dict[int, RemoteProc] = {}
        self.hosts: dict[str, _Host] = {}
        self._status = self._files = None
        self._streamed: dict[Path, int] = {}  # each file's bytes written in order from its host's chunks
        self.path: Path | None = None
        self._transport = None
        self._sync: threading.Thread | None = None
        self._stop = threading.Event()
        self._last_pump = 0.0
        self._lock = threading.Lock()
        try:
            self.client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S:g}s")
        except (OSError, TimeoutError) as e:
            raise RunError(
                f"--scheduler {scheduler}: cannot reach it ({e}); start one with `dask scheduler` and "
                "a worker on each host with `dask worker ADDRESS` (docs/hosts.md)"
            ) from None
        try:
            self.workers = self.client.scheduler_info().get("workers", {})
            self.plans = plan_hosts(self.workers, sc.ids, per_host, sc.placement)
        except BaseException:
            self.client.close()
            raise

    # -- start ----------------------------------------------------------------------------------------
    def start(
        self, transport, router, core_endpoint: str, access, configs: dict[int, dict[str, Any]], path: Path
    ) -> None:
        """Submit each host's task; ``configs``: each vehicle's child configuration; ``path``: the run folder."""
        self._transport, self._router, self.path = transport, router, path
        self._status = transport.subscribe_polled(f"swarm/{self.sc.name}/hosts/*/status", 256)
        self._files = transport.subscribe_polled(f"swarm/{self.sc.name}/hosts/*/files", 4096)
        deadline_s = self.sc.duration_s * RUN_CLOCKS[self.sc.clock].wall_factor + 120
        token = uuid.uuid4().hex[:8]
        from swarm_emu import code_version

        version = code_version()
        for p in self.plans:
            h = self.hosts[p.name] = _Host(p, keys=host_keys(self.sc.name, p.name))
            user, password = access.host_auth(p.name) if access is not None and access.secure else (None, None)
            spec = {
                "run": self.sc.name,
                "host": p.name,
                "core": core_endpoint,
                "user": user,
                "password": password,
                "deadline_s": deadline_s,
                "version": version,
                "tls_ca": access.tls.ca_b64 if access is not None and access.tls is not None else None,
                "vehicles": {
                    str(v): {"cfg": configs[v], "auth": access.vehicle_auth(v) if access else None} for v in p.vehicles
                },
            }
            h.future = self.client.submit(
                run_host,
                spec,
                workers=[p.worker],
                allow_other_workers=False,
                pure=False,
                retries=0,
                key=f"swarm-emu-host-{self.sc.name}-{p.name}-{token}",
            )
            for v in p.vehicles:
                self.procs[v] = RemoteProc(self, p.name, v)
            self.event("host_started", host=p.name, worker=p.worker, vehicles=p.vehicles)
        self._sync = threading.Thread(target=self._sync_loop, name="host-clocks", daemon=True)
        self._sync.start()

    # -- supervise ------------------------------------------------------------------------------------
    def pump(self) -> None:
        """What the hosts said since the last look, and which of them fell silent."""
        now = time.monotonic()
        if now - self._last_pump < STATUS_EVERY_S / 5 or self._status is None:
            return
        self._last_pump = now
        for _, data in self._status.poll():
            try:
                msg = json.loads(data)
                h = self.hosts[str(msg["host"])]
            except (ValueError, KeyError, TypeError):
                continue
            if h.lost:
                continue
            h.heard_at, h.router, h.done = now, msg.get("router"), bool(msg.get("done"))
            for v, st in (msg.get("vehicles") or {}).items():
                proc = self.procs.get(int(v))
                if proc is not None and proc.host == h.plan.name:
                    proc.pid = st.get("pid")
                    if proc.returncode is None and st.get("exit") is not None:
                        proc.returncode = int(st["exit"])
        self._write_chunks()
        for h in self.hosts.values():
            if h.lost or h.done:
                continue
            failed = h.future is not None and h.future.status in ("error", "cancelled")
            silent = h.heard_at is not None and now - h.heard_at > HOST_SILENT_S
            if failed or silent:
                self._lose(h, f"its task failed: {_why(h.future)}" if failed else f"silent for {HOST_SILENT_S:g} s")

    def _write_chunks(self) -> None:
        """What the hosts' files grew by, each piece written only where its file ends so far (a piece
        lost on the way leaves the file whole up to it, never a hole)."""
        if self._files is None or self.path is None:
            return
        for key, data in self._files.poll():
            h = self.hosts.get(key.split("/")[-2])
            try:
                rel, offset, piece = unchunk(data)
            except (ValueError, UnicodeDecodeError):
                continue
            dest = _inside(self.path, rel, h.plan.vehicles) if h is not None else None
            if dest is None or self._streamed.get(dest, 0) != offset:
                continue
            dest.parent.mkdir(parents=True, exist_ok=True)
            with open(dest, "r+b" if offset else "wb") as f:
                f.seek(offset)
                f.write(piece)
            self._streamed[dest] = offset + len(piece)

    def _lose(self, h: _Host, why: str) -> None:
        h.lost = True
        took = [v for v in h.plan.vehicles if self.procs[v].returncode is None]
        for v in took:
            self.procs[v].returncode, self.procs[v].cause = -9, f"with host {h.plan.name}"
        self.event("host_lost", host=h.plan.name, worker=h.plan.worker, why=why, vehicles=took)
        self.say(f"host {h.plan.name} ({h.plan.worker}) lost, {why}: it took vehicles {took} with it")

    def waiting_for(self) -> list[str]:
        """The hosts that have said nothing yet (their tasks never started: a worker busy with another?)."""
        self.pump()
        return [h.plan.name for h in self.hosts.values() if h.heard_at is None and not h.lost]

    def signal(self, host: str, vid: int, sig: int) -> None:
        h = self.hosts[host]
        if not h.lost and self._transport is not None:
            self._transport.put(h.keys["signal"], json.dumps({"vid": vid, "signal": sig}).encode())

    # -- clocks ---------------------------------------------------------------------------------------
    def _measure(self, h: _Host) -> None:
        import zenoh

        t0 = time.time()
        # (no consolidation: a consolidated query holds its replies until it ends)
        for reply in self._router.get(h.keys["clock"], timeout=1.0, consolidation=zenoh.ConsolidationMode.NONE):
            t3 = time.time()
            ok = reply.ok
            if ok is None:
                continue
            try:
                msg = json.loads(ok.payload.to_bytes())
                t1, t2 = float(msg["t1"]), float(msg["t2"])
            except (ValueError, KeyError, TypeError):
                continue
            rtt, offset = (t3 - t0) - (t2 - t1), ((t1 - t0) + (t2 - t3)) / 2
            with self._lock:
                h.samples = (h.samples + [(rtt, offset)])[-SYNC_KEEP:]
                best = self._offset(h)
                if h.first_offset_s is None and len(h.samples) >= SYNC_FIRST:
                    h.first_offset_s = best
            if h.first_offset_s is not None and not h.drifted and abs(best - h.first_offset_s) > self.sc.h_s:
                h.drifted = True
                self.event("host_clock_drift", host=h.plan.name, offset_s=best, first_offset_s=h.first_offset_s)

    @staticmethod
    def _offset(h: _Host) -> float:
        return min(h.samples)[1] if h.samples else 0.0

    def _sync_loop(self) -> None:
        while not self._stop.is_set():
            for h in list(self.hosts.values()):
                if not h.lost and not h.done and h.heard_at is not None:
                    try:  # (the hosts take a silence of the orchestrator's queries for its end: keep asking)
                        self._measure(h)
                    except Exception:  # noqa: BLE001 - the session closing at the end, or one lost answer
                        if self._stop.is_set():
                            return
            fast = any(len(h.samples) < SYNC_FIRST for h in self.hosts.values() if not h.lost)
            self._stop.wait(0.05 if fast else SYNC_EVERY_S)

    def offsets_s(self, wait_s: float = 10.0) -> dict[str, float]:
        """Each host's clock minus this one's (s), once each has answered SYNC_FIRST times (or ``wait_s``)."""
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and any(
            len(h.samples) < SYNC_FIRST for h in self.hosts.values() if not h.lost
        ):
            time.sleep(0.02)
        with self._lock:
            return {n: self._offset(h) for n, h in self.hosts.items() if not h.lost}

    # -- collect --------------------------------------------------------------------------------------
    def collect(self, path: Path) -> None:
        """Each host's records into the run folder (``path``), whole, as its vehicles left them; of a lost
        host's, what it had sent until it was lost."""
        self._stop.set()
        self._write_chunks()
        for h in self.hosts.values():
            if h.lost or h.future is None:
                continue
            try:
                result = h.future.result(timeout=COLLECT_TIMEOUT_S)
            except Exception as e:  # noqa: BLE001 - a host's failure is reported, the rest still collected
                self._lose(h, f"its records did not come back ({type(e).__name__}: {e})")
                continue
            for v, code in (result.get("exits") or {}).items():  # (the last word on each, if no status said it)
                proc = self.procs.get(int(v))
                if proc is not None and proc.host == h.plan.name and proc.returncode is None and code is not None:
                    proc.returncode = int(code)
            for rel, data in result["files"].items():
                dest = _inside(path, rel, h.plan.vehicles)
                if dest is None:
                    continue
                dest.parent.mkdir(parents=True, exist_ok=True)
                if dest.suffix == ".json" and dest.parent.name == "vehicles" and dest.stem.isdigit():
                    dest = dest.with_name(f"{dest.stem}.host.json")  # (the orchestrator's config stays as it is)
                dest.write_bytes(data)
                h.files, h.bytes = h.files + 1, h.bytes + len(data)
        self._status = self._files = None  # (the session closes next: nothing more is read from it)

    def summary(self) -> dict[str, Any]:
        out = {}
        with self._lock:
            for n, h in self.hosts.items():
                best = min(h.samples) if h.samples else None
                out[n] = {
                    "worker": h.plan.worker,
                    "vehicles": h.plan.vehicles,
                    "router": h.router,
                    "lost": h.lost,
                    "clock_offset_ms": 1e3 * best[1] if best else None,
                    "clock_uncertainty_ms": 500 * best[0] if best else None,
                    "clock_samples": len(h.samples),
                    "clock_drifted": h.drifted,
                    "files": h.files,
                    "bytes": h.bytes,
                }
        return out

    def describe(self) -> list[dict[str, Any]]:
        return [{"host": p.name, "worker": p.worker, "vehicles": p.vehicles} for p in self.plans]

    def close(self) -> None:
        self._stop.set()
        if self._sync is not None:
            self._sync.join(timeout=3)
        for h in self.hosts.values():
            if h.future is not None and not h.future.done():
                h.future.cancel()
        self.client.close()


_RECORD = re.compile(r"^(vehicles/(\d+)\.[a-z.]+|vehicle-(\d+)\.tlog|vehicles/zygote\.log)$")


def _inside(folder: Path, rel: str, vehicles: list[int]) -> Path | None:
    """``folder / rel`` if ``rel`` names a record of one of ``vehicles`` (or the host's fork server's
    log), else None: the host is ours, but these are bytes that crossed a network."""
    m = _RECORD.match(rel)
    if m is None or int(m.group(2) or m.group(3) or vehicles[0]) not in vehicles:
        return None
    if rel == "vehicles/zygote.log":
        return folder / "vehicles" / f"zygote.{'-'.join(map(str, vehicles))}.log"
    return folder / PurePosixPath(rel)


def _why(future: Any) -> str:
    try:
        e = future.exception(timeout=1)
    except Exception as x:  # noqa: BLE001 - cancelled, or the scheduler gone
        return type(x).__name__
    return f"{type(e).__name__}: {e}" if e is not None else "no reason given"


def start_remote(sc, swarm, path: Path, eta0, eta_dot0, child: Callable[..., Any]) -> None:
    """Each host's task submitted with its vehicles' configurations (also in <run>/vehicles/<id>.json), and
    a ``child(vid, proc, log)`` of the orchestrator's for each vehicle."""
    from swarm_emu.scenario.vehicles import child_config

    configs = {}
    for i, v in enumerate(sc.ids):
        configs[v] = child_config(sc, v, eta0[i], eta_dot0[i], endpoint="", folder="")
        (path / "vehicles" / f"{v}.json").write_text(json.dumps(configs[v]))
    swarm.hosts.start(swarm.transport, swarm.router, swarm.vehicle_endpoint, swarm.access, configs, path)
    for v in sc.ids:
        swarm.children[v] = child(v, swarm.hosts.procs[v], path / "vehicles" / f"{v}.log")

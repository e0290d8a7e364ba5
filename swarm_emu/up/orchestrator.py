"""``swarm-emu up``: one OS process per vehicle over Zenoh, supervised, with a complete run folder.

    router      embedded Zenoh routers: the vehicles' core on a loopback port of its own, the tools' gate on
                tcp/127.0.0.1:<free port> (or --listen), joined (swarm_emu.up.access; one open router with
                --insecure); or --connect to one outside
    children    one process per vehicle (``swarm_emu.up.children``), forked from a warm fork server (``zygote``; or
                ``python -m swarm_emu.up.vehicle_main`` each with SWARM_EMU_SPAWN=exec), each in its own
                session (Ctrl-C reaches only us), pinned to a CPU (``swarm_emu.up.placement``), with
                PR_SET_PDEATHSIG so a SIGKILL of the orchestrator takes them along
    start       every vehicle says ready; the clock message starts them (lockstep: a step budget;
                real time: a common wall-clock origin)
    supervise   a child that dies is reported with its exit status and leaves the roster; the rest go on
    stop        end of duration, Ctrl-C or SIGTERM: stop message, then SIGTERM, then SIGKILL
    close       what the vehicles left gathered and the run closed (swarm_emu.up.collect)

The orchestrator's own Zenoh session is the router itself (embedded) or a client (external).
"""

from __future__ import annotations

import json
import logging
import re
import signal
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from link.endpoint import free_port
from link.transport import Keys, TransportError
from swarm_emu.errors import InputError, RunError
from swarm_emu.results.interrupt import Interrupt
from swarm_emu.results.progress import Progress
from swarm_emu.results.runfolder import FOLDER_MODE, RunFolder, default_run_dir, scenario_folders
from swarm_emu.scenario import MAX_MAVLINK_VEHICLES, Scenario, initial_states
from swarm_emu.scenario.faultspec import check_runnable
from swarm_emu.up import control
from swarm_emu.up.access import Access
from swarm_emu.up.children import (
    POLL_S,
    Child,
    child_env,
    describe_exit,
    poll_children,
    spawn,
    spawn_one,
    stop_all,
)
from swarm_emu.up.collect import close_up_run
from swarm_emu.up.hostcpu import STEAL_NOTABLE_PCT, cpu_between, read_cpu_times
from swarm_emu.up.hosts import Hosts, check_across_hosts, local_address, start_remote
from swarm_emu.up.mavlink_plan import announce_gcs_port, describe, resolve_ports
from swarm_emu.up.placement import Environ, PinnedSelf, Placement, plan, zenoh_runtime_env
from swarm_emu.up.procfaults import ProcessFaults, drive_faults, raise_own_priority
from swarm_emu.up.runclock import RUN_CLOCKS
from swarm_emu.up.spawner import Forked, Zygote, fork_server_env, take_prestarted, use_zygote, warm_kernels
from swarm_emu.up.status import StatusBoard
from swarm_emu.up.stream_plan import announce_load, check_lines, describe_lines
from swarm_emu.up.tls import RunTls

__all__ = ["run_up", "free_port", "check_endpoint"]

log = logging.getLogger(__name__)

READY_TIMEOUT_S = 60.0  # every vehicle ready by then, or the run cannot be carried out
CLOCK_REPEAT_S = 1.0  # the clock message is repeated this often, in case a sample was lost
STATUS_EVERY_S = 0.1  # how often the progress line is redrawn


_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(\d{1,5})$")


def check_endpoint(value: str, flag: str) -> str:
    """A Zenoh endpoint as --connect and --listen take it, or InputError naming the flag."""
    m = _ENDPOINT.match(value or "")
    if not m or not 1 <= int(m.group(3)) <= 65535:
        raise InputError(
            f"{flag} {value!r}: not an endpoint; valid: PROTOCOL/HOST:PORT with PROTOCOL tcp, udp, tls "
            "or quic and PORT 1-65535, e.g. tcp/127.0.0.1:7447"
        )
    return value


def run_up(
    sc: Scenario,
    *,
    out: str | Path | None = None,
    quiet: bool = False,
    plots: bool = True,
    junit: str | Path | None = None,
    connect: str | None = None,
    listen: str | None = None,
    ready_timeout_s: float = READY_TIMEOUT_S,
    pin: bool = True,
    insecure: bool = False,
    force: bool = False,
    out_mode: int = FOLDER_MODE,
    scheduler: str | None = None,
    per_host: int | None = None,
    mcap: bool = True,
) -> dict[str, Any]:
    """Run ``sc`` with one process per vehicle; returns the summary (also in the run folder).
    ``pin``: each vehicle on one CPU, the embedded router on its own (see ``swarm_emu.up.placement``).
    The embedded routers authenticate every session, the vehicles' core and the tools' gate, whose access
    control lets external sessions put where the scenario's access.external_publish says
    (``swarm_emu.up.access``); ``insecure`` keeps one open router.  ``scheduler``: the vehicles on the
    hosts of that Dask cluster, ``per_host`` each (``swarm_emu.up.hosts``)."""
    if sc.count > MAX_MAVLINK_VEHICLES:
        raise RunError(
            f"{sc.source}: vehicles.count {sc.count} is over {MAX_MAVLINK_VEHICLES}, the MAVLink sysids "
            "a swarm can use; run it with `swarm-emu sim` instead"
        )
    check_runnable(sc, "up")
    if scheduler is None and sc.placement:
        log.info(
            "%s: placement is for a swarm across hosts (--scheduler); here every vehicle runs on this host", sc.source
        )
    if scheduler is not None:
        check_across_hosts(sc)
        if connect:
            raise InputError("--connect: across hosts (--scheduler) the orchestrator's own routers join the hosts'")
        pin = False  # (the vehicles are not ours to pin)
    sc, port_lock = resolve_ports(sc)  # (the MAVLink port plan: its base port chosen now, and in scenario.yaml)
    check_lines(sc)  # (a stream swarm link: every device there and free, before anything starts)
    path = Path(out) if out else default_run_dir(sc.name)
    keys = Keys(sc.name)
    eta0, eta_dot0 = initial_states(sc)
    ids = list(range(1, sc.count + 1))
    prog = Progress(f"up {sc.name}", quiet=quiet)
    t_start = time.monotonic()
    if not use_zygote():  # (the fork server warms the kernels itself, once, before it forks)
        warm_kernels()
    placement = plan(ids, embedded_router=not connect) if pin else None
    with (
        RunFolder(path, force=force, protect=scenario_folders(sc), mode=out_mode) as folder,
        Interrupt() as intr,
        PinnedSelf(placement.router_cpu if placement else None) as me,
    ):
        folder.write_scenario(sc)
        # an outside router is its owner's to secure; ours authenticates unless told not to
        stack_keys = ["*/rx"] if sc.link.external is not None and sc.link.external.zenoh else []  # (its deliveries)
        hosts = Hosts(scheduler, sc, per_host, folder.event, prog.line) if scheduler else None
        # the vehicles' router: across hosts on our address toward the scheduler, in TLS (up.tls) unless insecure
        ip = local_address(scheduler) if scheduler else "127.0.0.1"
        tls = RunTls.make(ip) if scheduler and not insecure else None
        access = Access(
            sc.name,
            ids,
            external_publish=list(sc.access.external_publish) + stack_keys,
            tls=tls,
            secure=not insecure and not connect,
            hosts=[p.name for p in hosts.plans] if hosts else [],
        )
        core = f"{'tls' if tls else 'tcp'}/{ip}:{free_port()}"
        endpoint = connect or listen or (core if scheduler and not access.secure else f"tcp/127.0.0.1:{free_port()}")
        # authenticated: the vehicles on a core router of their own, the tools on the gate (swarm_emu.up.access)
        swarm = _Swarm(
            endpoint=endpoint,
            vehicle_endpoint=core if access.secure else endpoint,
            board=StatusBoard(sc, ids),
            access=access,
            faults=ProcessFaults(sc, path, folder),
            placement=placement,
            hosts=hosts,
        )
        with ExitStack() as resources:  # the swarm's resources, each ended in reverse order of acquisition
            if hosts is not None:
                resources.callback(hosts.close)
            if port_lock is not None:
                resources.callback(port_lock.close)
            resources.callback(swarm.faults.close, swarm.children)  # (runs first: frozen ones continued)
            try:
                _bring_up(
                    sc, swarm, resources, folder, placement, me, path, eta0, eta_dot0, connect, listen, ready_timeout_s
                )
            except TransportError as e:
                folder.event("router_failed", error=str(e))
                raise RunError(str(e)) from None
            folder.event(
                "router",
                endpoint=swarm.endpoint,
                embedded=swarm.router is not None,
                vehicles_endpoint=swarm.vehicle_endpoint,
                cpu=placement.router_cpu if placement else None,
            )
            _write_endpoints(path, sc, keys, swarm, placement)
            swarm.gcs_holder = announce_gcs_port(sc, folder.event)
            announce_load(sc, folder.event)  # (a stream swarm link offered more than it carries)
            _wait_ready(folder, swarm.board, swarm.children, intr, ready_timeout_s, prog, hosts)
            startup_s = time.monotonic() - t_start
            roster = [v for v in ids if swarm.children[v].exit is None]
            rc = RUN_CLOCKS[sc.clock]
            clock = rc.start(sc, roster, swarm.faults, hosts.offsets_s if hosts is not None else None)
            swarm.transport.put(keys.clock, json.dumps(clock).encode())
            folder.event(
                "run_start",
                mode="up",
                clock=sc.clock,
                roster=roster,
                startup_s=startup_s,
                start_wall=clock.get("start_wall"),
            )
            if rc.raise_priority(swarm.faults):
                folder.event("supervisor_priority", raised=raise_own_priority())
            cpu_at_start = read_cpu_times()
            outcome = _supervise(
                sc, folder, swarm.transport, keys, swarm.board, swarm.children, clock, intr, prog, swarm
            )
            outcome["host_cpu"] = cpu_between(cpu_at_start, read_cpu_times())
            folder.event("host_cpu", **outcome["host_cpu"])
            if (outcome["host_cpu"]["steal_pct"] or 0.0) > STEAL_NOTABLE_PCT and rc.misses_count:
                prog.line(
                    f"this machine's host took {outcome['host_cpu']['steal_pct']:.1f}% of its CPU time during the "
                    "run (steal): the wall-clock figures are the host's as much as the run's"
                )
        summary = close_up_run(
            sc,
            folder,
            path,
            swarm,
            outcome,
            time.monotonic() - t_start,
            startup_s,
            plots=plots,
            junit=junit,
            quiet=quiet,
            prog=prog,
            mcap=mcap,
        )
    return summary


@dataclass
class _Swarm:
    """What a run of `up` holds while it runs: the router (embedded) or a client session on one outside,
    the fork server, the children and the status board."""

    endpoint: str  # where tools connect (the gate, when authenticated)
    vehicle_endpoint: str  # where the vehicles connect (the core router, when authenticated; else the same)
    board: StatusBoard
    access: Access
    faults: ProcessFaults  # the scenario's process faults and adversaries
    gate: Any = None  # the tools' router (authenticated runs: swarm_emu.up.access)
    gcs_holder: dict[str, Any] | None = None  # who listened on the ground station's port at the start
    router: Any = None
    transport: Any = None
    zygote: Zygote | None = None
    children: dict[int, Child] = field(default_factory=dict)
    external_credentials: Path | None = None  # the file of the external sessions' credentials (0600)
    zygote_exit: int | None = None  # the fork server's exit status, if it died mid-run
    requests: Any = None  # what tools ask (swarm_emu.up.control)
    lives: dict[int, list[Child]] = field(default_factory=dict)  # vehicle -> its processes killed by a fault
    env: dict[str, str] = field(default_factory=dict)  # the children's environment
    placement: Placement | None = None
    hosts: Hosts | None = None  # across hosts: the vehicles' hosts (swarm_emu.up.hosts)


def _bring_up(
    sc,
    swarm: _Swarm,
    resources: ExitStack,
    folder,
    placement,
    me,
    path,
    eta0,
    eta_dot0,
    connect,
    listen,
    ready_timeout_s,
) -> None:
    """Router, fork server and vehicles, each registered with ``resources`` as it is acquired, so the
    swarm is stopped (stop message, SIGTERM, SIGKILL), the fork server closed, the status subscription
    emptied, the session and router closed, in that order, however the run ends."""
    from link.zenoh_transport import ZenohTransport

    keys, ids = Keys(sc.name), sc.ids
    if connect:  # an outside router must answer before any vehicle is started
        swarm.transport = ZenohTransport(connect=connect, droppable=frozenset({keys.clock}))
        resources.callback(swarm.transport.close)
    env = swarm.env = child_env(sc, placement)

    def spawn_all(zygote: Zygote | None) -> None:  # (forked by the fork server, or each its own interpreter)
        spawn(
            sc,
            ids,
            eta0,
            eta_dot0,
            swarm.vehicle_endpoint,
            path,
            swarm.children,
            folder,
            placement,
            env,
            zygote,
            swarm.access,
        )

    # the fork server warms up (or, without it, the vehicles import) while the embedded router comes
    # up; vehicles retry connecting
    (path / "vehicles").mkdir(exist_ok=True)
    if swarm.hosts is None and use_zygote():  # (across hosts, each host starts its own: swarm_emu.up.hosts)
        early = take_prestarted()  # (started by swarm_emu.__main__ before the scenario was read)
        swarm.zygote = early or Zygote(fork_server_env(), None)
        resources.callback(_close_zygote, swarm, folder)
        swarm.zygote.attach(path / "vehicles" / "zygote.log", me.before)
        folder.event("fork_server", pid=swarm.zygote.proc.pid, prestarted=early is not None)
    elif swarm.hosts is None:
        spawn_all(None)
    resources.callback(stop_all, swarm, keys, folder)  # if bring-up fails after this; runs before the fork server's
    if not connect:  # (the runtime of a process's first session stays with the process)
        resources.callback(swarm.access.close)
        with Environ(zenoh_runtime_env(RUN_CLOCKS[sc.clock].one_thread_router, placement is not None, router=True)):
            # a port we picked and nobody was told of yet may be taken meanwhile: then another one (a
            # user's --listen is not ours to move, nor is an endpoint exec'd vehicles were given already)
            ours = not swarm.children
            if swarm.access.secure:  # the gate first: the core connects to it as it opens
                swarm.gate, swarm.endpoint = _open(
                    swarm.endpoint, ours and not listen, swarm.access.gate_config(), folder
                )
                resources.callback(_close_router, swarm.gate, "gate", folder)
                swarm.router, swarm.vehicle_endpoint = _open(
                    swarm.vehicle_endpoint, ours, swarm.access.core_config(swarm.endpoint), folder
                )
            else:
                swarm.router, swarm.endpoint = _open(swarm.endpoint, ours and not listen, None, folder)
                swarm.vehicle_endpoint = swarm.endpoint
        resources.callback(_close_router, swarm.router, "core" if swarm.access.secure else "router", folder)
        me.again()
        swarm.transport = ZenohTransport(session=swarm.router, droppable=frozenset({keys.clock}))
        resources.callback(swarm.transport.close)
    # before any vehicle can speak: one forked from the warm fork server sends its first ready status
    # within milliseconds, and a status put before this subscription was lost (the swarm was ready at the
    # next ones, 0.5 s later).  Polled by this thread, not a callback: a Python callback runs on a Zenoh
    # thread, and the embedded router's threads must never wait for this interpreter's lock
    swarm.board.source = swarm.transport.subscribe_polled(keys.all_status)
    swarm.requests = swarm.transport.subscribe_polled(keys.request, 64)  # swarm-emu inject, clear, status
    if swarm.hosts is not None:
        start_remote(sc, swarm, path, eta0, eta_dot0, Child)
        resources.callback(swarm.hosts.collect, path)  # once the vehicles have stopped
    if swarm.zygote is not None:
        if not swarm.zygote.wait_ready(ready_timeout_s):
            folder.event("zygote_failed", log=str(path / "vehicles" / "zygote.log"))
            swarm.zygote.close()
            swarm.zygote = None
        spawn_all(swarm.zygote)
    resources.callback(swarm.board.detach)  # what came while the vehicles stopped, before the session closes
    resources.callback(stop_all, swarm, keys, folder)  # first of all on the way out; idempotent


def _open(endpoint: str, ours: bool, extra: dict | None, folder: RunFolder) -> tuple[Any, str]:
    """A router on ``endpoint``; on another free port if ``ours`` and its port was taken meanwhile."""
    from link.zenoh_transport import open_router, open_router_picking

    if not ours:
        return open_router(endpoint, extra=extra), endpoint
    router, got = open_router_picking(endpoint, extra=extra)
    if got != endpoint:
        folder.event("router_port_taken", endpoint=endpoint, instead=got)
    return router, got


def _close_router(router, name: str, folder: RunFolder) -> None:
    from link.zenoh_transport import close_session

    error = close_session(router)
    if error is not None:  # (closed all the same: a session that did not answer in time is the end of it)
        folder.event("router_close_timed_out", router=name, error=error)


def _close_zygote(swarm: _Swarm, folder: RunFolder) -> None:
    if swarm.zygote is not None:
        swarm.zygote.close()
        poll_children(folder, swarm.children)


def _wait_ready(folder, board, children, intr, timeout_s, prog, hosts=None) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        poll_children(folder, children)
        alive = [v for v, c in children.items() if c.exit is None]
        failed = [c for c in children.values() if c.exit not in (None, 0)]
        if failed and not alive:
            c = failed[0]
            raise RunError(f"every vehicle failed to start; vehicle {c.vid} {describe_exit(c.exit)}: {c.tail()}")
        if failed and any("cannot reach" in c.tail() for c in failed):
            c = failed[0]
            raise RunError(f"vehicle {c.vid} could not connect: {c.tail()}")
        said = [c for c in failed if any(w in c.tail() for w in (" is in use", " is busy", " does not exist"))]
        if said:  # (a port, a device taken between the check and the vehicle's open: its own one line)
            raise RunError(said[0].tail(1))
        if all(board.ready(v) for v in alive):
            folder.event("all_ready", vehicles=alive)
            return
        if intr.signum is not None:
            raise KeyboardInterrupt
        if time.monotonic() > deadline:
            late = [v for v in alive if not board.ready(v)]
            silent = hosts.waiting_for() if hosts is not None else []  # (across hosts: a task never started)
            raise RunError(
                f"vehicles {late} were not ready after {timeout_s:.0f} s (see {folder.path}/vehicles/*.log)"
                + (
                    f"; hosts {silent} never started their task (is a worker busy with another run's?)"
                    if silent
                    else ""
                )
            )
        time.sleep(POLL_S)


def _fork_server_died(swarm: _Swarm, folder: RunFolder, prog) -> None:
    """The fork server gone mid-run: its vehicles went with it (PR_SET_PDEATHSIG); say so, once, by name."""
    z = swarm.zygote
    if z is None or swarm.zygote_exit is not None or z.proc.poll() is None:
        return
    swarm.zygote_exit = z.proc.returncode
    took = sorted(v for v, c in swarm.children.items() if isinstance(c.proc, Forked) and c.exit in (None, -9))
    folder.event(
        "fork_server_died", pid=z.proc.pid, exit=z.proc.returncode, what=describe_exit(z.proc.returncode), vehicles=took
    )
    prog.line(f"the fork server (pid {z.proc.pid}) {describe_exit(z.proc.returncode)}, taking vehicles {took} with it")
    for v in took:
        swarm.children[v].cause = "with the fork server"


def _supervise(sc, folder, transport, keys, board, children, clock, intr, prog, swarm=None) -> dict[str, Any]:
    """Run until every live vehicle is done, a stop is asked for, or the run stalls."""
    t0 = time.monotonic()
    last_clock = t0
    last_progress, last_k = t0, -1
    rc = RUN_CLOCKS[sc.clock]
    stalled = False
    while True:
        if swarm is not None:
            _fork_server_died(swarm, folder, prog)
        gone = poll_children(folder, children)
        if gone:
            clock = dict(clock, roster=[v for v in clock["roster"] if v not in gone])
            transport.put(keys.clock, json.dumps(clock).encode())
            for v in gone:
                if children[v].exit != 0 or not board.final(v):  # a death, not a vehicle that finished
                    prog.line(f"vehicle {v} {children[v].what()}; {len(clock['roster'])} go on")
        if swarm is not None and swarm.faults is not None and swarm.faults.due_any:
            clock = drive_faults(sc, swarm, clock, transport, keys, folder, intr, prog, spawn_one, poll_children)
        now = time.monotonic()
        if now - last_clock > CLOCK_REPEAT_S:  # idempotent repeat, in case a sample was lost
            transport.put(keys.clock, json.dumps(clock).encode())
            last_clock = now
        live = [v for v in clock["roster"] if children[v].exit is None]
        if all(board.final(v) for v in live):
            break
        if swarm is not None and swarm.requests is not None:
            control.serve(sc, swarm.requests, transport, keys, folder, board, live)
        if intr.signum is not None:
            folder.event("interrupted", signal=signal.Signals(intr.signum).name)
            prog.line(f"{signal.Signals(intr.signum).name}: stopping the swarm, writing the run folder")
            break
        k_min = board.min_k(live)
        if k_min != last_k:
            last_k, last_progress = k_min, now
        over = rc.ended(now, last_progress, t0, sc, k_min)  # (a lockstep stall, a real-time overrun)
        if over is not None:
            stalled = True
            folder.event(over[0], **over[1])
            if over[2]:
                prog.line(over[2])
            break
        prog(min(k_min, sc.steps), sc.steps, board.line(live))
        time.sleep(rc.nap_s(STATUS_EVERY_S, swarm.faults if swarm is not None else None, clock))
    return {"interrupted": intr.signum is not None, "stalled": stalled}


def _write_endpoints(path: Path, sc: Scenario, keys: Keys, swarm: _Swarm, placement: Placement | None) -> None:
    external = swarm.access.write_external(path, swarm.endpoint) if swarm.router is not None else None
    swarm.external_credentials = external
    cut = "/*" if sc.link.cells is not None and sc.clock == "realtime" else ""
    data = {
        "run": sc.name,
        "router": swarm.endpoint,
        "vehicles_router": swarm.vehicle_endpoint,
        "router_cpu": placement.router_cpu if placement else None,
        "access": {**swarm.access.summary(external), "mavlink_control": sc.gcs_control} if swarm.access else None,
        "fork_server_pid": swarm.zygote.proc.pid if swarm.zygote else None,
        "clock_key": keys.clock,
        "status_key": keys.all_status,
        "vehicles": [
            {
                "id": v,
                "sysid": v,
                "compid": 1,
                "pid": c.proc.pid,
                "cpu": c.cpu,
                # (range-limited delivery in real time: on the key of the sender's cell, one level down)
                "publishes": keys.frames(v) + cut,
                "subscribes": keys.all_frames + cut,
                "status": keys.status(v),
            }
            for v, c in swarm.children.items()
        ],
        "mavlink": describe(sc),
        "swarm_link": describe_lines(sc),
        "hosts": swarm.hosts.describe() if swarm.hosts is not None else None,  # (the CA: public, up.tls)
        "vehicles_router_ca": swarm.access.tls.ca_b64 if swarm.access and swarm.access.tls else None,
    }
    (path / "endpoints.json").write_text(json.dumps(data, indent=2) + "\n")

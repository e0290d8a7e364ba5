"""``swarm-emu bench hosts``: one swarm across hosts, with network namespaces standing in for them
(docs/hosts.md; where they cannot be made, the hosts are workers on loopback and the figures say so).

    hop     the round trip of a 200-byte Zenoh sample from a session on the core router here to an echo
            on a host's router: that router on this host's loopback, then in a namespace across veth
            (p50 / p99 of half the round trip; the difference is what the veth hop adds)
    swarm   40 x 50 Hz real time (``--quick``: 20, shorter), every vehicle in range of every other: on
            this host as ``up`` runs it, and over 2 namespace hosts (``--scheduler``), interleaved round
            after round: deadline misses, state age p50 / p99, CPU per vehicle, the orchestrator's own
            CPU (its two routers: on 2 hosts the core forwards every frame between them), start-up
    paper   from those: the vehicles a host holds at a core's worth of CPU, and the hosts a swarm has
            before the core router is a core's worth of work.  Both shared the same two cores here, so
            the swarm figures measure what spreading costs, not what it gains

Figures only; nothing passes or fails.
"""

from __future__ import annotations

import contextlib
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from swarm_emu.bench import netns
from swarm_emu.bench.figures import figure
from swarm_emu.scenario import parse_scenario
from swarm_emu.up.orchestrator import free_port, run_up

__all__ = ["bench_hosts", "dask_cluster", "Cluster"]

DASK = str(Path(sys.executable).parent / "dask")
ECHO = """import sys, zenoh
from link.zenoh_transport import zenoh_config
s = zenoh.open(zenoh_config("router", connect=[sys.argv[1]]))
sub = s.declare_subscriber("bench/hop/ping")
pub = s.declare_publisher("bench/hop/pong")
print("ready", flush=True)
while True:
    pub.put(sub.recv().payload)
"""


class Cluster:
    """A Dask scheduler here and a worker per host (``net``: the namespaces, or None for loopback)."""

    def __init__(self, address: str, net: netns.Net | None, workers: list[subprocess.Popen], logs: Path):
        self.address, self.net, self.workers, self.logs = address, net, workers, logs


def _end(p: subprocess.Popen) -> None:
    import signal

    for sig, wait in ((signal.SIGTERM, 20), (signal.SIGKILL, 10)):
        if p.poll() is not None:
            break
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, sig)
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(timeout=wait)


@contextlib.contextmanager
def dask_cluster(work: Path, n: int, net: netns.Net | None) -> Iterator[Cluster]:
    """A scheduler and ``n`` workers named h1..hn, the i-th in ``net``'s namespace i (or on loopback); all
    ended on the way out, whatever happens."""
    host = net.ip if net else "127.0.0.1"
    address = f"tcp://{host}:{free_port()}"
    logs = work / "cluster"
    logs.mkdir(exist_ok=True)
    procs: list[subprocess.Popen] = []

    def start(name: str, argv: list[str]) -> subprocess.Popen:
        with open(logs / f"{name}.log", "w") as f:
            p = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, start_new_session=True, cwd=work)
        procs.append(p)
        return p

    try:
        start("scheduler", [DASK, "scheduler", "--host", host, "--port", address.rsplit(":", 1)[1], "--no-dashboard"])
        workers = []
        for i in range(n):
            argv = [
                DASK,
                "worker",
                address,
                "--nthreads",
                "1",
                "--nworkers",
                "1",
                "--no-dashboard",
                "--name",
                f"h{i + 1}",
                "--host",
                net.hosts[i].ip if net else "127.0.0.1",
            ]
            workers.append(start(f"h{i + 1}", net.argv(i, argv) if net else argv))
        deadline = time.monotonic() + 60
        while not all("Registered to" in (logs / f"h{i + 1}.log").read_text() for i in range(n)):
            if time.monotonic() > deadline or any(p.poll() is not None for p in procs):
                raise RuntimeError(
                    "the Dask cluster did not come up: "
                    + " | ".join((logs / f).read_text()[-500:] for f in sorted(os.listdir(logs)))
                )
            time.sleep(0.2)
        yield Cluster(address, net, workers, logs)
    finally:
        for p in reversed(procs):
            _end(p)


def _hop(net: netns.Net | None, where: int | None, samples: int) -> dict[str, float]:
    """Half the round trip (ms) from the core router here to an echo router (in namespace ``where``)."""
    import zenoh

    from link.zenoh_transport import open_router

    ip = net.ip if net and where is not None else "127.0.0.1"
    endpoint = f"tcp/{ip}:{free_port()}"
    core = open_router(endpoint)
    argv = [sys.executable, "-c", ECHO, endpoint]
    # (its stderr dropped: a router ended by a signal may print the Zenoh runtime's panic on the way out)
    echo = subprocess.Popen(
        net.argv(where, argv) if net and where is not None else argv,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        start_new_session=True,
    )
    try:
        assert echo.stdout is not None and echo.stdout.readline().strip() == "ready"
        sub = core.declare_subscriber("bench/hop/pong", zenoh.handlers.FifoChannel(16))
        pub = core.declare_publisher("bench/hop/ping")
        payload = b"x" * 200
        deadline = time.monotonic() + 20
        while sub.try_recv() is None:  # until the routes are up
            pub.put(payload)
            time.sleep(0.01)
            if time.monotonic() > deadline:
                raise RuntimeError("the echo router never answered")
        time.sleep(0.2)
        while sub.try_recv() is not None:
            pass
        half = []
        for _ in range(samples):
            t0 = time.perf_counter()
            pub.put(payload)
            sub.recv()
            half.append((time.perf_counter() - t0) / 2)
            time.sleep(0.005)
        a = 1e3 * np.array(half)
        return {"p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99))}
    finally:
        _end(echo)
        core.close()


def _scenario(n: int, duration_s: float):
    return parse_scenario(
        {
            "name": f"hosts{n}",
            "seed": n,
            "duration_s": duration_s,
            "rate_hz": 50.0,
            "clock": "realtime",
            "vehicles": {"count": n, "initial": {"box_m": [[-20, -20, 0], [20, 20, 20]], "speed_mps": 0.5}},
            "formation": {"shape": "grid", "unit_m": 5},
            "link": {"range_m": 1000},
        }
    )


def _swarm(sc, out: Path, scheduler: str | None) -> dict[str, Any]:
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    s = run_up(sc, out=out, quiet=True, plots=False, ready_timeout_s=120, scheduler=scheduler)
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    det = s["vehicles_detail"]
    own = (cpu1.ru_utime + cpu1.ru_stime) - (cpu0.ru_utime + cpu0.ru_stime)
    return {
        "misses_pct": 100 * s["deadline_miss_rate"],
        "age_p50_ms": s["state_age_p50_ms"],
        "age_p99_ms": s["state_age_p99_ms"],
        "startup_s": s["startup_s"],
        "cpu_per_vehicle_pct": 100 * float(np.mean([(d["loop_cpu_s"] or 0) / (d["loop_s"] or 1) for d in det])),
        "orchestrator_cpu_pct": 100 * own / s["wall_time_s"],
        "converged": s["converged"],
        "offsets_ms": {h: v["clock_offset_ms"] for h, v in (s.get("hosts") or {}).items()},
    }


def bench_hosts(quick: bool = False) -> dict[str, Any]:
    n, duration_s, rounds, samples = (20, 10.0, 1, 300) if quick else (40, 20.0, 2, 2000)
    ok, why = netns.available()
    out: dict[str, Any] = {"cores": os.cpu_count(), "namespaces": ok, "why_not": why or None}
    if not ok:
        print(f"  no namespaces here ({why}): the hosts are workers on loopback", flush=True)
    with (
        tempfile.TemporaryDirectory(prefix="swarm-emu-bench-hosts-") as tmp,
        netns.hosts(2) if ok else contextlib.nullcontext() as net,
    ):
        work = Path(tmp)
        local = _hop(None, None, samples)
        out["hop_loopback"] = local
        print(
            f"  core router -> a host router on loopback, one way: p50 {figure(local['p50_ms'])} ms, "
            f"p99 {figure(local['p99_ms'])} ms",
            flush=True,
        )
        if net:
            veth = _hop(net, 0, samples)
            out["hop_veth"] = veth
            out["hop_added_p50_ms"] = veth["p50_ms"] - local["p50_ms"]
            print(
                f"  core router -> a host router in a namespace (veth), one way: p50 {figure(veth['p50_ms'])} ms, "
                f"p99 {figure(veth['p99_ms'])} ms: the hop adds {figure(out['hop_added_p50_ms'])} ms at p50",
                flush=True,
            )
        sc = _scenario(n, duration_s)
        runs: dict[str, list[dict[str, Any]]] = {"one host": [], "2 hosts": []}
        with dask_cluster(work, 2, net) as c:
            for r in range(rounds):
                for case, sched in (("one host", None), ("2 hosts", c.address)):
                    res = _swarm(sc, work / f"{case.replace(' ', '-')}-{r}", sched)
                    runs[case].append(res)
                    print(
                        f"  {n} x 50 Hz, {case}, round {r + 1}: misses {figure(res['misses_pct'])}%, state age "
                        f"p50 {figure(res['age_p50_ms'])} / p99 {figure(res['age_p99_ms'])} ms, "
                        f"{figure(res['cpu_per_vehicle_pct'])}% CPU a vehicle, orchestrator "
                        f"{figure(res['orchestrator_cpu_pct'])}% of a core, start-up {figure(res['startup_s'])} s"
                        + (
                            f", clock offsets {', '.join(f'{h} {figure(v)} ms' for h, v in res['offsets_ms'].items())}"
                            if res["offsets_ms"]
                            else ""
                        ),
                        flush=True,
                    )
        out["swarm"] = runs
        med = {
            case: {k: float(np.median([x[k] for x in rs])) for k in ("cpu_per_vehicle_pct", "orchestrator_cpu_pct")}
            for case, rs in runs.items()
        }
        per_vehicle = med["2 hosts"]["cpu_per_vehicle_pct"]
        # a router's work is its deliveries.  On one host the orchestrator's core delivers each of the n 50
        # frames a second to the n - 1 other vehicles: its CPU over that bounds the cost of one delivery
        # (the orchestrator's own supervision is in it too).  Across H hosts of m vehicles, every vehicle in
        # range of every other, the core forwards each frame to the H - 1 other hosts, m 50 H (H - 1)
        # deliveries a second, and each host's router delivers all m H 50 frames to its m vehicles
        per_delivery = med["one host"]["orchestrator_cpu_pct"] / (n * 50.0 * (n - 1))

        def core_limit(m: int) -> float:  # H (H - 1) m 50 per_delivery = 100 %
            x = 100.0 / (per_delivery * m * 50.0)
            return (1 + (1 + 4 * x) ** 0.5) / 2

        def host_limit(
            m: int,
        ) -> float:  # m (m H) 50 per_delivery = 100 %: the hosts a swarm has before a host's router
            return 100.0 / (per_delivery * m * m * 50.0)

        out["paper"] = {
            "vehicle_cpu_pct": per_vehicle,
            "delivery_us": per_delivery * 1e4,
            "core_router_hosts": {str(m): core_limit(m) for m in (10, 40)},
            "host_router_hosts": {str(m): host_limit(m) for m in (10, 40)},
        }
        print(
            f"  on paper: a vehicle takes {figure(per_vehicle)}% of a core at {n} in range (each decodes every "
            f"frame: the share grows with the swarm); a router delivery costs at most {figure(per_delivery * 1e4)} us "
            "(the one-host core's CPU over its deliveries). At 50 Hz, all in range, the core router is a core's "
            "worth of work at "
            + ", ".join(f"{figure(core_limit(m))} hosts of {m}" for m in (10, 40))
            + "; each host's router at "
            + ", ".join(f"{figure(host_limit(m))} hosts of {m}" for m in (10, 40))
            + " (range-limited swarms deliver less)",
            flush=True,
        )
    return out

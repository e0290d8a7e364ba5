"""``swarm-emu bench sweep``: what a campaign costs, as whole commands from the shell.

1,000 sim points of seven.yaml (30 s of scenario each, summary kept) through `swarm-emu sweep` on the
embedded cluster: wall time and points per second, against a shell loop of `swarm-emu sim` on 20 of
the same points, and against 2 x the rate of one warm point in this process (the two cores' ceiling);
with seeds batched (the default) and with `batch: false` (each point alone)
the same campaign through an external `dask scheduler` with two `dask worker` processes here
20 lockstep points of scenarios/faults/kill-restart.yaml: two workers against one (one after the other)
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from swarm_emu.scenario import load_scenario, shipped, with_overrides
from swarm_emu.up.orchestrator import free_port

__all__ = ["bench_sweep"]

_CLI = [sys.executable, "-m", "swarm_emu"]


def _campaign(folder: Path, name: str, scenario: Path, seeds: int, mode: str = "sim", axes: str = "") -> Path:
    p = folder / f"{name}.yaml"
    p.write_text(
        f"name: {name}\nscenario: {scenario.as_posix()}\nmode: {mode}\nseeds: {seeds}\n{axes}", encoding="utf-8"
    )
    return p


def _timed(cmd: list[str], **kw) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, **kw)
    return time.perf_counter() - t0, r


def _sweep(campaign: Path, out: Path, *extra: str) -> float:
    wall, r = _timed([*_CLI, "sweep", str(campaign), "--out", str(out), "--quiet", "--no-plots", *extra])
    if r.returncode not in (0, 1):
        raise RuntimeError(f"sweep exited {r.returncode}: {r.stderr[-2000:]}")
    return wall


@contextlib.contextmanager
def _external_cluster(workers: int, logs: Path):
    """A `dask scheduler` and ``workers`` `dask worker` processes on loopback; ended on the way out."""
    dask = str(Path(sys.executable).parent / "dask")
    port = free_port()
    addr = f"tcp://127.0.0.1:{port}"
    procs = []
    try:
        for name, args in [
            ("scheduler", ["scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"])
        ] + [
            (f"worker{i}", ["worker", addr, "--nthreads", "1", "--host", "127.0.0.1", "--no-dashboard"])
            for i in range(workers)
        ]:
            f = open(logs / f"{name}.log", "w")
            procs.append(subprocess.Popen([dask, *args], stdout=f, stderr=subprocess.STDOUT, start_new_session=True))
        from distributed import Client

        deadline = time.monotonic() + 60
        while True:  # until every worker has joined
            try:
                with Client(addr, timeout=5) as c:
                    c.wait_for_workers(workers, timeout=max(1.0, deadline - time.monotonic()))
                    break
            except (OSError, TimeoutError):
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        yield addr
    finally:
        for p in procs:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def bench_sweep(quick: bool = False) -> dict[str, Any]:
    from swarm_emu.sim.runner import sim_summary

    n_points, n_shell, n_lock = (100, 4, 4) if quick else (1000, 20, 20)
    seven = shipped("seven.yaml")
    out: dict[str, Any] = {"cores": os.cpu_count()}
    with tempfile.TemporaryDirectory(prefix="swarm-emu-bench-sweep-") as tmp:
        work = Path(tmp)
        camp = _campaign(work, "seven-seeds", seven, n_points)
        wall = _sweep(camp, work / "embedded")
        rows = sum(1 for _ in open(work / "embedded" / "points.jsonl"))
        out["embedded"] = {"points": rows, "wall_s": wall, "points_per_s": rows / wall}
        print(
            f"  {rows} sim points of seven.yaml, `swarm-emu sweep` (embedded cluster, {os.cpu_count()} workers, "
            f"seeds batched): {wall:.1f} s, {rows / wall:.1f} points/s",
            flush=True,
        )
        solo = _campaign(work, "seven-alone", seven, n_points, axes="batch: false\n")
        wall_solo = _sweep(solo, work / "alone")
        out["embedded_alone"] = {"points": rows, "wall_s": wall_solo, "points_per_s": rows / wall_solo}
        print(
            f"  the same, each point alone (batch: false): {wall_solo:.1f} s, {rows / wall_solo:.1f} points/s",
            flush=True,
        )

        shell = 0.0
        sc = load_scenario(seven)
        for k in range(n_shell):
            scn = work / f"p{k}.yaml"
            from swarm_emu.scenario import scenario_yaml

            scn.write_text(scenario_yaml(with_overrides(sc, "bench", seed=sc.seed + k)), encoding="utf-8")
            w, r = _timed([*_CLI, "sim", str(scn), "--out", str(work / f"shell{k}"), "--quiet", "--no-plots"])
            shell += w
        shell_rate = n_shell / shell
        out["shell_loop"] = {"points": n_shell, "wall_s": shell, "points_per_s": shell_rate}
        print(
            f"  shell loop of `swarm-emu sim` on {n_shell} of them: {shell:.1f} s, {shell_rate:.2f} points/s; "
            f"the sweep is {out['embedded']['points_per_s'] / shell_rate:.1f}x",
            flush=True,
        )

        sim_summary(sc)  # warm
        t0 = time.perf_counter()
        k_warm = 10
        for k in range(k_warm):
            sim_summary(with_overrides(sc, "bench", seed=sc.seed + k))
        warm_rate = k_warm / (time.perf_counter() - t0)
        ceiling = (os.cpu_count() or 1) * warm_rate
        out["warm_in_process"] = {
            "points_per_s": warm_rate,
            "ceiling_points_per_s": ceiling,
            "sweep_share_of_ceiling": out["embedded"]["points_per_s"] / ceiling,
            "alone_share_of_ceiling": out["embedded_alone"]["points_per_s"] / ceiling,
        }
        print(
            f"  one warm point in this process: {1 / warm_rate * 1000:.0f} ms ({warm_rate:.1f} points/s); the "
            f"sweep reaches {100 * out['embedded']['points_per_s'] / ceiling:.0f}% of {os.cpu_count()} x that "
            f"batched, {100 * out['embedded_alone']['points_per_s'] / ceiling:.0f}% point by point",
            flush=True,
        )

        with _external_cluster(2, work) as addr:
            wall_ext = _sweep(camp, work / "external", "--scheduler", addr)
        out["external"] = {
            "points": rows,
            "wall_s": wall_ext,
            "points_per_s": rows / wall_ext,
            "overhead_vs_embedded": wall_ext / wall - 1,
        }
        print(
            f"  the same through `dask scheduler` + 2 `dask worker`: {wall_ext:.1f} s "
            f"({100 * (wall_ext / wall - 1):+.0f}% against the embedded cluster, whose start is in its figure)",
            flush=True,
        )

        kill = _campaign(work, "kill-seeds", shipped("faults/kill-restart.yaml"), n_lock, mode="lockstep")
        w1 = _sweep(kill, work / "lock1", "--workers", "1")
        w2 = _sweep(kill, work / "lock2")
        s2 = json.loads((work / "lock2" / "summary.json").read_text())
        out["lockstep"] = {
            "points": n_lock,
            "one_worker_s": w1,
            "workers_s": w2,
            "speedup": w1 / w2,
            "errors": s2["errors"],
        }
        print(
            f"  {n_lock} lockstep points of kill-restart.yaml: {w1:.1f} s one after the other (1 worker), "
            f"{w2:.1f} s on {os.cpu_count()} workers ({w1 / w2:.2f}x), {s2['errors']} could not run",
            flush=True,
        )
    return out

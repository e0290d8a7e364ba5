"""Benchmarks: figures for the notes, never pass/fail (these machines are noisy).

    swarm-emu bench sim    vehicle-steps/s at N = 10, 100, 1000, 10000 (range-limited), seven.yaml wall time
    swarm-emu bench up     (see swarm_emu.bench.up)
    swarm-emu bench link   (see swarm_emu.bench.link)
    swarm-emu bench e2e    whole commands as a user runs them (see swarm_emu.bench.e2e)
    swarm-emu bench hostile  seven vehicles in real time under each attack (see swarm_emu.bench.hostile)
    swarm-emu bench faults   fault onset precision, a schedule's cost at 40 x 50 Hz, kill-to-rejoin
                             (see swarm_emu.bench.faults)
    swarm-emu bench stack    a swarm through swarm-emu channel, the delay measurement's error, fit-link's
                             time (see swarm_emu.bench.stack)
    swarm-emu bench scale    modelled links at 40 x 50 Hz in real time beside the ideal link, and the whole
                             lockstep command (see swarm_emu.bench.scale)
    swarm-emu bench sweep    a 1,000-point campaign against a shell loop and the cores' ceiling, an external
                             Dask cluster, lockstep points in parallel (see swarm_emu.bench.sweep)
    swarm-emu bench radio    7 and 20 vehicles on serial radios through swarm-emu radio at 57,600 and
                             115,200 baud (see swarm_emu.bench.radio)
    swarm-emu bench hosts    the router-to-router hop on veth, 40 x 50 Hz on one host and over 2 namespace
                             hosts, and on paper where the core router is the limit (see swarm_emu.bench.hosts)
    swarm-emu bench mcap     what run.mcap costs a whole sim command, 20 and 1,000 vehicles (swarm_emu.bench.mcap)
    swarm-emu bench view     what a live Foxglove viewer and client cost 40 x 50 Hz (swarm_emu.bench.view)
    swarm-emu bench soak     40 x 50 Hz over UDP with a lossy link for 10 minutes: whether it holds to its end,
                             minute by minute, and what its memory does (swarm_emu.bench.soak)
    swarm-emu bench cells    120 x 20 Hz over a 300 m field with range-limited delivery over UDP and Zenoh,
                             beside the full fan-out; 80 x 50 Hz over UDP (swarm_emu.bench.cells)

Helpers: mavlink (the up figures over both transports), raw (the same message pattern over bare
zenoh-python: the ceiling), gcs_view and hostile_gcs (what a ground station sees, and under attack),
figures (figures printed to the precision they carry), netns (network namespaces standing in for hosts),
lattice (a swarm near its formation on a lattice, for timing).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Callable

from swarm_emu.bench.lattice import lattice_scenario
from swarm_emu.scenario import load_scenario, shipped
from swarm_emu.sim import simulate

__all__ = ["run", "bench_sim", "lattice_scenario", "TARGETS"]


def bench_sim(quick: bool = False) -> dict[str, Any]:
    sizes = (10, 100, 1000) if quick else (10, 100, 1000, 10000)
    rows = []
    for n in sizes:
        steps = max(20, min(2000, int(2e6 / n))) if not quick else max(10, min(200, int(2e5 / n)))
        sc = lattice_scenario(n)
        simulate(sc, steps=2, record=False)  # warm caches
        t0 = time.perf_counter()
        res = simulate(sc, steps=steps, record=False)
        wall = time.perf_counter() - t0
        rows.append(
            {
                "n": n,
                "steps": steps,
                "wall_s": wall,
                "vehicle_steps_per_s": n * steps / wall,
                "mean_degree": res.edges[-1] / n,
                "neighbour_rebuilds": res.rebuilds,
            }
        )
        print(
            f"  N = {n:6d}: {n * steps / wall:12,.0f} vehicle-steps/s  ({steps} steps in {wall:.3f} s, "
            f"mean degree {res.edges[-1] / n:.1f}, {res.rebuilds} neighbour-list rebuilds)",
            flush=True,
        )
    seven = load_scenario(shipped("seven.yaml"))
    t0 = time.perf_counter()
    simulate(seven)
    wall_seven = time.perf_counter() - t0
    print(
        f"  seven.yaml ({seven.duration_s:g} s at {seven.rate_hz:g} Hz, recorded every step): {wall_seven:.3f} s wall",
        flush=True,
    )
    return {"sizes": rows, "seven_wall_s": wall_seven}


def _bench_up(quick: bool) -> dict[str, Any]:
    from swarm_emu.bench.up import bench_up

    return bench_up(quick)


def _bench_mavlink(quick: bool) -> dict[str, Any]:
    from swarm_emu.bench.mavlink import bench_mavlink

    return bench_mavlink(quick)


def _bench_link(quick: bool) -> dict[str, Any]:
    from swarm_emu.bench.link import bench_link

    return bench_link(quick)


def _bench_hostile(quick: bool) -> dict[str, Any]:
    from swarm_emu.bench.hostile import bench_hostile
    from swarm_emu.bench.hostile_gcs import bench_hostile_gcs

    return {"hostile": bench_hostile(quick), "hostile_gcs": bench_hostile_gcs(quick)}


def _bench_faults(quick: bool) -> dict[str, Any]:
    from swarm_emu.bench.faults import bench_faults

    return bench_faults(quick)


def _bench_stack(quick: bool) -> dict[str, Any]:
    from swarm_emu.bench.stack import bench_stack

    return bench_stack(quick)


def _bench_scale(quick: bool) -> dict[str, Any]:
    from swarm_emu.bench.scale import bench_scale

    return bench_scale(quick)


def _bench_sweep(quick: bool) -> dict[str, Any]:
    from swarm_emu.bench.sweep import bench_sweep

    return bench_sweep(quick)


def _bench_radio(quick: bool) -> dict[str, Any]:
    from swarm_emu.bench.radio import bench_radio

    return bench_radio(quick)


def _bench_hosts(quick: bool) -> dict[str, Any]:
    from swarm_emu.bench.hosts import bench_hosts

    return bench_hosts(quick)


def _bench_view(quick: bool) -> dict[str, Any]:
    from swarm_emu.bench.view import bench_view

    return bench_view(quick)


def _bench_mcap(quick: bool) -> dict[str, Any]:
    from swarm_emu.bench.mcap import bench_mcap

    return bench_mcap(quick)


def _bench_soak(quick: bool) -> dict[str, Any]:
    from swarm_emu.bench.soak import bench_soak

    return bench_soak(quick)


def _bench_cells(quick: bool) -> dict[str, Any]:
    from swarm_emu.bench.cells import bench_cells

    return bench_cells(quick)


def _bench_e2e(quick: bool) -> dict[str, Any]:
    from swarm_emu.bench.e2e import bench_e2e

    return bench_e2e(quick)


# name: the benchmark (each imports what it needs only when run)
TARGETS: dict[str, Callable[[bool], dict[str, Any]]] = {
    "sim": bench_sim,
    "up": _bench_up,
    "link": _bench_link,
    "e2e": _bench_e2e,
    "hostile": _bench_hostile,
    "mavlink": _bench_mavlink,
    "faults": _bench_faults,
    "stack": _bench_stack,
    "scale": _bench_scale,
    "sweep": _bench_sweep,
    "radio": _bench_radio,
    "hosts": _bench_hosts,
    "mcap": _bench_mcap,
    "view": _bench_view,
    "soak": _bench_soak,
    "cells": _bench_cells,
}


def run(what: str, *, quick: bool = False, json_path: str | None = None) -> int:
    print(f"swarm-emu bench {what}{' (quick)' if quick else ''}", flush=True)
    result = TARGETS[what](quick)
    if json_path:
        Path(json_path).write_text(json.dumps(result, indent=2) + "\n")
    return 0

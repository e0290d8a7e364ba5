"""``swarm-emu bench up``: the multi-process emulator in real time and lockstep, beside bare Zenoh.

For N = 7, 20, 40, 60 at 20 and 50 Hz (real time, every vehicle in range of
every other): deadline-miss rate, state age p50/p99, CPU and RSS per vehicle,
start-up time.  Then seven.yaml in lockstep (steps/s, times faster than real
time), and the same message pattern over bare zenoh-python as the ceiling.
Figures only; nothing here passes or fails.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from swarm_emu.orchestrator import free_port, run_up
from swarm_emu.scenario import load_scenario, parse_scenario

__all__ = ["bench_up"]

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"


def _scenario(n: int, rate_hz: float, duration_s: float, clock: str = "realtime"):
    return parse_scenario({
        "name": f"bench{n}x{int(rate_hz)}", "seed": n, "duration_s": duration_s, "rate_hz": rate_hz, "clock": clock,
        "vehicles": {"count": n, "initial": {"box_m": [[-20, -20, 0], [20, 20, 20]], "speed_mps": 0.5}},
        "formation": {"shape": "grid", "unit_m": 5}, "link": {"range_m": 1000},
    })


def _raw(n: int, rate_hz: float, duration_s: float) -> dict[str, Any]:
    from link.zenoh_transport import open_router

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    procs = []
    try:
        for i in range(n):
            procs.append(subprocess.Popen([sys.executable, "-m", "swarm_emu.bench_raw", endpoint, "raw", str(i + 1),
                                           str(n), str(rate_hz), str(duration_s)], stdin=subprocess.PIPE,
                                          stdout=subprocess.PIPE, text=True))
        time.sleep(1.5 + 0.05 * n)
        start = time.time() + 0.5
        for p in procs:
            p.stdin.write(f"{start}\n")
            p.stdin.flush()
        res = [json.loads(p.communicate(timeout=duration_s + 60)[0].strip().splitlines()[-1]) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        router.close()
    expected = n * (n - 1) * rate_hz * duration_s
    got = sum(r["received"] for r in res)
    return {"n": n, "rate_hz": rate_hz, "delivered_fraction": got / expected if expected else None,
            "latency_p50_ms": float(np.median([r["lat_p50_ms"] for r in res if r["lat_p50_ms"] is not None])),
            "latency_p99_ms": float(max(r["lat_p99_ms"] for r in res if r["lat_p99_ms"] is not None)),
            "cpu_pct_per_process": 100 * float(np.mean([r["cpu_s"] for r in res])) / duration_s,
            "rss_mb": float(np.mean([r["maxrss_mb"] for r in res]))}


def bench_up(quick: bool = False) -> dict[str, Any]:
    sizes = (7, 20) if quick else (7, 20, 40, 60)
    rates = (20.0,) if quick else (20.0, 50.0)
    duration = 5.0 if quick else 10.0
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            for rate in rates:
                sc = _scenario(n, rate, duration)
                s = run_up(sc, out=Path(tmp) / f"rt{n}x{int(rate)}", quiet=True, plots=False, ready_timeout_s=120)
                det = s["vehicles_detail"]
                row = {"n": n, "rate_hz": rate, "deadline_miss_rate": s["deadline_miss_rate"],
                       "state_age_p50_ms": s["state_age_p50_ms"], "state_age_p99_ms": s["state_age_p99_ms"],
                       "period_ms": 1e3 / rate, "startup_s": s["startup_s"],
                       # while running (Zenoh's threads included), and over the whole life of the process
                       "cpu_pct_per_vehicle": 100 * float(np.mean([(d["loop_cpu_s"] or 0) / (d["loop_s"] or 1) for d in det])),
                       "cpu_s_per_vehicle_total": float(np.mean([d["cpu_s"] or 0 for d in det])),
                       "rss_mb_per_vehicle": float(np.mean([d["maxrss_mb"] or 0 for d in det])),
                       "lateness_p99_ms": max((d["lateness_p99_ms"] or 0) for d in det)}
                rows.append(row)
                print(f"  realtime N = {n:3d} at {rate:4.0f} Hz: misses {100 * row['deadline_miss_rate']:6.2f}%  "
                      f"state age p50 {row['state_age_p50_ms']} ms p99 {row['state_age_p99_ms']} ms "
                      f"(period {row['period_ms']:.0f} ms)  lateness p99 {row['lateness_p99_ms']:.1f} ms  "
                      f"CPU {row['cpu_pct_per_vehicle']:.1f}%/vehicle running ({row['cpu_s_per_vehicle_total']:.2f} s in all)  "
                      f"RSS {row['rss_mb_per_vehicle']:.0f} MB  "
                      f"start-up {row['startup_s']:.2f} s", flush=True)
        seven = load_scenario(SCENARIOS / "seven.yaml").with_(clock="lockstep")
        if quick:
            seven = seven.with_(duration_s=10.0)
        t0 = time.monotonic()
        s = run_up(seven, out=Path(tmp) / "lockstep", quiet=True, plots=False)
        wall = time.monotonic() - t0
        run_s = wall - s["startup_s"]  # first tick to a complete run folder
        loop_s = max(d.get("loop_s") or 0.0 for d in s["vehicles_detail"]) or run_s  # first tick to last step
        lock = {"steps": seven.steps, "wall_s": wall, "startup_s": s["startup_s"], "loop_s": loop_s,
                "steps_per_s": seven.steps / loop_s, "speedup_vs_realtime": seven.duration_s / loop_s,
                "speedup_end_to_end": seven.duration_s / run_s}
        print(f"  lockstep seven.yaml: {seven.steps} steps in {loop_s:.2f} s ({lock['steps_per_s']:.0f} steps/s, "
              f"{lock['speedup_vs_realtime']:.1f}x real time; {lock['speedup_end_to_end']:.1f}x to the finished run "
              f"folder); start-up to first tick {s['startup_s']:.2f} s", flush=True)
    raw = []
    for n in sizes:
        for rate in rates:
            r = _raw(n, rate, duration)
            raw.append(r)
            print(f"  raw zenoh N = {n:3d} at {rate:4.0f} Hz: delivered {100 * r['delivered_fraction']:.1f}%  latency p50 "
                  f"{r['latency_p50_ms']:.2f} ms p99 {r['latency_p99_ms']:.2f} ms  CPU {r['cpu_pct_per_process']:.1f}%/process  "
                  f"RSS {r['rss_mb']:.0f} MB", flush=True)
    return {"realtime": rows, "lockstep": lock, "raw_zenoh": raw}

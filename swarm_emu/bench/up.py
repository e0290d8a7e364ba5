"""``swarm-emu bench up``: the multi-process emulator in real time and lockstep, beside bare Zenoh.

For N = 7, 20, 40, 60 at 20 and 50 Hz (real time, every vehicle in range of
every other): deadline-miss rate, state age p50/p99, CPU and RSS per vehicle,
start-up time; 40 at 50 Hz once more with --no-pin.  Then seven.yaml in
lockstep through the CLI (steps/s, times faster than real time; three runs and
one --no-pin), and the same message patterns over bare zenoh-python, placed as
``up`` places a swarm, as the ceilings.  Figures only; nothing passes or fails.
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

from swarm_emu.bench.figures import figure
from swarm_emu.scenario import load_scenario, parse_scenario, shipped
from swarm_emu.up.orchestrator import free_port, run_up
from swarm_emu.up.placement import PinnedSelf, pin, plan

__all__ = ["bench_up"]


def _scenario(n: int, rate_hz: float, duration_s: float, clock: str = "realtime"):
    return parse_scenario(
        {
            "name": f"bench{n}x{int(rate_hz)}",
            "seed": n,
            "duration_s": duration_s,
            "rate_hz": rate_hz,
            "clock": clock,
            "vehicles": {"count": n, "initial": {"box_m": [[-20, -20, 0], [20, 20, 20]], "speed_mps": 0.5}},
            "formation": {"shape": "grid", "unit_m": 5},
            "link": {"range_m": 1000},
        }
    )


def _raw(n: int, rate_hz: float, duration_s: float) -> dict[str, Any]:
    from link.zenoh_transport import open_router

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    placement = plan(list(range(1, n + 1)), embedded_router=True)  # placed as `up` places a swarm
    with PinnedSelf(placement.router_cpu if placement else None) as me:
        router = open_router(endpoint)
        me.again()
        try:
            return _raw_clients(n, rate_hz, duration_s, endpoint, placement)
        finally:
            router.close()


def _raw_clients(n: int, rate_hz: float, duration_s: float, endpoint: str, placement) -> dict[str, Any]:
    procs = []
    try:
        for i in range(n):
            procs.append(
                subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "swarm_emu.bench.raw",
                        endpoint,
                        "raw",
                        str(i + 1),
                        str(n),
                        str(rate_hz),
                        str(duration_s),
                    ],
                    stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE,
                    text=True,
                )
            )
            if placement:
                pin(procs[-1].pid, placement.vehicle_cpus[i + 1])
        time.sleep(1.5 + 0.05 * n)
        start = time.time() + 0.5
        for p in procs:
            assert p.stdin is not None  # (PIPE)
            p.stdin.write(f"{start}\n")
            p.stdin.flush()
        res = [json.loads(p.communicate(timeout=duration_s + 60)[0].strip().splitlines()[-1]) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    expected = n * (n - 1) * rate_hz * duration_s
    got = sum(r["received"] for r in res)
    return {
        "n": n,
        "rate_hz": rate_hz,
        "delivered_fraction": got / expected if expected else None,
        "latency_p50_ms": float(np.median([r["lat_p50_ms"] for r in res if r["lat_p50_ms"] is not None])),
        "latency_p99_ms": float(max(r["lat_p99_ms"] for r in res if r["lat_p99_ms"] is not None)),
        "cpu_pct_per_process": 100 * float(np.mean([r["cpu_s"] for r in res])) / duration_s,
        "rss_mb": float(np.mean([r["maxrss_mb"] for r in res])),
    }


def bench_up(quick: bool = False) -> dict[str, Any]:
    sizes = (7, 20) if quick else (7, 20, 40, 60)
    rates = (20.0,) if quick else (20.0, 50.0)
    duration = 5.0 if quick else 10.0
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cases = [(n, rate, True) for n in sizes for rate in rates] + ([] if quick else [(40, 50.0, False)])
        for n, rate, pinned in cases:
            sc = _scenario(n, rate, duration)
            s = run_up(
                sc,
                out=Path(tmp) / f"rt{n}x{int(rate)}{'' if pinned else 'u'}",
                quiet=True,
                plots=False,
                ready_timeout_s=120,
                pin=pinned,
            )
            det = s["vehicles_detail"]
            row = {
                "n": n,
                "rate_hz": rate,
                "pinned": pinned,
                "deadline_miss_rate": s["deadline_miss_rate"],
                "state_age_p50_ms": s["state_age_p50_ms"],
                "state_age_p99_ms": s["state_age_p99_ms"],
                "period_ms": 1e3 / rate,
                "startup_s": s["startup_s"],
                # while running (Zenoh's threads included), and over the whole life of the process
                "cpu_pct_per_vehicle": 100 * float(np.mean([(d["loop_cpu_s"] or 0) / (d["loop_s"] or 1) for d in det])),
                "cpu_s_per_vehicle_total": float(np.mean([d["cpu_s"] or 0 for d in det])),
                "rss_mb_per_vehicle": float(np.mean([d["maxrss_mb"] or 0 for d in det])),
                "lateness_p99_ms": max((d["lateness_p99_ms"] or 0) for d in det),
            }
            rows.append(row)
            print(
                f"  realtime N = {n:3d} at {rate:4.0f} Hz{'' if pinned else ' --no-pin'}: misses {100 * row['deadline_miss_rate']:6.2f}%  "
                f"state age p50 {figure(row['state_age_p50_ms'])} ms p99 {figure(row['state_age_p99_ms'])} ms "
                f"(period {row['period_ms']:.0f} ms)  lateness p99 {row['lateness_p99_ms']:.1f} ms  "
                f"CPU {row['cpu_pct_per_vehicle']:.1f}%/vehicle running ({row['cpu_s_per_vehicle_total']:.2f} s in all)  "
                f"RSS {row['rss_mb_per_vehicle']:.0f} MB  "
                f"start-up {row['startup_s']:.2f} s",
                flush=True,
            )
    lock = _lockstep_rows(quick)
    raw = []
    for n in sizes:
        for rate in rates:
            r = _raw(n, rate, duration)
            raw.append(r)
            print(
                f"  raw zenoh N = {n:3d} at {rate:4.0f} Hz: delivered {100 * r['delivered_fraction']:.1f}%  latency p50 "
                f"{r['latency_p50_ms']:.2f} ms p99 {r['latency_p99_ms']:.2f} ms  CPU {r['cpu_pct_per_process']:.1f}%/process  "
                f"RSS {r['rss_mb']:.0f} MB",
                flush=True,
            )
    r = json.loads(
        subprocess.run(
            [sys.executable, "-m", "swarm_emu.bench.raw", "lockstep", "7", "3000"],
            capture_output=True,
            text=True,
            timeout=300,
            check=True,
        )
        .stdout.strip()
        .splitlines()[-1]
    )
    r["speedup_vs_realtime_at_50_hz"] = r["rounds_per_s"] / 50.0
    print(
        f"  raw zenoh lockstep, 7 clients placed as up places them: {r['rounds_per_s']:.0f} rounds/s "
        f"({r['speedup_vs_realtime_at_50_hz']:.1f}x real time at 50 Hz)",
        flush=True,
    )
    return {"realtime": rows, "lockstep": lock, "raw_zenoh": raw, "raw_zenoh_lockstep": r}


def _lockstep_rows(quick: bool) -> dict[str, Any]:
    """seven.yaml in lockstep through the CLI, as a user runs it (a fresh process: the embedded router's
    Zenoh runtime is chosen for lockstep when it starts), several times (runs vary by +-10%), and once
    with --no-pin."""
    seven = load_scenario(shipped("seven.yaml"))
    duration = 10.0 if quick else seven.duration_s
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, extra in enumerate([[]] * (1 if quick else 3) + [["--no-pin"]]):
            out = Path(tmp) / f"ls{i}"
            t0 = time.monotonic()
            code = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "swarm_emu",
                    "up",
                    str(shipped("seven.yaml")),
                    "--clock",
                    "lockstep",
                    "--duration-s",
                    str(duration),
                    "--quiet",
                    "--no-plots",
                    "--out",
                    str(out),
                    *extra,
                ],
                timeout=600,
            ).returncode
            if code not in (0, 1):  # 1: an expectation failed (a --quick run is too short to converge)
                raise RuntimeError(f"lockstep run exited with status {code}; see {out}")
            wall = time.monotonic() - t0
            s = json.loads((out / "summary.json").read_text())
            loop_s = max(d.get("loop_s") or 0.0 for d in s["vehicles_detail"])  # first tick to last step
            run = {
                "pinned": not extra,
                "loop_s": loop_s,
                "speedup_vs_realtime": duration / loop_s,
                "startup_s": s["startup_s"],
                "speedup_end_to_end": duration / (wall - s["startup_s"]),
                "bit_equal_to_sim_checked_by": "tests/test_up.py",
            }
            runs.append(run)
            print(
                f"  lockstep seven.yaml{' --no-pin' if extra else ''}: {round(duration * seven.rate_hz)} steps in "
                f"{loop_s:.2f} s ({run['speedup_vs_realtime']:.1f}x real time; {run['speedup_end_to_end']:.1f}x to "
                f"the finished run folder); start-up to first tick {s['startup_s']:.2f} s",
                flush=True,
            )
    pinned = [r["speedup_vs_realtime"] for r in runs if r["pinned"]]
    return {"runs": runs, "speedup_median": float(np.median(pinned)), "speedup_range": [min(pinned), max(pinned)]}

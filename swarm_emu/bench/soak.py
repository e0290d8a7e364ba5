"""``swarm-emu bench soak``: a long real-time run at scale, and whether it holds to its end.

A 20-second bench does not see what happens after two minutes: a queue that fills, memory that grows,
a swarm that falls behind and never catches up.  This runs 40 vehicles at 50 Hz over MAVLink/UDP with
``bench scale``'s lossy link (20 ms + N(0, 2 ms) delay, 5 % Bernoulli loss) for 10 minutes (``--quick``:
20 vehicles for one minute), then reads the run's ``summary.json``:

    the whole run       deadline misses, state-age p99, CPU per vehicle per step, the books
    memory              RSS and PSS per vehicle, how much the RSS grew from the first hundredth of the run
                        to the last (``memory.rss_growth_pct``), the machine's memory left
    minute by minute    from ``health_series``: the misses of the steps run in it, the worst vehicle's
                        share, the worst state-age p99, queue drops, RSS

The run folder is a temporary one (ten minutes of 40 vehicles' link decisions are about 1.5 GB).
Figures only; nothing passes or fails.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from swarm_emu.bench.figures import figure
from swarm_emu.bench.scale import LOSSY, _scenario
from swarm_emu.up.orchestrator import run_up

__all__ = ["bench_soak", "minutes"]


def minutes(summary: dict[str, Any], every_s: float = 60.0) -> list[dict[str, Any]]:
    """The run's health and memory series, a row per ``every_s`` of it: misses (% of the steps run in it:
    the mean over its buckets, each a hundredth of the run), the worst state-age p99 (ms), queue drops,
    the mean RSS (MB)."""
    health = summary.get("health_series") or {}
    rows = health.get("rows") or []
    rss = {round(t, 6): mean for t, mean, _ in (summary.get("memory") or {}).get("rss_series_mb") or []}
    out: list[dict[str, Any]] = []
    for t, misses, _, age, dropped in rows:
        k = int(t // every_s)
        if not out or out[-1]["k"] != k:
            out.append(
                {"k": k, "t_s": k * every_s, "misses": [], "age_p99_max_ms": None, "queue_dropped": 0, "rss": []}
            )
        row = out[-1]
        if misses is not None:
            row["misses"].append(misses)
        if age is not None:
            row["age_p99_max_ms"] = max(age, row["age_p99_max_ms"] or age)
        row["queue_dropped"] += dropped
        if round(t, 6) in rss:
            row["rss"].append(rss[round(t, 6)])
    return [
        {
            "t_s": r["t_s"],
            "misses_pct": float(np.mean(r["misses"])) if r["misses"] else None,
            "age_p99_max_ms": r["age_p99_max_ms"],
            "queue_dropped": r["queue_dropped"],
            "rss_mb": float(np.mean(r["rss"])) if r["rss"] else None,
        }
        for r in out
    ]


def bench_soak(quick: bool = False) -> dict[str, Any]:
    n, rate, duration = (20, 50.0, 60.0) if quick else (40, 50.0, 600.0)
    sc = _scenario(n, rate, duration, "mavlink", LOSSY, [])
    print(f"  {n} x {rate:.0f} Hz over MAVLink/UDP, the lossy link, {duration:.0f} s in real time ...", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        s = run_up(sc, out=Path(tmp) / "soak", quiet=True, plots=False, mcap=False, ready_timeout_s=120)
    det = s["vehicles_detail"]
    cpu = float(np.mean([(d["loop_cpu_s"] or 0) / (d["loop_s"] or 1) for d in det]))
    mem = s["memory"]
    result = {
        "n": n,
        "rate_hz": rate,
        "duration_s": duration,
        "misses_pct": 100 * s["deadline_miss_rate"],
        "age_p99_ms": s["state_age_p99_ms"],
        "cpu_ms_per_step": 1e3 * cpu / rate,
        "balanced": s["link_accounting"]["balanced"],
        "rss_mb_per_vehicle": (mem.get("rss_mb") or {}).get("mean"),
        "pss_mb_per_vehicle": (mem.get("pss_mb") or {}).get("mean"),
        "rss_growth_pct": mem.get("rss_growth_pct"),
        "machine_available_mb": mem.get("machine_available_mb"),
        "minutes": minutes(s, 60.0 if not quick else 10.0),
    }
    print(
        f"  whole run: misses {result['misses_pct']:.2f}%  age p99 {figure(result['age_p99_ms'])} ms  "
        f"CPU {result['cpu_ms_per_step']:.2f} ms/step  books {'balanced' if result['balanced'] else 'UNBALANCED'}",
        flush=True,
    )
    print(
        f"  memory: RSS {figure(result['rss_mb_per_vehicle'])} MB/vehicle (grew {figure(result['rss_growth_pct'])}% "
        f"over the run), PSS {figure(result['pss_mb_per_vehicle'])} MB/vehicle, "
        f"{figure(result['machine_available_mb'], 0)} MB of the machine left",
        flush=True,
    )
    for m in result["minutes"]:
        print(
            f"  from {m['t_s']:5.0f} s: misses {figure(m['misses_pct'], 2)}%  worst age p99 {figure(m['age_p99_max_ms'])} ms  "
            f"queue drops {m['queue_dropped']}  RSS {figure(m['rss_mb'])} MB",
            flush=True,
        )
    return result

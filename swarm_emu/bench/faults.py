"""``swarm-emu bench faults``: what a fault schedule costs a real-time swarm, and how precisely it happens.

    onset       how late each process-fault action (SIGKILL, SIGSTOP, SIGCONT, a new process) happens
                after its stated time (start_wall + k h), p50/p99/max over every action of the runs; link
                and vehicle faults start on their step by construction (their onset error is that step's
                lateness, in the deadline figures)
    overhead    N = 40 at 50 Hz, every vehicle in range of every other, with no faults and then with a
                schedule (a partition that heals, a wrong position, a thruster cut, a freeze, two
                restarts and a kill that comes back): deadline misses of both, interleaved
    rejoin      each new process's start to the first frame it sends (for a restart: its SIGKILL to that
                frame; a kill's down time is the scenario's, not counted)

Figures only; nothing passes or fails (targets: onset p99 under one control period; no more than 0.5
percentage points of extra misses; a restarted vehicle sending again within 1 s).
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from swarm_emu.scenario import parse_scenario
from swarm_emu.up.orchestrator import run_up

__all__ = ["bench_faults"]


def _scenario(n: int, duration_s: float, faults: list[dict]) -> Any:
    return parse_scenario(
        {
            "name": f"faults{n}",
            "seed": n,
            "duration_s": duration_s,
            "rate_hz": 50.0,
            "clock": "realtime",
            "vehicles": {"count": n, "initial": {"box_m": [[-20, -20, 0], [20, 20, 20]], "speed_mps": 0.5}},
            "formation": {"shape": "grid", "unit_m": 5},
            "link": {"range_m": 1000},
            "limits": {"max_accel_mps2": 2.0},
            "mavlink": {"gcs": "none"},
            "faults": faults,
        }
    )


def schedule(n: int, duration_s: float) -> list[dict]:
    """Faults spread over the run, every kind that keeps the fast path, and the process faults."""
    d = duration_s
    half = list(range(1, n // 2 + 1))
    return [
        {"type": "partition", "at_s": 0.2 * d, "duration_s": 0.2 * d, "groups": [half]},
        {"type": "wrong", "at_s": 0.3 * d, "duration_s": 0.1 * d, "vehicles": [n], "bias_m": [3, 0, 0]},
        {"type": "thruster", "at_s": 0.5 * d, "duration_s": 0.1 * d, "vehicles": [2], "fraction": 0.2},
        {"type": "freeze", "at_s": 0.35 * d, "duration_s": 0.1 * d, "vehicles": [3]},
        {"type": "restart", "at_s": 0.45 * d, "vehicles": [4]},
        {"type": "restart", "at_s": 0.65 * d, "vehicles": [5]},
        {"type": "kill", "at_s": 0.7 * d, "duration_s": 0.1 * d, "vehicles": [6]},
    ]


def _run(sc, out: Path) -> dict[str, Any]:
    s = run_up(sc, out=out, quiet=True, plots=False, force=True)
    pf = s.get("process_faults") or {}
    late = [a["late_ms"] for a in pf.get("actions", []) if a.get("late_ms") is not None]
    return {
        "miss_rate": s["deadline_miss_rate"],
        "age_p99_ms": s["state_age_p99_ms"],
        "late_ms": late,
        # a new process's start to its first frame (a restart's kill is its start; a kill's down time is not counted)
        "rejoin_s": [
            r["start_to_first_frame_s"] for r in pf.get("rejoins", []) if r.get("start_to_first_frame_s") is not None
        ],
        "died": s["died"],
        "steps": sum(d.get("steps") or 0 for d in s["vehicles_detail"]),
    }


def bench_faults(quick: bool = False) -> dict[str, Any]:
    n = 7 if quick else 40
    duration = 8.0 if quick else 20.0
    rounds = 1 if quick else 2
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="swarm-emu-bench-faults-") as tmp:
        for r in range(rounds):  # interleaved: the machine's mood falls on both alike
            for label, faults in (("none", []), ("schedule", schedule(n, duration))):
                res = _run(_scenario(n, duration, faults), Path(tmp) / f"{label}-{r}")
                res.update(case=label, round=r, n=n)
                rows.append(res)
                extra = (
                    f", onset late p50 {np.percentile(res['late_ms'], 50):.2f} / p99 "
                    f"{np.percentile(res['late_ms'], 99):.2f} ms over {len(res['late_ms'])} actions, "
                    f"new process to first frame {', '.join(f'{x:.3f}' for x in res['rejoin_s'])} s"
                    if res["late_ms"]
                    else ""
                )
                print(
                    f"  {n} x 50 Hz, {label:8s} (round {r + 1}): misses {100 * res['miss_rate']:.2f}%, "
                    f"state age p99 {res['age_p99_ms']} ms{extra}",
                    flush=True,
                )
    late = [x for row in rows for x in row["late_ms"]]
    rejoin = [x for row in rows for x in row["rejoin_s"]]
    base = [row["miss_rate"] for row in rows if row["case"] == "none"]
    sched = [row["miss_rate"] for row in rows if row["case"] == "schedule"]
    out: dict[str, Any] = {
        "runs": rows,
        "onset_late_ms": {
            "p50": float(np.percentile(late, 50)),
            "p99": float(np.percentile(late, 99)),
            "max": max(late),
            "n": len(late),
        }
        if late
        else None,
        "extra_miss_points": 100 * (float(np.mean(sched)) - float(np.mean(base))),
        "kill_to_first_frame_s": {"max": max(rejoin), "median": float(np.median(rejoin))} if rejoin else None,
    }
    print(
        f"  onset: p50 {out['onset_late_ms']['p50']:.2f} ms, p99 {out['onset_late_ms']['p99']:.2f} ms (target: "
        f"under one period, 20 ms); extra misses {out['extra_miss_points']:+.2f} points (target <= 0.5); "
        f"new process to first frame max {out['kill_to_first_frame_s']['max']:.3f} s (target < 1 s)",
        flush=True,
    )
    return out

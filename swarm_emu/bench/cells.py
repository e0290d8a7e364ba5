"""``swarm-emu bench cells``: swarms larger than their range, in real time, with range-limited delivery.

    field     120 vehicles at 20 Hz over a 300 m field, range 30 m, the lossy link of ``bench scale``
              (20 ms + N(0, 2 ms), 5 % Bernoulli loss), ``link.cells`` on: over MAVLink/UDP (per-cell
              multicast groups) and over Zenoh (per-cell keys); and once the same swarm without cells
              (every frame to every vehicle: the N-squared fan-out cells remove)
    full      80 vehicles at 50 Hz over UDP, ideal link, every vehicle in range of every other

``--quick``: 60 vehicles over a 210 m field, one round, no full fan-out.  Per case and round: deadline
misses, state-age p99, CPU per vehicle per step, frames heard per vehicle per step, PSS per vehicle and
the machine's memory left; medians and spreads over the rounds.  Figures only; nothing passes or fails.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from swarm_emu.bench.figures import figure
from swarm_emu.bench.scale import LOSSY, _line, _run, _scenario, _spread
from swarm_emu.scenario import parse_scenario

__all__ = ["bench_cells", "field_scenario"]

RANGE_M = 30.0
DENSITY_PER_M2 = 120 / 300.0**2  # the field's: 120 vehicles over 300 m x 300 m


def field_scenario(n: int, rate_hz: float, duration_s: float, transport: str, *, cells: bool, lossy: bool = True):
    """n vehicles at the field's density (120 over 300 m x 300 m) on a jittered square grid whose spacing
    is under the 30 m range (so the swarm is connected, with about four neighbours each), near their
    formation (H = the grid); the lossy link, range-limited delivery on if ``cells``."""
    per_row = math.ceil(math.sqrt(n))
    spacing = min(math.sqrt(1 / DENSITY_PER_M2), 0.9 * RANGE_M)
    k = np.arange(n)
    grid = np.column_stack([k % per_row, k // per_row, np.full(n, 10.0 / spacing)]) * spacing
    grid[:, :2] -= grid[:, :2].mean(axis=0)
    rng = np.random.default_rng(n)
    pos = grid + rng.uniform(-1.0, 1.0, size=grid.shape)
    link: dict[str, Any] = {**LOSSY, "range_m": RANGE_M} if lossy else {"range_m": RANGE_M}
    if cells:
        link["cells"] = {"margin_m": 2.0}
    return parse_scenario(
        {
            "name": f"field{n}x{int(rate_hz)}",
            "seed": n,
            "duration_s": duration_s,
            "rate_hz": rate_hz,
            "clock": "realtime",
            "transport": transport,
            "vehicles": {
                "count": n,
                "initial": [{"position_m": p, "velocity_mps": [0.0, 0.0, 0.0]} for p in pos.tolist()],
            },
            "formation": {"offsets_m": grid.tolist()},
            "limits": {"max_speed_mps": 2.0},
            "link": link,
            **({"mavlink": {"gcs": "none"}} if transport == "mavlink" else {}),
        }
    )


def bench_cells(quick: bool = False) -> dict[str, Any]:
    n, rate = (60, 20.0) if quick else (120, 20.0)
    duration = 10.0 if quick else 20.0
    rounds = 1 if quick else 3
    cases: dict[str, Any] = {
        "cells mavlink": lambda: field_scenario(n, rate, duration, "mavlink", cells=True),
        "cells zenoh": lambda: field_scenario(n, rate, duration, "zenoh", cells=True),
    }
    once: dict[str, Any] = {}
    if not quick:
        once["no cells mavlink"] = lambda: field_scenario(n, rate, duration, "mavlink", cells=False)
        cases["full 80x50 mavlink"] = lambda: _scenario(80, 50.0, duration, "mavlink", {"range_m": 1000}, [])
    rows: dict[str, list[dict[str, Any]]] = {}
    results: dict[str, Any] = {"n": n, "rate_hz": rate, "duration_s": duration, "rounds": rounds, "cases": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(rounds):
            for name, make in list(cases.items()) + (list(once.items()) if r == 0 else []):
                sc = make()
                row = _run(sc, Path(tmp) / f"{name.replace(' ', '-')}-{r}")
                rows.setdefault(name, []).append(row)
                print(
                    f"  round {r + 1}/{rounds} {sc.count} x {sc.rate_hz:.0f} Hz {name:20s}: misses "
                    f"{row['misses_pct']:6.2f}%  age p99 {figure(row['age_p99_ms'])} ms  CPU "
                    f"{row['cpu_ms_per_step']:.2f} ms/step  heard {row['heard_per_step']:.1f} frames/step  PSS "
                    f"{figure(row['pss_mb_per_vehicle'])} MB/vehicle  memory left {row['machine_available_mb']:,.0f} MB",
                    flush=True,
                )
    print(f"  {duration:.0f} s, {rounds} round(s), medians [min-max]:")
    for name, rs in rows.items():
        print(f"  {_line(name, rs)}", flush=True)
        results["cases"][name] = {
            "rounds": rs,
            **{
                k: _spread(rs, k)
                for k in ("misses_pct", "age_p99_ms", "cpu_ms_per_step", "heard_per_step", "pss_mb_per_vehicle")
            },
        }
    return results

"""``swarm-emu bench mcap``: what run.mcap costs a whole ``sim`` command, in wall time and bytes.

Each case is the command a user runs, timed from outside (``swarm-emu sim FILE --out DIR -q --no-plots``),
with run.mcap and with ``--no-mcap``, the two interleaved round after round so that a noisy machine
weighs on both alike: circle-twenty.yaml (20 vehicles, 60 s at 50 Hz) and a 1,000-vehicle lattice
(2 s at 50 Hz, about 6 neighbours each).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["bench_mcap"]


def _case(tmp: Path, name: str) -> Path:
    from swarm_emu.bench.lattice import lattice_scenario
    from swarm_emu.scenario import shipped
    from swarm_emu.scenario.load import scenario_yaml

    if name == "circle-twenty":
        return Path(shipped("circle-twenty.yaml"))
    p = tmp / "lattice1000.yaml"
    p.write_text(scenario_yaml(lattice_scenario(1000, duration_s=2.0)), encoding="utf-8")
    return p


def _run(scenario: Path, out: Path, mcap: bool) -> tuple[float, int]:
    cmd = [sys.executable, "-m", "swarm_emu", "sim", str(scenario), "--out", str(out), "-q", "--no-plots", "--force"]
    t0 = time.perf_counter()
    done = subprocess.run(cmd + ([] if mcap else ["--no-mcap"]), capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if not (out / "summary.json").exists():
        raise RuntimeError(f"{' '.join(cmd)} failed: {done.stderr[-500:]}")
    f = out / "run.mcap"
    return wall, f.stat().st_size if f.exists() else 0


def bench_mcap(quick: bool = False) -> dict[str, Any]:
    rounds = 1 if quick else 3
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="swarm-emu-bench-mcap-") as tmp_name:
        tmp = Path(tmp_name)
        for name in ("circle-twenty", "lattice-1000"):
            sc = _case(tmp, name)
            walls: dict[str, list[float]] = {"mcap": [], "no_mcap": []}
            size = 0
            for _ in range(rounds):
                for case in ("no_mcap", "mcap"):
                    wall, nbytes = _run(sc, tmp / f"{name}-{case}", case == "mcap")
                    walls[case].append(wall)
                    size = max(size, nbytes)
            traj = (tmp / f"{name}-mcap" / "trajectory.csv").stat().st_size
            row: dict[str, Any] = {
                k: {"min": min(v), "median": float(np.median(v)), "max": max(v)} for k, v in walls.items()
            }
            row.update(
                mcap_bytes=size,
                trajectory_csv_bytes=traj,
                extra_s_median=row["mcap"]["median"] - row["no_mcap"]["median"],
            )
            out[name] = row
            print(
                f"  {name:14s}: sim {row['no_mcap']['median']:.2f} s without run.mcap, {row['mcap']['median']:.2f} s "
                f"with (+{row['extra_s_median']:.2f} s, median of {rounds}); run.mcap {size / 1e6:.1f} MB "
                f"(trajectory.csv {traj / 1e6:.1f} MB)",
                flush=True,
            )
    return out

"""``swarm-emu bench e2e``: what a user waits for, timed as whole processes from the shell.

Each command runs ``runs`` times (5 by default) as its own ``python -m swarm_emu`` process, into a
fresh folder; printed are the median and the spread (min-max) of the wall time, and for ``up`` the
scenario's duration over it (times real time).  Figures, not pass/fail: these machines are noisy.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from swarm_emu.scenario import load_scenario, shipped

__all__ = ["bench_e2e", "COMMANDS"]

# name: (arguments after `swarm-emu`, scenario) - the commands of issue 9's targets
COMMANDS: dict[str, tuple[list[str], str]] = {
    "sim seven.yaml --no-plots": (["sim", "{scenario}", "--no-plots", "-q"], "seven.yaml"),
    "up seven.yaml --clock lockstep --no-plots": (
        ["up", "{scenario}", "--clock", "lockstep", "-q", "--no-plots"],
        "seven.yaml",
    ),
}


def time_command(args: list[str], runs: int) -> list[float]:
    """Wall times (s) of ``runs`` whole-process runs of ``swarm-emu ARGS --out <fresh folder>``."""
    walls = []
    with tempfile.TemporaryDirectory(prefix="swarm-emu-e2e-") as tmp:
        for i in range(runs):
            out = Path(tmp) / f"run{i}"
            t0 = time.perf_counter()
            done = subprocess.run(
                [sys.executable, "-m", "swarm_emu", *args, "--out", str(out)],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                text=True,
            )
            walls.append(time.perf_counter() - t0)
            if done.returncode not in (0, 1):
                raise RuntimeError(f"swarm-emu {' '.join(args)} exited {done.returncode}: {done.stderr.strip()}")
    return walls


def bench_e2e(quick: bool = False) -> dict[str, Any]:
    runs = 2 if quick else 5
    rows = []
    for name, (args, scenario) in COMMANDS.items():
        path = shipped(scenario)
        duration_s = load_scenario(path).duration_s
        walls = time_command([a.replace("{scenario}", str(path)) for a in args], runs)
        med = statistics.median(walls)
        rows.append(
            {
                "command": f"swarm-emu {name}",
                "runs": runs,
                "median_s": med,
                "min_s": min(walls),
                "max_s": max(walls),
                "scenario_s": duration_s,
                "times_real_time": duration_s / med,
            }
        )
        speed = f", {duration_s / med:.1f}x real time" if args[0] == "up" else ""
        print(
            f"  swarm-emu {name}: median {med:.2f} s (min {min(walls):.2f}, max {max(walls):.2f}; {runs} runs){speed}",
            flush=True,
        )
    return {"e2e": rows}

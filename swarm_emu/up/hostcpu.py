"""The host's CPU over a run, as /proc/stat counts it: how busy its cores were, and how much of their time
the hypervisor of a virtual machine gave to others (``steal``).

A real-time run's wall-clock figures (deadline misses, state ages) are only as good as the CPU it was
given: a virtual machine whose host takes its cores for tens of milliseconds at a time misses deadlines
that no code of the run could keep.  summary.json says so (``host_cpu``), so a reader can tell a run that
was slow from a machine that was taken from.  Linux only; elsewhere the figures are None.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

__all__ = ["CpuTimes", "read_cpu_times", "cpu_between", "STEAL_NOTABLE_PCT"]

STEAL_NOTABLE_PCT = 1.0  # steal above this is said at the end of a run (and in its events)


@dataclass(frozen=True)
class CpuTimes:
    """The whole machine's CPU time so far, in clock ticks: all of it, what was busy, what was stolen."""

    total: int
    busy: int
    steal: int


def read_cpu_times(path: Path = Path("/proc/stat")) -> CpuTimes | None:
    """The machine's CPU times now (the first, summed ``cpu`` line), or None where there is no such file."""
    try:
        with open(path, encoding="ascii") as f:
            first = f.readline().split()
    except OSError:
        return None
    if not first or first[0] != "cpu":
        return None
    # user nice system idle iowait irq softirq steal [guest guest_nice]: guest time is already in user
    ticks = [int(x) for x in first[1:9]] + [0] * max(0, 9 - len(first))
    user, nice, system, idle, iowait, irq, softirq, steal = ticks[:8]
    return CpuTimes(total=sum(ticks[:8]), busy=user + nice + system + irq + softirq, steal=steal)


def cpu_between(a: CpuTimes | None, b: CpuTimes | None) -> dict[str, float | int | None]:
    """How the machine's cores were used between two readings: ``busy_pct`` and ``steal_pct`` of all
    their time (100 = every core), and the number of cores."""
    cores = os.cpu_count()
    if a is None or b is None or b.total <= a.total:
        return {"cores": cores, "busy_pct": None, "steal_pct": None}
    span = b.total - a.total
    return {
        "cores": cores,
        "busy_pct": round(100.0 * (b.busy - a.busy) / span, 2),
        "steal_pct": round(100.0 * (b.steal - a.steal) / span, 2),
    }

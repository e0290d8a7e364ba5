"""What a process reads about itself."""

from __future__ import annotations

import resource

__all__ = ["peak_rss_mb", "memory_mb", "available_mb"]


def peak_rss_mb() -> float:
    """This process's peak resident set (MB): VmHWM, which starts afresh at exec.  getrusage's ru_maxrss
    does not (Linux carries it over from the parent across fork and exec: children of a big process
    all reported its size)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def memory_mb() -> dict[str, float | None]:
    """This process's memory now (MB) as the kernel accounts it (/proc/self/smaps_rollup): ``rss`` (every
    page it maps that is resident), ``pss`` (each page divided by the processes that share it: the
    processes' PSS add up to what they use together) and ``uss`` (pages no other process maps: what
    ending it gives back).  A vehicle forked from the fork server shares most of its pages with it and
    with every other vehicle, so its RSS overstates it several times.  Reading it walks every mapping
    (~0.5-1 ms): at the end of a run, not per step."""
    out: dict[str, float | None] = {"rss_mb": None, "pss_mb": None, "uss_mb": None}
    try:
        with open("/proc/self/smaps_rollup") as f:
            kb = {k: int(v.split()[0]) for k, _, v in (line.partition(":") for line in f) if v.strip().endswith("kB")}
    except (OSError, ValueError):
        return out
    out["rss_mb"] = kb.get("Rss", 0) / 1024.0
    out["pss_mb"] = kb.get("Pss", 0) / 1024.0
    out["uss_mb"] = (kb.get("Private_Clean", 0) + kb.get("Private_Dirty", 0)) / 1024.0
    return out


def available_mb() -> float | None:
    """The machine's memory available for new work (MemAvailable, MB)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError):
        pass
    return None

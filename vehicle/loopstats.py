"""What a vehicle loop measures of itself: rings of recent values (lateness, delivery error) and
their percentiles, kept cheap enough for every step of forty vehicles on two cores."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vehicle.kernels import ring_lags_k

__all__ = ["Ring", "LoopStats", "quantiles", "ms"]


def quantiles(a: np.ndarray, qs: tuple[float, ...] = (50.0, 99.0)) -> list[float | None]:
    """Percentiles, linearly interpolated (numpy's default method), from one sort: np.percentile costs
    ~50 us a call, and a status takes six."""
    if not a.size:
        return [None] * len(qs)
    s = np.sort(a)
    n = len(s)
    out: list[float | None] = []
    for q in qs:
        pos = (n - 1) * q / 100.0
        lo = int(pos)
        hi = min(lo + 1, n - 1)
        out.append(float(s[lo] + (s[hi] - s[lo]) * (pos - lo)))
    return out


class Ring:
    """The last ``size`` values of a series, in a numpy ring (appending is a slice copy, not a list)."""

    def __init__(self, size: int):
        self._a = np.empty(size)
        self.count = 0  # values ever added

    def add(self, x: float) -> None:
        self._a[self.count % self._a.shape[0]] = x
        self.count += 1

    def extend(self, xs: np.ndarray) -> None:
        size = self._a.shape[0]
        xs = np.asarray(xs, dtype=float)
        if len(xs) > size:  # only the newest size values stay
            self.count += len(xs) - size
            xs = xs[-size:]
        i = self.count % size
        head = min(len(xs), size - i)
        self._a[i : i + head] = xs[:head]
        self._a[: len(xs) - head] = xs[head:]
        self.count += len(xs)

    def extend_lags(self, now_us: float, at_us: np.ndarray) -> None:
        """``extend(now_us * 1e-6 - at_us * 1e-6)``, in one compiled call (at_us: int64 microseconds)."""
        self.count = int(ring_lags_k(self._a, self.count, now_us, at_us))

    def last(self, n: int | None = None) -> np.ndarray:
        """The newest n values (all held if None), oldest first."""
        held = min(self.count, self._a.shape[0])
        n = held if n is None else min(n, held)
        return self._a[np.arange(self.count - n, self.count) % self._a.shape[0]]

    def quantiles(self, n: int | None = None) -> list[float | None]:
        """p50 and p99 of the newest n values (all held if None)."""
        return quantiles(self.last(n))

    def max(self) -> float | None:
        v = self.last()
        return float(v.max()) if v.size else None


@dataclass
class LoopStats:
    """A vehicle loop's counters: steps, deadline misses, lateness and delivery-error rings, resends,
    the longest lockstep wait."""

    steps: int = 0
    misses: int = 0
    lateness_s: Ring = field(default_factory=lambda: Ring(40_000))
    resends: int = 0
    stall_s: float = 0.0
    delivery_err_s: Ring = field(default_factory=lambda: Ring(40_000))  # real time: used - modelled delivery time
    worst_lateness_s: float = 0.0
    worst_k: int = -1
    skipped: int = 0  # real time: steps passed over after the process did not run at all (SIGSTOP)


def ms(x: float | None) -> float | None:
    return None if x is None else round(1e3 * x, 3)


_statm: tuple[int, int] | None = None  # (pid, fd) of /proc/self/statm kept open: /proc/self is the opener's


def rss_now_mb() -> float | None:
    """This process's resident set now (MB), from /proc/self/statm, kept open and read again in place:
    3 us, against 26 us opened each time, fit for every status message (smaps_rollup's PSS costs a
    millisecond: the run's end reads that).  A fork opens its own, and closes the one it inherited."""
    import os

    global _statm
    pid = os.getpid()
    try:
        if _statm is None or _statm[0] != pid:
            if _statm is not None:
                os.close(_statm[1])
            _statm = (pid, os.open("/proc/self/statm", os.O_RDONLY | os.O_CLOEXEC))
        fd = _statm[1]
        return int(os.pread(fd, 128, 0).split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1048576.0
    except (OSError, ValueError, IndexError):
        return None

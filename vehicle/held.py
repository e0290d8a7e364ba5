"""The frames an ideal link holds for a vehicle: heard, admitted, not yet due (their sample time is ahead
of the receiver's step).  ``kernels.control_k`` settles them at the step, ``framing.receive_k`` adds to
them as frames come in; both take the arrays and the count, and return the new count.

    HeldFrames   sample usec, slot and wire fields of the first ``n`` frames; room, append, drop
"""

from __future__ import annotations

import numpy as np

__all__ = ["HeldFrames"]


class HeldFrames:
    """The first ``n`` rows of ``usec`` (int64), ``slot`` (int64) and ``fields`` ((cap, 13) float)."""

    def __init__(self, cap: int):
        self.usec, self.slot, self.fields = self._arrays(cap)
        self.n = 0

    @staticmethod
    def _arrays(cap: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.empty(cap, dtype=np.int64), np.empty(cap, dtype=np.int64), np.empty((cap, 13))

    def room(self, m: int, cap: int | None = None) -> None:
        """Room for m more (grown to ``cap``, or twice what is needed, if short)."""
        if self.n + m <= len(self.usec):
            return
        n, (u, sl, f) = self.n, self._arrays(cap if cap is not None and cap >= self.n + m else 2 * (self.n + m))
        u[:n], sl[:n], f[:n] = self.usec[:n], self.slot[:n], self.fields[:n]
        self.usec, self.slot, self.fields = u, sl, f

    def append(self, usec: np.ndarray, slot: np.ndarray, fields: np.ndarray) -> None:
        m = len(usec)
        self.room(m)
        n = self.n
        self.usec[n : n + m], self.slot[n : n + m], self.fields[n : n + m] = usec, slot, fields
        self.n = n + m

    def drop(self, hit: np.ndarray) -> int:
        """The frames where ``hit`` (over the n held) removed, the rest kept in order; how many."""
        n = self.n
        stay = ~hit
        m = int(stay.sum())
        for buf in (self.usec, self.slot, self.fields):
            buf[:m] = buf[:n][stay]
        self.n = m
        return n - m

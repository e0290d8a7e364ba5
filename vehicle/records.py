"""What a vehicle keeps of its own run: the age of each state it used (AgeLog) and its own samples
not yet taken by the recorder (Samples).  Pure numpy; bounded (AgeLog's ring) or emptied at every
flush (Samples).  ``Recorder``: where the loop writes them (the process entry gives a file-backed one)."""

from __future__ import annotations

import numpy as np

__all__ = ["AgeLog", "Samples", "Recorder", "RX_DTYPE"]

# a frame a comms stack under test delivered, as a vehicle records it (vehicles/<id>.rx.bin) and
# swarm_emu.stack.measure reads it: receive time (ns, wall clock), sample time (us, -1 unless an intact
# ODOMETRY), length, the sysid and seq it claims, vehicle.framing's code for it
RX_DTYPE = np.dtype([("ns", "<i8"), ("tus", "<i8"), ("len", "<u2"), ("sysid", "u1"), ("seq", "u1"), ("code", "i1")])


class AgeLog:
    """Age of information per sender slot at each step it was used (``kernels.control_k`` keeps it):
    exact count, mean and max over the run; the ages of the last ``keep`` steps in a ring of float32
    rows (NaN: not used), with how late each step ran in real time (``lag``), so the wall-clock age
    of a state when used is its row value plus the lag."""

    def __init__(self, n_slots: int, keep: int | None = None):
        if keep is None:  # at most ~1.6 MB a vehicle, whatever the swarm's size
            keep = min(20000, max(512, 400_000 // max(1, n_slots)))
        self.tally = np.zeros((3, n_slots))  # count, sum, max
        self.tally[2] = -np.inf
        self.ring = np.empty((keep, n_slots), dtype=np.float32)  # rows are written whole before being read
        self.lag = np.zeros(keep)
        self.rows = 0  # rows ever written

    def next_row(self) -> int:
        row = self.rows % self.ring.shape[0]
        self.rows += 1
        return row

    def _last(self, n: int | None) -> np.ndarray:
        held = min(self.rows, self.ring.shape[0])
        n = held if n is None else min(n, held)
        return np.arange(self.rows - n, self.rows) % self.ring.shape[0]

    def recent_ages(self, steps: int | None = None, wall: bool = True) -> np.ndarray:
        """Ages (s) of every state used in the last ``steps`` steps (all held if None); wall-clock
        (plus each step's lag) unless ``wall`` is False."""
        idx = self._last(steps)
        a = self.ring[idx].astype(np.float64)
        if wall:
            a += self.lag[idx, None]
        return a[~np.isnan(a)]

    def summary(self, ids: np.ndarray) -> dict[int, dict]:
        """{sender id: {n, mean_s, p99_s, max_s}} (sim time) for every sender ever used; p99_s over the
        steps still held (None if the sender was used only before them)."""
        ring = self.ring[self._last(None)]
        out = {}
        n, total, mx = self.tally
        for j in np.flatnonzero(n):
            col = ring[:, j]
            col = col[~np.isnan(col)]
            out[int(ids[j])] = {
                "n": int(n[j]),
                "mean_s": float(total[j] / n[j]),
                "p99_s": float(np.percentile(col.astype(np.float64), 99)) if col.size else None,
                "max_s": float(mx[j]),
            }
        return out


class Samples:
    """The vehicle's own samples (t, eta, eta_dot) not yet taken by the recorder, as rows of 13."""

    def __init__(self, capacity: int = 1024):
        self.rows = np.empty((capacity, 13))
        self.n = 0

    def next_row(self) -> np.ndarray:
        if self.n == self.rows.shape[0]:
            self.rows = np.concatenate([self.rows, np.empty_like(self.rows)])
        row = self.rows[self.n]
        self.n += 1
        return row

    def take(self) -> np.ndarray:
        out = self.rows[: self.n].copy()
        self.n = 0
        return out


class Recorder:
    """Where a vehicle writes what it did.  The process entry gives a file-backed one."""

    def samples(self, rows: np.ndarray) -> None:
        """Own samples, rows of (t, eta (6), eta_dot (6)), oldest first."""

    def frame(self, data: bytes, t_unix_s: float) -> None:
        """A frame sent, at the tlog time ``t_unix_s`` (wall clock; lockstep: the scenario clock)."""

    def events(self, events: list[dict]) -> None:
        """The vehicle's own events (ground-station links, parameters set), oldest first."""

    def decisions(self, records: np.ndarray) -> None:
        """Link decisions since the last flush, link.model.DECISION_DTYPE rows (frames dropped on arrival
        among them)."""

    def arrivals(self, items: list[tuple[int, bytes]]) -> None:
        """Frames a comms stack under test delivered, each with its kernel receive time (ns, wall clock)."""

    def flush(self) -> None:
        """Write out what is held (the loop calls it every ``flush_every_s``)."""

    def close(self) -> None: ...

"""Who hears whom, every step: the range-limited directed graph of the simulator.

Edge (i <- j) exists when ||p_hat_j - p_i|| <= range_m, with p_hat_j the
position receiver i decodes from j's frame and p_i its own (the same test a
vehicle process applies).  Edges come sorted by (receiver, sender), the order
in which a vehicle adds its neighbours' terms.

Exact every step, cheap at large N: a Verlet list.  Candidate pairs within
range_m + skin_m are found with a cKDTree and kept until some vehicle has moved
more than half the skin; each step only the candidates are tested.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from vehicle.kernels import edges_in_range_k

__all__ = ["Neighbours", "filter_in_range"]

_BRUTE_N = 64  # below this every pair is a candidate and the list never changes


class Neighbours:
    def __init__(self, n: int, range_m: float, skin_m: float | None = None):
        self.n, self.range_m = n, range_m
        self.skin_m = skin_m if skin_m is not None else (0.1 * range_m if math.isfinite(range_m) else 0.0)
        self._ref: np.ndarray | None = None
        self._recv = self._send = np.empty(0, dtype=np.intp)
        self.rebuilds = 0
        if n <= _BRUTE_N or math.isinf(range_m):
            i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
            mask = i != j
            self._recv, self._send = i[mask].astype(np.intp), j[mask].astype(np.intp)
            self._static = True
        else:
            self._static = False

    def _rebuild(self, p: np.ndarray) -> None:
        pairs = cKDTree(p).query_pairs(self.range_m + self.skin_m, output_type="ndarray")
        recv = np.concatenate([pairs[:, 0], pairs[:, 1]])
        send = np.concatenate([pairs[:, 1], pairs[:, 0]])
        order = np.lexsort((send, recv))
        self._recv, self._send = recv[order].astype(np.intp), send[order].astype(np.intp)
        self._ref = p.copy()
        self.rebuilds += 1

    def candidates(self, p_own: np.ndarray, p_heard: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(recv, send) of every pair that may be in range now, sorted by (recv, send).

        p_own: (N, 3) exact positions; p_heard: (N, 3) positions as decoded by receivers.
        """
        if not self._static:
            if self._ref is None:
                self._rebuild(p_own)
            else:
                moved = np.max(np.sum((p_own - self._ref) ** 2, axis=1)) ** 0.5
                quant = 2.0 * float(np.max(np.abs(p_heard - p_own)))  # decoding error (float32)
                if 2.0 * moved + quant >= self.skin_m:
                    self._rebuild(p_own)
        return self._recv, self._send

    def edges(self, p_own: np.ndarray, p_heard: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(recv, send) index arrays of the edges in range this step, sorted by (recv, send)."""
        recv, send = self.candidates(p_own, p_heard)
        return filter_in_range(recv, send, p_own, p_heard, self.range_m)


def filter_in_range(recv: np.ndarray, send: np.ndarray, p_own: np.ndarray, p_heard: np.ndarray,
                    range_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The candidate edges (recv <- send) whose heard sender is within range_m of the receiver
    (the compiled test a vehicle's ideal link applies too)."""
    if math.isinf(range_m):
        return recv, send
    ok = edges_in_range_k(recv, send, np.ascontiguousarray(p_own), np.ascontiguousarray(p_heard), range_m)
    return recv[ok], send[ok]

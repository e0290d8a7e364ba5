"""The in-process simulator: every vehicle of a scenario in one process, vectorised.

It follows the information pattern of the vehicle processes exactly, so a
lockstep ``up`` reproduces it bit for bit.  A step k is

    publish state k  ->  each receiver decodes it (vehicle.wire.wire_view)
    -> gather what its link delivered (range, link.model)
    -> u_k from the consensus law (vehicle.consensus, the same function a vehicle calls)
    -> integrate (vehicle.dynamics.step)

Samples are recorded before the step: sample k is (t_k, eta_k, eta_dot_k), and
the state after the last step closes the record.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from swarm_emu.scenario import Scenario, initial_states
from swarm_emu.topology import Neighbours, filter_in_range
from vehicle.consensus import control_edges, edge_terms, formation_coords, stack_state
from vehicle.dynamics import step
from vehicle.wire import wire_view

__all__ = ["SimResult", "simulate"]


@dataclass
class SimResult:
    """Recorded samples: t (K,), eta and eta_dot (K, N, 6); connectivity per sample."""

    t: np.ndarray
    eta: np.ndarray
    eta_dot: np.ndarray
    edges: np.ndarray  # (K,) directed edges in range at each sample
    components: np.ndarray  # (K,) weakly connected components at each sample
    rebuilds: int = 0
    events: list[dict] = field(default_factory=list)

    def connectivity(self) -> dict:
        k = len(self.components)
        idx = np.unique(np.linspace(0, max(k - 1, 0), min(k, 200)).astype(int)) if k else np.array([], int)
        return {
            "connected_fraction": float(np.mean(self.components == 1)) if k else None,
            "max_components": int(self.components.max()) if k else None,
            "mean_degree": float(np.mean(self.edges) / self.eta.shape[1]) if k else None,
            "series": [[float(self.t[i]), int(self.edges[i]), int(self.components[i])] for i in idx],
        }


def _components(n: int, recv: np.ndarray, send: np.ndarray) -> int:
    if n <= 1:
        return n
    g = coo_matrix((np.ones(len(recv), dtype=np.int8), (recv, send)), shape=(n, n))
    return int(connected_components(g, directed=True, connection="weak")[0])


_PARALLEL_EDGES = 20_000  # below this a second thread costs more than it saves


def _split(cand_r: np.ndarray, n: int, workers: int) -> list[tuple[int, int, int, int]]:
    """Candidate slices (c0, c1) with their receiver ranges [r0, r1), cut between receivers,
    so each receiver's terms stay in one slice and keep their order."""
    if workers <= 1 or len(cand_r) < _PARALLEL_EDGES:
        return [(0, len(cand_r), 0, n)]
    cuts = [0]
    for w in range(1, workers):
        r_cut = int(cand_r[len(cand_r) * w // workers])
        cuts.append(int(np.searchsorted(cand_r, r_cut)))
    cuts.append(len(cand_r))
    bounds = [0] + [int(cand_r[c]) if c < len(cand_r) else n for c in cuts[1:-1]] + [n]
    return [(cuts[i], cuts[i + 1], bounds[i], bounds[i + 1]) for i in range(workers)]


class _Pool:
    """Two threads share the edge work (numpy releases the GIL); one on a single core."""

    def __init__(self):
        self.workers = min(2, os.cpu_count() or 1)
        self._ex: ThreadPoolExecutor | None = None

    def __enter__(self) -> "_Pool":
        if self.workers > 1:
            self._ex = ThreadPoolExecutor(self.workers - 1, thread_name_prefix="sim-edges")
        return self

    def __exit__(self, *exc) -> None:
        if self._ex is not None:
            self._ex.shutdown()

    def map(self, fn, jobs: list[tuple[int, int, int, int]]) -> list:
        if len(jobs) == 1 or self._ex is None:
            return [fn(*j) for j in jobs]
        futs = [self._ex.submit(fn, *j) for j in jobs[1:]]
        first = fn(*jobs[0])
        return [first] + [f.result() for f in futs]


def simulate(sc: Scenario, *, steps: int | None = None, progress: Callable[[int, int], None] | None = None,
             record: bool = True) -> SimResult:
    """Run ``sc`` for ``steps`` (default: its duration) and return the recorded samples."""
    n, h = sc.count, sc.h_s
    total = sc.steps if steps is None else steps
    every = sc.record_every
    H = sc.offsets
    gains, limits = sc.gains, sc.limits.to_limits()
    eta, eta_dot = initial_states(sc)
    nb = Neighbours(n, sc.link.range_m)
    ts, etas, rates, n_edges, comps = [], [], [], [], []

    def sample(k: int, recv: np.ndarray, send: np.ndarray) -> None:
        ts.append(k * h)
        etas.append(eta)
        rates.append(eta_dot)
        n_edges.append(len(recv))
        comps.append(_components(n, recv, send))

    recv = send = np.empty(0, dtype=np.intp)
    with _Pool() as pool:
        for k in range(total):
            eta_w, eta_dot_w = wire_view(eta, eta_dot)
            cand_r, cand_s = nb.candidates(eta[:, :3], eta_w[:, :3])
            own = stack_state(formation_coords(eta, H), eta_dot)
            heard = stack_state(formation_coords(eta_w, H), eta_dot_w)
            u = np.empty((n, 6))

            def chunk(c0: int, c1: int, r0: int, r1: int) -> tuple[np.ndarray, np.ndarray]:
                r, s = filter_in_range(cand_r[c0:c1], cand_s[c0:c1], eta[:, :3], eta_w[:, :3], sc.link.range_m)
                terms = edge_terms(np.take(own, r, axis=1), np.take(heard, s, axis=1), gains)
                u[r0:r1] = control_edges(r - r0, terms, r1 - r0)
                return r, s

            parts = pool.map(chunk, _split(cand_r, n, pool.workers))
            recv = np.concatenate([p[0] for p in parts])
            send = np.concatenate([p[1] for p in parts])
            if record and k % every == 0:
                sample(k, recv, send)
            eta, eta_dot = step(eta, eta_dot, u, h, limits)
            if progress is not None:
                progress(k + 1, total)
    if record:
        eta_w, _ = wire_view(eta, eta_dot)
        recv, send = nb.edges(eta[:, :3], eta_w[:, :3])
        sample(total, recv, send)
    else:
        ts, etas, rates = [total * h], [eta], [eta_dot]
        n_edges, comps = [len(recv)], [0]
    return SimResult(t=np.array(ts), eta=np.array(etas), eta_dot=np.array(rates), edges=np.array(n_edges),
                     components=np.array(comps), rebuilds=nb.rebuilds)

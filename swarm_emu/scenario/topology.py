"""Who hears whom: the range-limited directed graph, the one definition every reader uses.

Edge (i <- j) exists when ||p_hat_j - p_i|| <= R(j -> i), with p_hat_j the position receiver i
decodes from j's frame (or j's true position, for metrics), p_i its own, and R the range of that
directed pair with every override applied (``link.model.LinkSpec.edge_ranges``).  Vertices are
indices into ``ids``; edges come sorted by (receiver, sender), the order in which a vehicle adds its
neighbours' terms.

    Neighbours        the simulator's exact per-step edges, cheap at large N: a Verlet list
                      (candidates within the longest range + skin_m from a cKDTree, kept until some
                      vehicle has moved more than half the skin; each step only the candidates are tested)
    filter_in_range   the compiled range test on candidate edges (the one a vehicle's ideal link applies)
    range_edges       every edge in range from positions (connectivity metrics, the initial draw, status)
    weak_components_series  weakly connected components of many graphs at once (and of one)
"""

from __future__ import annotations

import math

import numpy as np

from link.model import LinkSpec

__all__ = [
    "BRUTE_N",
    "SMALL_N",
    "Neighbours",
    "filter_in_range",
    "range_edges",
    "range_edges_series",
    "weak_components",
    "weak_components_series",
]

BRUTE_N = 64  # below this every pair is a candidate and the list never changes


def _all_pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    mask = i != j
    return i[mask].astype(np.intp), j[mask].astype(np.intp)


def _within(p: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Every directed pair within radius_m, sorted by (recv, send)."""
    from scipy.spatial import cKDTree  # only past BRUTE_N vehicles: 0.1 s to import

    pairs = cKDTree(p).query_pairs(radius_m, output_type="ndarray")
    recv = np.concatenate([pairs[:, 0], pairs[:, 1]])
    send = np.concatenate([pairs[:, 1], pairs[:, 0]])
    order = np.lexsort((send, recv))
    return recv[order].astype(np.intp), send[order].astype(np.intp)


class Neighbours:
    """The simulator's per-step edges among vehicles ``ids`` over ``link``'s per-pair ranges."""

    def __init__(self, link: LinkSpec, ids, skin_m: float | None = None):
        self.link, self.ids = link, np.asarray(ids, dtype=np.int64)
        n = self.n = len(self.ids)
        reach = self.reach_m = link.max_range_m
        self.skin_m = skin_m if skin_m is not None else (0.1 * reach if math.isfinite(reach) else 0.0)
        self._ref: np.ndarray | None = None
        self.rebuilds = 0
        self._static = n <= BRUTE_N or math.isinf(reach)
        self._set(*(_all_pairs(n) if self._static else (np.empty(0, np.intp), np.empty(0, np.intp))))

    def _set(self, recv: np.ndarray, send: np.ndarray) -> None:
        self._recv, self._send = recv, send
        self._range_m = np.ascontiguousarray(self.link.edge_ranges(self.ids[send], self.ids[recv]), dtype=float)
        self._unlimited = bool(np.isinf(self._range_m).all())

    def _rebuild(self, p: np.ndarray) -> None:
        self._set(*_within(p, self.reach_m + self.skin_m))
        self._ref = p.copy()
        self.rebuilds += 1

    def candidates(self, p_own: np.ndarray, p_heard: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(recv, send, range_m) of every pair that may be in range now, sorted by (recv, send).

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
        return self._recv, self._send, self._range_m

    def edges(self, p_own: np.ndarray, p_heard: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(recv, send) index arrays of the edges in range this step, sorted by (recv, send)."""
        recv, send, range_m = self.candidates(p_own, p_heard)
        if self._unlimited:
            return recv, send
        return filter_in_range(recv, send, p_own, p_heard, range_m)


def filter_in_range(
    recv: np.ndarray, send: np.ndarray, p_own: np.ndarray, p_heard: np.ndarray, range_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The candidate edges (recv <- send) whose heard sender is within range_m[e] (m) of the receiver
    (the compiled test a vehicle's ideal link applies too)."""
    global _edges_in_range_k
    if _edges_in_range_k is None:  # compiled: loading numba costs a process ~0.6 s, so not at import
        from vehicle.kernels import edges_in_range_k as _edges_in_range_k
    ok = _edges_in_range_k(
        recv,
        send,
        np.ascontiguousarray(p_own),
        np.ascontiguousarray(p_heard),
        range_m
        if range_m.dtype == np.float64 and range_m.flags.c_contiguous
        else np.ascontiguousarray(range_m, dtype=float),
    )
    return recv[ok], send[ok]


_edges_in_range_k = None  # (vehicle.kernels.edges_in_range_k, once filter_in_range has loaded it)


def range_edges(p: np.ndarray, link: LinkSpec, ids) -> tuple[np.ndarray, np.ndarray]:
    """(recv, send) of every directed edge in range between the true positions p (N, 3) of ``ids``
    (numpy, with the compiled test's arithmetic: no compiled code, for the orchestrator and metrics)."""
    ids = np.asarray(ids, dtype=np.int64)
    n, reach = len(p), link.max_range_m
    recv, send = _all_pairs(n) if n <= BRUTE_N or math.isinf(reach) else _within(p, reach)
    ok = _in_range(p[send] - p[recv], link.edge_ranges(ids[send], ids[recv]))
    return recv[ok], send[ok]


def _in_range(d: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Whether each separation d (..., 3) is within its range r, in the compiled test's arithmetic."""
    return d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2] <= r * r


def range_edges_series(p: np.ndarray, link: LinkSpec, ids, block_pairs: int = 1 << 20) -> list:
    """``range_edges`` at each of K samples of positions p (K, N, 3), the same edges: up to BRUTE_N
    vehicles (or an unbounded range) the candidate pairs and their ranges found once and every sample
    tested in one array operation per block of ~``block_pairs`` pair-samples (a call per sample was a
    tenth of a second of closing a lockstep run of seven vehicles); past that, sample by sample."""
    k, n = p.shape[0], p.shape[1]
    if not (n <= BRUTE_N or math.isinf(link.max_range_m)):
        return [range_edges(p[s], link, ids) for s in range(k)]
    recv, send = _all_pairs(n)
    ids = np.asarray(ids, dtype=np.int64)
    r = link.edge_ranges(ids[send], ids[recv])
    out = []
    step = max(1, block_pairs // max(1, len(recv)))
    for s0 in range(0, k, step):
        block = p[s0 : s0 + step]
        out += [(recv[row], send[row]) for row in _in_range(block[:, send] - block[:, recv], r)]
    return out


def weak_components(n: int, recv: np.ndarray, send: np.ndarray) -> int:
    """Weakly connected components of the directed graph with edges recv <- send over n vertices."""
    return int(weak_components_series(n, [(recv, send)])[0])


def weak_components_series(n: int, graphs: list[tuple[np.ndarray, np.ndarray]], block: int | None = None) -> np.ndarray:
    """(K,) weakly connected components of K directed graphs over the same n vertices, given as
    (recv, send) edge lists, all at once on their block-diagonal union (a call per graph was most of a
    small simulation): for swarms of up to SMALL_N vehicles by label propagation in numpy, past that by
    scipy (``scipy.sparse``'s import alone, 0.25 s, was a fifth of a small ``sim`` command's time).

    With ``block`` (a divisor of n), each graph is n // block swarms side by side with no edge between
    them (a batch of seeds): (K, n // block), the components of each swarm."""
    k = len(graphs)
    per = n if block is None else block
    shape = (k,) if block is None else (k, n // block)
    if k == 0:
        return np.zeros(shape, dtype=int)
    if per <= 1:
        return np.full(shape, per, dtype=int)
    offsets = np.repeat(np.arange(k) * n, [len(r) for r, _ in graphs])
    recv = np.concatenate([np.asarray(r, dtype=np.int64) for r, _ in graphs]) + offsets
    send = np.concatenate([np.asarray(s, dtype=np.int64) for _, s in graphs]) + offsets
    if per <= SMALL_N:
        roots = _roots(k * n, recv, send)  # one per component: a component never spans two blocks
        return roots.reshape(-1, per).sum(axis=1).reshape(shape)
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    g = coo_matrix((np.ones(len(recv), dtype=np.int8), (recv, send)), shape=(k * n, k * n))
    _, labels = connected_components(g, directed=True, connection="weak")
    labels = labels.reshape(-1, per)  # count distinct labels per row
    ordered = np.sort(labels, axis=1)
    return (1 + np.count_nonzero(np.diff(ordered, axis=1), axis=1)).reshape(shape)


SMALL_N = 64  # vertices a swarm, up to which components are found by label propagation (``_roots``)


def _roots(m: int, recv: np.ndarray, send: np.ndarray) -> np.ndarray:
    """(m,) whether each vertex is its weak component's lowest-numbered one.  Each vertex takes the least
    label among itself and its neighbours (either direction), then its label's label (pointer jumping),
    until nothing changes: a label is always a vertex of the same component, never above the vertex, so
    at the fixed point each component carries its least vertex, the one vertex labelled itself.  Rounds:
    a few for a swarm's graphs, at most the longest path's length (one hop and a jump each)."""
    lab = np.arange(m)
    u, v = np.concatenate([recv, send]), np.concatenate([send, recv])
    while True:
        new = lab.copy()
        np.minimum.at(new, u, lab[v])
        new = new[new]
        if np.array_equal(new, lab):
            return lab == np.arange(m)
        lab = new

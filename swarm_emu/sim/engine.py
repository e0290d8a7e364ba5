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

from dataclasses import dataclass
from typing import Callable

import numpy as np

from swarm_emu.results.linkstats import link_accounting
from swarm_emu.scenario import Scenario, initial_states
from swarm_emu.scenario.topology import Neighbours, weak_components_series
from vehicle.consensus import formation_coords
from vehicle.kernels import count_edges_k, law_k, step_k, wire_view_k

__all__ = ["SimResult", "simulate"]

_COMPONENTS_BATCH = 256  # recorded samples whose connected components are counted in one call
ENGINES = ("auto", "nodes", "compiled", "reference")  # simulate(engine=...)
_BOOKS_MAX_N = 250  # per-pair books on the vectorised path up to this many vehicles (an N x N count)


@dataclass
class SimResult:
    """Recorded samples: t (K,), eta and eta_dot (K, N, 6); connectivity per sample."""

    t: np.ndarray
    eta: np.ndarray
    eta_dot: np.ndarray
    edges: np.ndarray  # (K,) directed edges in range at each sample
    components: np.ndarray  # (K,) weakly connected components at each sample
    rebuilds: int = 0
    link: dict | None = None  # link statistics (summary.json "link")
    link_stats: object | None = None  # swarm_emu.results.linkstats.LinkStats of the node path
    aoi: dict | None = None  # age of information (node path)
    books: dict | Callable[[], dict] | None = None  # every directed link's books, or how to make them
    conn: dict | None = None
    interrupted: bool = False

    @property
    def accounting(self) -> dict | None:
        """Every directed link's books (results.linkstats.link_accounting), made when first asked for
        (a per-pair table of 10,000 pairs at N = 100 is a tenth of a second a run that nobody reads)."""
        if callable(self.books):
            self.books = self.books()
        return self.books

    def connectivity(self) -> dict:
        if self.conn is not None:
            return self.conn
        k = len(self.components)
        idx = np.unique(np.linspace(0, max(k - 1, 0), min(k, 200)).astype(int)) if k else np.array([], int)
        return {
            "connected_fraction": float(np.mean(self.components == 1)) if k else None,
            "max_components": int(self.components.max()) if k else None,
            "mean_degree": float(np.mean(self.edges) / self.eta.shape[1]) if k else None,
            "series": [[float(self.t[i]), int(self.edges[i]), int(self.components[i])] for i in idx],
        }


def simulate(sc: Scenario, *, steps: int | None = None, progress: Callable[[int, int], None] | None = None,
             record: bool = True, on_decisions: Callable[[np.ndarray], None] | None = None,
             stop: Callable[[], bool] | None = None, engine: str = "auto") -> SimResult:
    """Run ``sc`` for ``steps`` (default: its duration) and return the recorded samples.

    An ideal link (no delay, loss or modem; ranges may differ per pair) sending every step takes the
    vectorised path; any other link, a ``parameters`` schedule, faults, or ``engine="nodes"``, runs one
    ``vehicle.node.Node`` per vehicle in this process, exchanging real MAVLink frames over the
    in-memory bus, so the link model is the very code a vehicle process runs.  ``on_decisions``
    receives each step's link decisions (link.model.DECISION_DTYPE rows; node path only).  ``stop()`` returning True ends the run
    early at a step boundary (Ctrl-C); the result then has ``interrupted`` set.

    ``engine``: "auto" as above; "nodes" the node path; "compiled" the node path with even an ideal
    link decided by the compiled link model (``vehicle.rxlink``); "reference" the node path with every
    link decided by ``link.model.LinkReceiver``, in Python, frame by frame.  All four give the same
    trajectory bit for bit; tests hold them to each other.
    """
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {', '.join(ENGINES)}, not {engine!r}")
    from swarm_emu.scenario.faultspec import check_runnable

    check_runnable(sc, "sim")
    if engine != "auto" or not (sc.link_spec.ideal and sc.tx_every == 1) or sc.parameters or sc.faults:
        return _simulate_nodes(sc, sc.steps if steps is None else steps, progress, on_decisions, stop,
                               link_path=engine if engine in ("compiled", "reference") else "auto")
    n, h = sc.count, sc.h_s
    total = sc.steps if steps is None else steps
    every = sc.record_every
    H = sc.offsets
    gains, limits = sc.gains, sc.core_limits
    eta, eta_dot = initial_states(sc)
    nb = Neighbours(sc.link_spec, sc.ids)
    ts: list[float] = []
    etas: list[np.ndarray] = []
    rates: list[np.ndarray] = []
    n_edges: list[int] = []
    comps: list[int] = []
    graphs: list[tuple[np.ndarray, np.ndarray]] = []  # recorded edges whose components are still to count
    delivered = 0

    def sample(k: int, recv: np.ndarray, send: np.ndarray) -> None:
        ts.append(k * h)
        etas.append(eta)
        rates.append(eta_dot)
        n_edges.append(len(recv))
        graphs.append((recv, send))
        if len(graphs) >= _COMPONENTS_BATCH:
            comps.extend(weak_components_series(n, graphs))
            graphs.clear()

    recv = send = np.empty(0, dtype=np.intp)
    interrupted = False
    g, lim = gains, limits
    # per directed pair, frames delivered (edges in range): the books of an ideal link, for MAVLink-sized swarms
    pair_delivered = np.zeros(n * n, dtype=np.int64) if n <= _BOOKS_MAX_N else None
    for k in range(total):
        if stop is not None and stop():
            total, interrupted = k, True
            break
        eta_w, eta_dot_w = wire_view_k(eta, eta_dot)
        recv, send = nb.edges(eta[:, :3], eta_w[:, :3])
        own = np.concatenate([formation_coords(eta, H), eta_dot], axis=1)
        heard = np.concatenate([formation_coords(eta_w, H), eta_dot_w], axis=1)
        u = law_k(recv, send, own, heard, g.a, g.b, g.chi_x, g.chi_v, n)
        delivered += len(recv)
        if pair_delivered is not None:
            count_edges_k(recv, send, n, pair_delivered)
        if record and k % every == 0:
            sample(k, recv, send)
        eta, eta_dot = step_k(eta, eta_dot, u, h, lim.max_speed_mps, lim.max_rate_rad_s, lim.max_accel_mps2,
                              lim.max_pitch_rad)
        if progress is not None:
            progress(k + 1, total)
    if record:
        eta_w, _ = wire_view_k(eta, eta_dot)
        recv, send = nb.edges(eta[:, :3], eta_w[:, :3])
        sample(total, recv, send)
        comps.extend(weak_components_series(n, graphs))
    else:
        ts, etas, rates = [total * h], [eta], [eta_dot]
        n_edges, comps = [len(recv)], [0]
    frames = n * (n - 1) * total
    link = {"frames": frames, "delivered": delivered, "dropped": {"out_of_range": frames - delivered} if frames > delivered else {},
            "delivery_ratio": delivered / frames if frames else None, "delay_p50_ms": 0.0, "delay_p99_ms": 0.0}
    books = None
    if pair_delivered is not None:
        m = pair_delivered.reshape(n, n).tolist()

        def books() -> dict:
            return link_accounting({v: total for v in sc.ids}, {
                i + 1: {j + 1: {"admitted": total, "delivered": m[i][j], "out_of_range": total - m[i][j],
                                "in_flight": 0} for j in range(n) if j != i} for i in range(n)})
    return SimResult(t=np.array(ts), eta=np.array(etas), eta_dot=np.array(rates), edges=np.array(n_edges),
                     components=np.array(comps), rebuilds=nb.rebuilds, link=link, interrupted=interrupted,
                     books=books)


_DECISION_BLOCK = 50  # steps of decision records counted (and handed to on_decisions) at once


def _simulate_nodes(sc: Scenario, total: int, progress, on_decisions, stop=None, link_path="auto") -> SimResult:
    from link.transport import InMemoryBus, Keys
    from swarm_emu.results.linkstats import LinkStats, aoi_summary
    from swarm_emu.scenario.vehicles import node_config
    from vehicle.node import NOT_A_VEHICLE_KEY, Node

    n, every = sc.count, sc.record_every
    keys = Keys(sc.name)
    eta0, eta_dot0 = initial_states(sc)
    nodes = [Node(node_config(sc, i + 1, "sim", link_path), eta0[i], eta_dot0[i]) for i in range(n)]
    bus = InMemoryBus()
    trs = []
    # each node's frames of a step, taken in one batch before it steps (as a vehicle process takes a poll's)
    boxes: list[tuple[list[bytes], list[int]]] = [([], []) for _ in nodes]
    key_ids: dict[str, int] = {}

    def key_id(key: str) -> int:
        kid = key_ids.get(key)
        if kid is None:
            sender = Keys.vehicle_of(key)
            kid = key_ids[key] = int(sender) if sender.isdigit() else NOT_A_VEHICLE_KEY
        return kid

    def into(box: tuple[list[bytes], list[int]]) -> Callable[[str, bytes], None]:
        frames, ids = box

        def take(key: str, data: bytes) -> None:
            frames.append(data)
            ids.append(key_id(key))
        return take

    for box in boxes:
        tr = bus.transport()
        tr.subscribe(keys.all_frames, into(box))
        trs.append(tr)

    def step(node: Node, box: tuple[list[bytes], list[int]]):
        if box[0]:
            node.receive_batch(*box)
            box[0].clear()
            box[1].clear()
        return node.step()
    from swarm_emu.results.faults import windows

    stats = LinkStats(windows(sc))
    pending: list[np.ndarray] = []  # decision records not yet counted
    ts, etas, rates = [], [], []
    interrupted = False
    for k in range(total + 1):
        if k < total and stop is not None and stop():
            total, interrupted = k, True
        if k < total:
            for node, tr in zip(nodes, trs):
                if node.transmits:
                    tr.put(keys.frames(node.vid), node.frame())
            samples = [step(node, box) for node, box in zip(nodes, boxes)]
        else:
            samples = [(node.t, node.eta, node.eta_dot) for node in nodes]
        if k % every == 0 or k == total:
            ts.append(samples[0][0])
            etas.append(np.array([s[1] for s in samples]))
            rates.append(np.array([s[2] for s in samples]))
        for node in nodes:
            decided = node.take_decisions()
            if decided is not None and len(decided):
                pending.append(decided)
        if pending and (k % _DECISION_BLOCK == 0 or k >= total):  # in blocks: the same books, fewer calls
            block = np.concatenate(pending)
            pending.clear()
            stats.add_records(block)
            if on_decisions is not None:
                on_decisions(block)
        if k >= total:
            break
        if progress is not None:
            progress(k + 1, total)
    t, eta, eta_dot = np.array(ts), np.array(etas), np.array(rates)
    from swarm_emu.results.metrics import connectivity_from_positions

    conn = connectivity_from_positions(t, eta, sc.link_spec, sc.ids)
    books = link_accounting({nd.vid: nd.sent for nd in nodes}, {nd.vid: nd.accounting() for nd in nodes})
    return SimResult(t=t, eta=eta, eta_dot=eta_dot, edges=np.array([x[1] for x in conn["series"]]),
                     components=np.array([x[2] for x in conn["series"]]), link=stats.summary(), link_stats=stats,
                     aoi=aoi_summary({nd.vid: nd.aoi_summary() for nd in nodes}), conn=conn, interrupted=interrupted,
                     books=books)

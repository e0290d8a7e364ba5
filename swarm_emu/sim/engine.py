"""The in-process simulator: every vehicle of a scenario in one process, vectorised.

It follows the information pattern of the vehicle processes exactly, so a
lockstep ``up`` reproduces it bit for bit.  A step k is

    publish state k  ->  each receiver decodes it (vehicle.wire.wire_view)
    -> gather what its link delivered (range, link.model)
    -> u_k from the consensus law (vehicle.consensus, the same function a vehicle calls)
    -> integrate (vehicle.dynamics.step)

Samples are recorded before the step: sample k is (t_k, eta_k, eta_dot_k), and
the state after the last step closes the record.

``simulate_batch`` runs several seeds (and gains) of one swarm over an ideal link as one vectorised swarm of
swarms (a block of vehicles each, no edge between blocks): each result is its seed's ``simulate``,
bit for bit, at a fraction of the per-step cost (a campaign's chunks of seeds).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from swarm_emu.results.linkstats import link_accounting
from swarm_emu.scenario import Scenario, initial_states
from swarm_emu.scenario.topology import BRUTE_N, Neighbours, filter_in_range, weak_components_series
from vehicle.consensus import formation_coords
from vehicle.kernels import count_edges_k, law_rows_k, sim_law_k, step_k, wire_view_k

__all__ = ["SimResult", "batchable", "simulate", "simulate_batch"]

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
    state_age: dict | None = None  # the swarm's state-age p50 and p99 (node path; results.linkstats.state_age_ms)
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


def simulate(
    sc: Scenario,
    *,
    steps: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    record: bool = True,
    on_decisions: Callable[[np.ndarray], None] | None = None,
    stop: Callable[[], bool] | None = None,
    engine: str = "auto",
) -> SimResult:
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
        return _simulate_nodes(
            sc,
            sc.steps if steps is None else steps,
            progress,
            on_decisions,
            stop,
            link_path=engine if engine in ("compiled", "reference") else "auto",
        )
    return _simulate_vectorised([sc], sc.steps if steps is None else steps, progress, record, stop)[0]


def batchable(sc: Scenario) -> bool:
    """Whether ``sc`` may run in a batch of seeds (``simulate_batch``): the vectorised path (an ideal link
    sending every step, no schedule, no faults) with every pair a candidate edge (up to 64 vehicles, or
    an unlimited range), so that a batch's edges are its swarms' edges side by side."""
    return (
        sc.link_spec.ideal
        and sc.tx_every == 1
        and not sc.parameters
        and not sc.faults
        and (sc.count <= BRUTE_N or math.isinf(sc.link_spec.max_range_m))
    )


def _same_swarm(a: Scenario, b: Scenario) -> bool:
    """Whether a and b differ at most in their initial states (the seed's draw) and their gains."""
    return (
        a.count == b.count
        and a.h_s == b.h_s
        and a.steps == b.steps
        and a.record_every == b.record_every
        and a.ids == b.ids
        and a.core_limits == b.core_limits
        and replace(a.link_spec, seed=0) == replace(b.link_spec, seed=0)  # (an ideal link draws nothing)
        and np.array_equal(a.offsets, b.offsets)
    )


def simulate_batch(scs: list[Scenario], *, record: bool = True) -> list[SimResult]:
    """Scenarios that differ only in their seed and their gains (``control``), run as one vectorised
    swarm of swarms: each its own block of vehicles, no edge between blocks, each vehicle with its
    swarm's gains (kernels.law_rows_k).  Each result equals ``simulate(sc)`` bit for bit: every
    vehicle's law sums the same terms in the same order, and the integrator is per vehicle.  A campaign
    of small swarms pays the per-step cost once a batch instead of once a point."""
    if not scs:
        return []
    for sc in scs:
        if not batchable(sc):
            raise ValueError(
                f"{sc.name} (seed {sc.seed}) cannot run in a batch: it needs the node path or "
                f"a neighbour list ({sc.count} vehicles over a finite range)"
            )
        if not _same_swarm(scs[0], sc):
            raise ValueError(
                f"{sc.name} (seed {sc.seed}) is not the swarm of seed {scs[0].seed}: a batch's "
                "scenarios may differ only in their seed and gains"
            )
    return _simulate_vectorised(scs, scs[0].steps, None, record, None)


class _Blocks:
    """The edges of B swarms side by side (vehicles b * n .. b * n + n - 1 are swarm b's), sorted by
    (receiver, sender) like each swarm's own: swarm b's candidates are its Neighbours', offset by b * n."""

    def __init__(self, nb: Neighbours, swarms: int):
        n = nb.n
        self.n, self.rebuilds = n, 0
        r0, s0, range0 = nb.candidates(np.zeros((n, 3)), np.zeros((n, 3)))  # (static: no positions read)
        off = np.repeat(np.arange(swarms, dtype=np.intp) * n, len(r0))
        self._recv, self._send = np.tile(r0, swarms) + off, np.tile(s0, swarms) + off
        self._range_m = np.ascontiguousarray(np.tile(range0, swarms))
        self._unlimited = bool(np.isinf(self._range_m).all())
        self._cuts = np.arange(swarms + 1) * n

    def edges(self, p_own: np.ndarray, p_heard: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._unlimited:
            return self._recv, self._send
        return filter_in_range(self._recv, self._send, p_own, p_heard, self._range_m)


def _simulate_vectorised(scs: list[Scenario], total: int, progress, record: bool, stop) -> list[SimResult]:
    """The vectorised path over one scenario, or a batch of seeds of one (simulate_batch)."""
    sc, nb_swarms = scs[0], len(scs)
    n, h = sc.count, sc.h_s
    big = n * nb_swarms
    every = sc.record_every
    # (a C array of float64, writable: the one type sim_law_k is compiled and warmed for)
    H = np.array(np.tile(sc.offsets, (nb_swarms, 1)) if nb_swarms > 1 else sc.offsets, dtype=np.float64, order="C")
    gains, limits = sc.gains, sc.core_limits
    rows = None  # each vehicle's gains (a, b, chi_x, chi_v), when a batch's swarms differ in them
    if any(s.gains != gains for s in scs):
        rows = np.repeat(np.array([[s.gains.a, s.gains.b, s.gains.chi_x, s.gains.chi_v] for s in scs]), n, axis=0)
    starts = [initial_states(s) for s in scs]
    eta, eta_dot = (
        (np.concatenate([e for e, _ in starts]), np.concatenate([v for _, v in starts])) if nb_swarms > 1 else starts[0]
    )
    one = Neighbours(sc.link_spec, sc.ids)
    nb: Neighbours | _Blocks = _Blocks(one, nb_swarms) if nb_swarms > 1 else one
    ts: list[float] = []
    etas: list[np.ndarray] = []
    rates: list[np.ndarray] = []
    n_edges: list[np.ndarray] = []  # (B,) per block of samples: each swarm's edges in range
    comps: list[np.ndarray] = []  # (B,) per block of samples: each swarm's weakly connected components
    graphs: list[tuple[np.ndarray, np.ndarray]] = []  # recorded edges whose components are still to count

    def count_components() -> None:
        if graphs:
            comps.append(weak_components_series(big, graphs, block=n))
            if nb_swarms == 1:
                n_edges.append(np.array([[len(r)] for r, _ in graphs]))
            else:  # each sample's edges per swarm: one count over the block's (sample, swarm) cells
                cell = np.concatenate([r // n + i * nb_swarms for i, (r, _) in enumerate(graphs)])
                n_edges.append(np.bincount(cell, minlength=len(graphs) * nb_swarms).reshape(-1, nb_swarms))
            graphs.clear()

    def sample(k: int, recv: np.ndarray, send: np.ndarray) -> None:
        ts.append(k * h)
        etas.append(eta)
        rates.append(eta_dot)
        graphs.append((recv, send))
        if len(graphs) >= _COMPONENTS_BATCH:
            count_components()

    delivered = 0
    recv = send = np.empty(0, dtype=np.intp)
    interrupted = False
    g, lim = gains, limits
    # per directed pair, frames delivered (edges in range): the books of an ideal link, for MAVLink-sized swarms
    pair_delivered = np.zeros(big * big, dtype=np.int64) if n <= _BOOKS_MAX_N else None
    books = pair_delivered if pair_delivered is not None else np.zeros(0, dtype=np.int64)  # (none: not counted)
    for k in range(total):
        if stop is not None and stop():
            total, interrupted = k, True
            break
        eta_w, eta_dot_w = wire_view_k(eta, eta_dot)
        recv, send = nb.edges(eta[:, :3], eta_w[:, :3])
        if rows is None:  # (the law and the books in one call)
            u = sim_law_k(recv, send, eta, eta_dot, eta_w, eta_dot_w, H, g.a, g.b, g.chi_x, g.chi_v, books)
        else:
            own = np.concatenate([formation_coords(eta, H), eta_dot], axis=1)
            heard = np.concatenate([formation_coords(eta_w, H), eta_dot_w], axis=1)
            u = law_rows_k(recv, send, own, heard, rows, big)
            if pair_delivered is not None:
                count_edges_k(recv, send, big, pair_delivered)
        delivered += len(recv)
        if record and k % every == 0:
            sample(k, recv, send)
        eta, eta_dot = step_k(
            eta, eta_dot, u, h, lim.max_speed_mps, lim.max_rate_rad_s, lim.max_accel_mps2, lim.max_pitch_rad
        )
        if progress is not None:
            progress(k + 1, total)
    if record:
        eta_w, _ = wire_view_k(eta, eta_dot)
        recv, send = nb.edges(eta[:, :3], eta_w[:, :3])
        sample(total, recv, send)
        count_components()
    else:
        ts, etas, rates = [total * h], [eta], [eta_dot]
        each = np.bincount(recv // n, minlength=nb_swarms) if nb_swarms > 1 else np.array([len(recv)])
        n_edges, comps = [each[None, :]], [np.zeros((1, nb_swarms), dtype=int)]
    t, eta_all, rate_all = np.array(ts), np.array(etas), np.array(rates)
    edges_kb, comps_kb = np.concatenate(n_edges), np.concatenate(comps)
    frames = n * (n - 1) * total
    out = []
    for b, s in enumerate(scs):
        lo = b * n
        if pair_delivered is not None:
            m_np = pair_delivered.reshape(big, big)[lo : lo + n, lo : lo + n]
            got = int(m_np.sum())
        else:
            m_np, got = None, delivered
        link = {
            "frames": frames,
            "delivered": got,
            "dropped": {"out_of_range": frames - got} if frames > got else {},
            "delivery_ratio": got / frames if frames else None,
            "delay_p50_ms": 0.0,
            "delay_p99_ms": 0.0,
        }
        out.append(
            SimResult(
                t=t,
                eta=eta_all[:, lo : lo + n] if nb_swarms > 1 else eta_all,
                eta_dot=rate_all[:, lo : lo + n] if nb_swarms > 1 else rate_all,
                edges=edges_kb[:, b],
                components=comps_kb[:, b],
                rebuilds=nb.rebuilds,
                link=link,
                interrupted=interrupted,
                books=None if m_np is None else _ideal_books(s, total, m_np.tolist()),
            )
        )
    return out


def _ideal_books(sc: Scenario, total: int, m: list[list[int]]) -> Callable[[], dict]:
    """How to make an ideal link's books from m[i][j], frames i had from j (made when first asked for)."""
    n = sc.count

    def books() -> dict:
        return link_accounting(
            {v: total for v in sc.ids},
            {
                i + 1: {
                    j + 1: {"admitted": total, "delivered": m[i][j], "out_of_range": total - m[i][j], "in_flight": 0}
                    for j in range(n)
                    if j != i
                }
                for i in range(n)
            },
        )

    return books


_DECISION_BLOCK = 50  # steps of decision records counted (and handed to on_decisions) at once


def _simulate_nodes(sc: Scenario, total: int, progress, on_decisions, stop=None, link_path="auto") -> SimResult:
    from link.transport import InMemoryBus, Keys
    from swarm_emu.results.linkstats import LinkStats, aoi_summary, state_age_ms
    from swarm_emu.scenario.vehicles import node_config
    from vehicle.framing import pack
    from vehicle.loopstats import ms, quantiles
    from vehicle.node import NOT_A_VEHICLE_KEY, Node

    n, every = sc.count, sc.record_every
    keys = Keys(sc.name)
    eta0, eta_dot0 = initial_states(sc)
    nodes = [Node(node_config(sc, i + 1, "sim", link_path), eta0[i], eta_dot0[i]) for i in range(n)]
    bus = InMemoryBus()
    # a step's frames, as every node's subscription has them (each node's own too, which it drops): every
    # node takes them in one batch before it steps (as a vehicle process takes a poll's), packed once
    heard: tuple[list[bytes], list[int]] = ([], [])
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

    bus.transport().subscribe(keys.all_frames, into(heard))  # (every node's subscription is this one)
    trs = [bus.transport() for _ in nodes]

    def step(node: Node, packed):
        if packed is not None:
            node.receive_packed(*packed)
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
            frames, ids = heard
            packed = pack(frames, ids) if frames else None
            samples = [step(node, packed) for node in nodes]
            frames.clear()
            ids.clear()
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
            # (as bytes: np.concatenate of structured arrays promotes their dtype pairwise in Python, 7% of
            # a seven-vehicle lossy run; the rows are all one dtype)
            block = np.concatenate([np.ascontiguousarray(d).view(np.uint8) for d in pending]).view(pending[0].dtype)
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
    # each vehicle's state-age p50 and p99 (ms) as its process's final status has them: every state it
    # used, in scenario time (as in lockstep)
    ages_ms = [[ms(q) for q in quantiles(nd.aoi.recent_ages(None, wall=False))] for nd in nodes]
    return SimResult(
        t=t,
        eta=eta,
        eta_dot=eta_dot,
        edges=np.array([x[1] for x in conn["series"]]),
        components=np.array([x[2] for x in conn["series"]]),
        link=stats.summary(),
        link_stats=stats,
        aoi=aoi_summary({nd.vid: nd.aoi_summary() for nd in nodes}),
        state_age=state_age_ms([q[0] for q in ages_ms], [q[1] for q in ages_ms]),
        conn=conn,
        interrupted=interrupted,
        books=books,
    )

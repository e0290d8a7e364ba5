"""The link model compiled for one receiver: what a vehicle heard, decided and delivered in one call each
per step, with no Python per frame.

``link.model.LinkReceiver`` is the reference: it decides one frame in Python (~7 us, and a heap entry and
a record object each).  At 40 vehicles x 50 Hz a vehicle hears 1,950 frames a second, and deciding them
one by one cost more than its whole step over an ideal link.  ``RxLink`` holds what the reference holds,
as arrays per sender slot (the sender's rank among the swarm's ids): the pair's parameter row, its
random stream's uniforms (``link.model.pair_stream``, six per frame, drawn in blocks: the same stream),
its Gilbert-Elliott state and its modem (a ring of transmission end times); and it decides with
``vehicle.linkbatch.fate_k``, the one compiled fate of a frame (the out-of-process channel's too).  Tests
hold its decisions to LinkReceiver's frame by frame, and lockstep ``up`` to ``sim``.

    hold(slot, seq, usec, fields, nbytes)  frames admitted (arrays), waiting for their sample time
    decide(now_us, p_own)    every held frame sampled by now_us, in sender order and each sender's in
                             arrival order (the reference's order): its fate recorded (``log``, rows of
                             link.model.DECISION_DTYPE), delivered ones (and a duplicate fault's copies)
                             queued for their modelled arrival
    deliver(now_us, p_own, cur_usec, cur_fields)  the queued frames due: range re-checked (the sender's
                             position at transmit against the receiver's now); the newest sample per
                             sender becomes its current state; returns their modelled arrival times
    counts                   (slot, ACCOUNT) frames by final fate, for ``Node.accounting``
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit  # noqa: E402 - after linkbatch

from link.model import DECISION_DTYPE, REASONS, U_PER_FRAME, LinkFault, LinkSpec, pair_stream
from vehicle.linkbatch import _FAULT, _QUEUE, _RATE, fate_k, row  # (first: it sets numba's maths, as kernels does)

__all__ = ["RxLink", "ACCOUNT", "KERNELS", "decide_rx_k", "deliver_rx_k", "warm_up"]

ACCOUNT = REASONS + ("duplicate",)  # columns of RxLink.counts: final fates, and copies a duplicate fault made
_DELIVERED, _OOR_ARRIVAL, _DUP = (
    ACCOUNT.index("delivered"),
    ACCOUNT.index("out_of_range_at_arrival"),
    ACCOUNT.index("duplicate"),
)
_B = 64  # frames of uniforms held per sender
_RING0 = 16  # transmissions a modem's ring holds at first (grown as a queue needs: up to queue_frames + 1)
OK, NEED_UNIFORMS, NEED_RING = 0, 1, 2  # decide_rx_k's status


@njit(cache=True)
def decide_rx_k(
    now_us,
    px,
    py,
    pz,
    dst,
    ids,
    und_usec,
    und_slot,
    und_seq,
    und_nb,
    und_f,
    n_und,
    done,
    order,
    starts,
    buf,
    pos,
    bad,
    pidx,
    prm,
    ends,
    head,
    cnt,
    fkind,
    fwin,
    fprob,
    fextra,
    fmask,
    pend_at,
    pend_slot,
    pend_usec,
    pend_f,
    pend_delay,
    pend_dist,
    pend_seq,
    pend_nb,
    pend_dup,
    n_pend,
    log,
    n_log,
    counts,
    cut,
    unheard,
):
    """Decide the held frames sampled by now_us (see the module docstring).  ``cut``: range-limited
    delivery's bounds (cell side, first and last cell north, first and last east: link.cells), side 0
    when off; a frame due from a sender outside them is forgotten as never heard, counted per slot in
    ``unheard``.  Capacities: the pending
    queue holds n_pend + 2 n_und, the log n_log + n_und.  Stops early (status NEED_UNIFORMS or NEED_RING,
    and the slot) when a sender's uniforms or its modem's ring run out: nothing of that frame done, the
    frames decided so far out of the held ones; call again once refilled.  Returns (status, slot,
    n_und, n_pend, n_log)."""
    n = pos.shape[0]
    # the frames due, by sender slot (a counting sort: stable, so each sender's stay in arrival order)
    for s in range(n + 1):
        starts[s] = 0
    m = 0
    side = cut[0]
    for i in range(n_und):
        done[i] = False
        if und_usec[i] <= now_us:
            if side > 0.0:
                cn, ce = math.floor(und_f[i, 0] / side), math.floor(und_f[i, 1] / side)
                if cn < cut[1] or cn > cut[2] or ce < cut[3] or ce > cut[4]:
                    done[i] = True  # (beyond the cells: dropped below with the frames decided)
                    unheard[und_slot[i]] += 1
                    continue
            starts[und_slot[i] + 1] += 1
            m += 1
    for s in range(n):
        starts[s + 1] += starts[s]
    for i in range(n_und):
        if und_usec[i] <= now_us and not done[i]:
            s = und_slot[i]
            order[starts[s]] = i
            starts[s] += 1
    status, need = OK, -1
    nb_rows = buf.shape[1]
    q = ends.shape[1]
    for e in range(m):
        i = order[e]
        s = und_slot[i]
        if pos[s] >= nb_rows:
            status, need = NEED_UNIFORMS, s
            break
        t = und_usec[i] * 1e-6
        p = pidx[s]
        serial, qfull = 0.0, False
        nbytes = und_nb[i]
        rate = prm[p, _RATE]
        if not math.isnan(rate):  # the sender's half-duplex modem (link.model.Modem)
            c, h = cnt[s], head[s]
            while c > 0 and ends[s, h] <= t:
                h = (h + 1) % q
                c -= 1
            head[s], cnt[s] = h, c
            if c > 0 and max(0, c - 1) >= prm[p, _QUEUE]:
                qfull = True
            elif c == q:
                status, need = NEED_RING, s
                break
            else:
                start = ends[s, (h + c - 1) % q] if c > 0 else t
                end = start + nbytes * 8.0 / rate
                ends[s, (h + c) % q] = end
                cnt[s] = c + 1
                serial = end - t
        k = pos[s]
        pos[s] = k + 1
        dx, dy, dz = und_f[i, 0] - px, und_f[i, 1] - py, und_f[i, 2] - pz
        d2 = dx * dx + dy * dy + dz * dz
        dist = math.sqrt(d2)
        reason, delay, copy, bad[s] = fate_k(
            prm,
            p,
            bad[s],
            buf[s, k, 0],
            buf[s, k, 1],
            buf[s, k, 2],
            buf[s, k, 3],
            buf[s, k, 4],
            buf[s, k, 5],
            t,
            dist,
            d2,
            serial,
            qfull,
            fkind,
            fwin,
            fprob,
            fextra,
            fmask,
            s,
        )
        done[i] = True
        r = log[n_log]
        r["t_send_s"], r["delay_s"], r["distance_m"] = t, delay, dist
        r["src"], r["dst"], r["seq"], r["nbytes"], r["reason"] = ids[s], dst, und_seq[i], nbytes, reason
        n_log += 1
        if reason != _DELIVERED:
            counts[s, reason] += 1
            continue
        at = und_usec[i] + np.int64(np.rint(delay * 1e6))
        for dup in range(2 if not math.isnan(copy) else 1):
            j = n_pend
            pend_at[j] = at if dup == 0 else at + np.int64(np.rint(copy * 1e6))
            pend_slot[j], pend_usec[j], pend_delay[j], pend_dist[j] = s, und_usec[i], delay, dist
            pend_seq[j], pend_nb[j], pend_dup[j] = und_seq[i], nbytes, dup == 1
            for c13 in range(13):
                pend_f[j, c13] = und_f[i, c13]
            n_pend += 1
        if not math.isnan(copy):
            counts[s, _DUP] += 1
    kept = 0
    for i in range(n_und):  # the frames not decided, in their order
        if not done[i]:
            if kept != i:
                und_usec[kept], und_slot[kept], und_seq[kept], und_nb[kept] = (
                    und_usec[i],
                    und_slot[i],
                    und_seq[i],
                    und_nb[i],
                )
                for c13 in range(13):
                    und_f[kept, c13] = und_f[i, c13]
            kept += 1
    return status, need, kept, n_pend, n_log


@njit(cache=True)
def deliver_rx_k(
    now_us,
    px,
    py,
    pz,
    dst,
    ids,
    range_from,
    pend_at,
    pend_slot,
    pend_usec,
    pend_f,
    pend_delay,
    pend_dist,
    pend_seq,
    pend_nb,
    pend_dup,
    n_pend,
    cur_usec,
    cur_fields,
    log,
    n_log,
    counts,
    done_at,
):
    """Deliver the queued frames due by now_us (the log holds n_log + n_pend, done_at n_pend): a frame
    with a delay whose receiver is out of range of where it was sent from is dropped (a second record,
    out_of_range_at_arrival; a duplicate's copy is dropped silently: it is in the books once, as made);
    the newest sample per sender becomes its current state.  Returns (n_pend, n_log, frames due)."""
    kept, n_done = 0, 0
    for i in range(n_pend):
        if pend_at[i] > now_us:
            if kept != i:
                pend_at[kept], pend_slot[kept], pend_usec[kept] = pend_at[i], pend_slot[i], pend_usec[i]
                pend_delay[kept], pend_dist[kept], pend_seq[kept] = pend_delay[i], pend_dist[i], pend_seq[i]
                pend_nb[kept], pend_dup[kept] = pend_nb[i], pend_dup[i]
                for c13 in range(13):
                    pend_f[kept, c13] = pend_f[i, c13]
            kept += 1
            continue
        done_at[n_done] = pend_at[i]
        n_done += 1
        s = pend_slot[i]
        if pend_delay[i] > 0:
            dx, dy, dz = pend_f[i, 0] - px, pend_f[i, 1] - py, pend_f[i, 2] - pz
            r_m = range_from[s]
            if dx * dx + dy * dy + dz * dz > r_m * r_m:
                if not pend_dup[i]:
                    r = log[n_log]
                    r["t_send_s"], r["delay_s"], r["distance_m"] = pend_usec[i] * 1e-6, pend_delay[i], pend_dist[i]
                    r["src"], r["dst"], r["seq"], r["nbytes"] = ids[s], dst, pend_seq[i], pend_nb[i]
                    r["reason"] = _OOR_ARRIVAL
                    n_log += 1
                    counts[s, _OOR_ARRIVAL] += 1
                continue
        if not pend_dup[i]:
            counts[s, _DELIVERED] += 1
        if pend_usec[i] > cur_usec[s]:
            cur_usec[s] = pend_usec[i]
            for c13 in range(13):
                cur_fields[s, c13] = pend_f[i, c13]
    return kept, n_log, n_done


class RxLink:
    """The link model of receiver ``dst`` among the swarm ``ids`` (slot order), compiled (module docstring)."""

    def __init__(self, spec: LinkSpec, ids, dst: int):
        self.ids = np.asarray(ids, dtype=np.int64)
        self.dst = int(dst)
        n = len(self.ids)
        self.buf = np.zeros((n, _B, U_PER_FRAME))
        self.pos = np.full(n, _B, dtype=np.int64)  # every sender's block used up: drawn at its first frame
        self.bad = np.zeros(n, dtype=np.bool_)
        self._streams: dict[int, np.random.Generator] = {}
        self.ends = np.zeros((n, _RING0))
        self.head = np.zeros(n, dtype=np.int64)
        self.cnt = np.zeros(n, dtype=np.int64)
        self.counts = np.zeros((n, len(ACCOUNT)), dtype=np.int64)
        self._order, self._starts = np.empty(0, dtype=np.int64), np.empty(n + 1, dtype=np.int64)
        self._done = np.empty(0, dtype=np.bool_)
        self.n_und = 0
        self._und = self._und_arrays(64)
        self.n_pend = 0
        self._pend = self._pend_arrays(64)
        self.log = np.empty(256, dtype=DECISION_DTYPE)  # decisions not yet taken (take_log)
        self.n_log = 0
        self._done_at = np.empty(64, dtype=np.int64)
        self._cut = np.zeros(5)  # range-limited delivery's bounds at the step (decide_rx_k's ``cut``)
        self.unheard = np.zeros(n, dtype=np.int64)  # per slot: frames range-limited delivery forgot, ever
        # ``_top_up``: the senders heard (their streams drawn), in the order first heard; where the turn is;
        # how many are looked at a step, and below how many frames left one is topped up (``_turns``)
        self._heard: list[int] = []
        self._top_next, self._top_per_step, self._top_below = 0, 1, _B
        self.spec = spec
        self.set_spec(spec)

    # -- configuration -------------------------------------------------------------------------------
    def set_spec(self, spec: LinkSpec, extra_faults: tuple[LinkFault, ...] = ()) -> None:
        """Parameters and faults (spec's, then ``extra_faults``: those begun live); each pair keeps its
        stream, chain and modem."""
        self.spec = spec
        rows: list = []
        self.pidx = np.zeros(len(self.ids), dtype=np.int64)
        for s, v in enumerate(self.ids.tolist()):
            p = spec.params(v, self.dst)
            if p not in rows:
                rows.append(p)
            self.pidx[s] = rows.index(p)
        self.prm = np.array([row(p) for p in rows], dtype=np.float64).reshape(len(rows), -1)
        self.range_from = spec.ranges_to(self.dst, self.ids)
        faults = spec.faults + tuple(extra_faults)
        slot = {v: s for s, v in enumerate(self.ids.tolist())}
        self.fkind = np.array([_FAULT[f.kind] for f in faults], dtype=np.int64)
        self.fwin = np.array([[f.t0_s, f.t1_s] for f in faults], dtype=np.float64).reshape(len(faults), 2)
        self.fprob = np.array([f.loss for f in faults], dtype=np.float64)
        self.fextra = np.array([f.extra_delay_ms for f in faults], dtype=np.float64)
        self.fmask = np.zeros((len(faults), len(self.ids)), dtype=np.bool_)
        for k, f in enumerate(faults):
            for a, b in f.pairs:
                if b == self.dst and a in slot:
                    self.fmask[k, slot[a]] = True

    # -- buffers -------------------------------------------------------------------------------------
    @staticmethod
    def _und_arrays(cap: int) -> list[np.ndarray]:
        """usec, slot, seq, nbytes, fields of the frames held, not decided yet."""
        return [*(np.empty(cap, dtype=np.int64) for _ in range(4)), np.empty((cap, 13))]

    @staticmethod
    def _pend_arrays(cap: int) -> list[np.ndarray]:
        """at, slot, usec, fields, delay, distance, seq, nbytes, copy of the frames queued for delivery."""
        i = lambda: np.empty(cap, dtype=np.int64)  # noqa: E731
        return [
            i(),
            i(),
            i(),
            np.empty((cap, 13)),
            np.empty(cap),
            np.empty(cap),
            i(),
            i(),
            np.empty(cap, dtype=np.bool_),
        ]

    @staticmethod
    def _grown(arrays: list[np.ndarray], n: int, cap: int) -> list[np.ndarray]:
        out = []
        for a in arrays:
            b = np.empty((cap,) + a.shape[1:], dtype=a.dtype)
            b[:n] = a[:n]
            out.append(b)
        return out

    def _room(self, und: int = 0, pend: int = 0, log: int = 0) -> None:
        if self.n_und + und > len(self._und[0]):
            self._und = self._grown(self._und, self.n_und, 2 * (self.n_und + und))
        if self.n_pend + pend > len(self._pend[0]):
            self._pend = self._grown(self._pend, self.n_pend, 2 * (self.n_pend + pend))
        if self.n_log + log > len(self.log):
            grown = np.empty(2 * (self.n_log + log), dtype=DECISION_DTYPE)
            grown[: self.n_log] = self.log[: self.n_log]
            self.log = grown

    def _draw(self, s: int) -> None:
        """Sender slot s's uniforms topped up (the ones left first: the stream goes on where it was)."""
        rng = self._streams.get(s)
        if rng is None:
            rng = self._streams[s] = pair_stream(self.spec.seed, int(self.ids[s]), self.dst)
            self._heard.append(s)
            self._turns()
        left = _B - int(self.pos[s])
        self.buf[s, :left] = self.buf[s, _B - left :]
        self.buf[s, left:] = rng.random((_B - left, U_PER_FRAME))
        self.pos[s] = 0

    def _top_up(self) -> None:
        """Top up the uniforms of the next few senders heard, in turn, that may run out before their next look.

        Every sender's first frame comes at about the same step, and each takes one block of uniforms a
        frame: left to run out, all of a receiver's senders ran out at the same step, every _B steps, and
        each stopped the kernel to be drawn for (39 draws and re-calls in one step: 0.55 ms warm against
        0.04, at every vehicle at once).  Drawn in turn, a few a step, none runs out in a steady swarm.
        The uniforms are each pair's stream however they are drawn (``_draw``), so nothing else changes."""
        heard, i = self._heard, self._top_next
        n = len(heard)
        for _ in range(self._top_per_step):
            if i >= n:
                if not n:
                    return
                i = 0
            j = heard[i]
            if self.pos[j] > self._top_below:
                self._draw(j)
            i += 1
        self._top_next = i

    def _turns(self) -> None:
        """Enough senders looked at a step that each is looked at every _B / 2 steps at most; topped up
        if it has used more of its block than the frames it sends between two looks (one a step), and a
        margin, leave."""
        n = len(self._heard)
        self._top_per_step = max(1, math.ceil(2 * n / _B))
        self._top_below = _B - math.ceil(n / self._top_per_step) - 2  # (as pos: frames used of the block)

    def _grow_ring(self) -> None:
        n, q = self.ends.shape
        ends = np.zeros((n, 2 * q))
        for s in range(n):
            c, h = int(self.cnt[s]), int(self.head[s])
            ends[s, :c] = self.ends[s, (h + np.arange(c)) % q]
        self.ends, self.head = ends, np.zeros(n, dtype=np.int64)

    # -- the path --------------------------------------------------------------------------------------
    def hold(self, slot: np.ndarray, seq: np.ndarray, usec: np.ndarray, fields: np.ndarray, nbytes: np.ndarray) -> None:
        """Frames admitted, in arrival order, held until their sample time."""
        m = len(slot)
        if not m:
            return
        self._room(und=m)
        n = self.n_und
        u, sl, sq, nb, f = self._und
        u[n : n + m], sl[n : n + m], sq[n : n + m], nb[n : n + m], f[n : n + m] = usec, slot, seq, nbytes, fields
        self.n_und = n + m

    def decide(self, now_us: int, p_own: np.ndarray) -> None:
        if not self.n_und:
            return
        n_und = self.n_und
        self._room(pend=2 * n_und, log=n_und)
        if len(self._order) < n_und:
            self._order, self._done = np.empty(2 * n_und, dtype=np.int64), np.empty(2 * n_und, dtype=np.bool_)
        self._top_up()
        px, py, pz = float(p_own[0]), float(p_own[1]), float(p_own[2])
        cells, cut = self.spec.cells, self._cut
        if cells is not None:
            cut[0] = cells.size_m
            cut[1:] = cells.span(px, py, cells.decide_m)
        while True:
            status, need, self.n_und, self.n_pend, self.n_log = decide_rx_k(
                now_us,
                px,
                py,
                pz,
                self.dst,
                self.ids,
                *self._und,
                self.n_und,
                self._done,
                self._order,
                self._starts,
                self.buf,
                self.pos,
                self.bad,
                self.pidx,
                self.prm,
                self.ends,
                self.head,
                self.cnt,
                self.fkind,
                self.fwin,
                self.fprob,
                self.fextra,
                self.fmask,
                *self._pend,
                self.n_pend,
                self.log,
                self.n_log,
                self.counts,
                cut,
                self.unheard,
            )
            if status == OK:
                return
            if status == NEED_UNIFORMS:  # (and every other sender of what waits that has used half its
                # block: a first frame from each, at the start, is one stop, not one a sender)
                self._draw(need)
                for j in np.unique(self._und[1][: self.n_und]).tolist():
                    if j != need and self.pos[j] > _B // 2:
                        self._draw(j)
            else:
                self._grow_ring()

    def deliver(self, now_us: int, p_own: np.ndarray, cur_usec: np.ndarray, cur_fields: np.ndarray) -> np.ndarray:
        """The frames due delivered (module docstring); their modelled arrival times (us)."""
        if not self.n_pend:
            return self._done_at[:0]
        self._room(log=self.n_pend)
        if len(self._done_at) < self.n_pend:
            self._done_at = np.empty(2 * self.n_pend, dtype=np.int64)
        self.n_pend, self.n_log, n_done = deliver_rx_k(
            now_us,
            float(p_own[0]),
            float(p_own[1]),
            float(p_own[2]),
            self.dst,
            self.ids,
            self.range_from,
            *self._pend,
            self.n_pend,
            cur_usec,
            cur_fields,
            self.log,
            self.n_log,
            self.counts,
            self._done_at,
        )
        return self._done_at[:n_done]

    def take_log(self) -> np.ndarray | None:
        """The decisions recorded since the last call (DECISION_DTYPE rows), or None."""
        if not self.n_log:
            return None
        out = self.log[: self.n_log].copy()
        self.n_log = 0
        return out

    # -- books and faults ------------------------------------------------------------------------------
    def in_flight(self) -> np.ndarray:
        """Per slot: frames held or queued (a duplicate's copies not counted: they are extra)."""
        n = len(self.ids)
        held = np.bincount(self._und[1][: self.n_und], minlength=n)
        pend = self._pend[1][: self.n_pend][~self._pend[8][: self.n_pend]]
        return held + np.bincount(pend, minlength=n)

    def accounts(self) -> list[dict[str, int]]:
        """Per slot: frames in flight, and what became of the rest, by reason (ACCOUNT)."""
        in_flight = self.in_flight()
        out = []
        for j in range(len(self.ids)):
            row = {"in_flight": int(in_flight[j])}
            for c in np.flatnonzero(self.counts[j]).tolist():
                row[ACCOUNT[c]] = int(self.counts[j, c])
            out.append(row)
        return out

    def drop_held(self, now_us: int | None = None, slot: int | None = None, reason: str | None = None) -> np.ndarray:
        """Held frames dropped: those sampled by now_us (a radio that is off), or every frame of sender
        ``slot`` held or queued (it left the swarm); counted as ``reason`` (one of ACCOUNT) if given.
        Returns the count per slot (copies not counted)."""
        n = len(self.ids)
        u, sl = self._und[0][: self.n_und], self._und[1][: self.n_und]
        hit = (u <= now_us) if slot is None else (sl == slot)
        dropped = np.bincount(sl[hit], minlength=n)
        stay = ~hit
        k = int(stay.sum())
        for a in self._und:
            a[:k] = a[: self.n_und][stay]
        self.n_und = k
        if slot is not None and self.n_pend:
            ps, dup = self._pend[1][: self.n_pend], self._pend[8][: self.n_pend]
            gone = ps == slot
            dropped[slot] += int((gone & ~dup).sum())
            stay = ~gone
            k = int(stay.sum())
            for a in self._pend:
                a[:k] = a[: self.n_pend][stay]
            self.n_pend = k
        if reason is not None:
            self.counts[:, ACCOUNT.index(reason)] += dropped
        return dropped


KERNELS = ("decide_rx_k", "deliver_rx_k")  # (spawner.kernel_cache_is_warm reads these names)


def warm_up() -> None:
    """Compile both kernels (or load them from the cache) before the first frame comes: every branch a
    run may take (a modem, a duplicate, an arrival drop) is typed by the same signature."""
    from link.model import Delay, LinkParams

    spec = LinkSpec(default=LinkParams(range_m=10.0, delay=Delay(base_ms=1.0), bit_rate_bps=9600.0, queue_frames=2))
    rx = RxLink(spec, [1, 2], 2)
    f = np.zeros((1, 13))
    rx.hold(np.array([0]), np.array([0]), np.array([0]), f, np.array([100]))
    rx.decide(0, np.zeros(3))
    cur_usec, cur_fields = np.full(2, -1, dtype=np.int64), np.zeros((2, 13))
    rx.deliver(1 << 40, np.zeros(3), cur_usec, cur_fields)
    rx.take_log()

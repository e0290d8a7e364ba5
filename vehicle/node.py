"""One vehicle's step logic, independent of transport and clock.

    receive(frame)  decode, reject what is bad (counted by reason), hold it for the link model
    frame()         this vehicle's ODOMETRY for its current step
    step()          put the frames sent by now to the link model (link.model.LinkReceiver, with this
                    vehicle's position now), deliver those due (re-checking range on arrival), take
                    the fresh states delivered, u from the consensus law, integrate, advance k;
                    returns the sample it recorded (t, eta, eta_dot)

A lockstep loop calls frame -> (wait until every roster member's frame of
this step is in) -> step; a real-time loop does the same at each deadline
without waiting.  The arithmetic is that of ``swarm_emu.sim`` to the bit:
the same wire round trip, the same range test, neighbours summed in id order.
Link decisions are made at step time, not on arrival, so what a step uses
does not depend on when the OS delivered the bytes.
"""

from __future__ import annotations

import heapq
import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from link.model import Decision, LinkReceiver, LinkSpec
from vehicle import kernels
from vehicle.codec import Decoder, Encoder, Heard, Heartbeat, Rejected, states
from vehicle.consensus import Gains, formation_coords
from vehicle.dynamics import Limits

__all__ = ["NodeConfig", "Node"]


@dataclass(frozen=True)
class NodeConfig:
    """What a vehicle needs to know.  offsets_m maps every vehicle id to its H (m)."""

    vid: int
    h_s: float
    steps: int
    offsets_m: dict[int, tuple[float, float, float]]
    gains: Gains
    limits: Limits
    link: LinkSpec = field(default_factory=LinkSpec)
    stale_s: float = 1.0  # a neighbour's state older than this (sim time) is not used
    tx_every: int = 1  # send the state every this many steps

    @property
    def range_m(self) -> float:
        return self.link.range_m


class Node:
    def __init__(self, cfg: NodeConfig, eta0: np.ndarray, eta_dot0: np.ndarray):
        self.cfg = cfg
        self.vid = cfg.vid
        self.eta = np.array(eta0, dtype=float)
        self.eta_dot = np.array(eta_dot0, dtype=float)
        self.k = 0
        self.phase_us = 0  # real time: steps run (and are stamped) this long after k h
        self.encoder = Encoder(cfg.vid)
        self.decoder = Decoder()
        self.link = LinkReceiver(cfg.link, cfg.vid)
        self.undecided: dict[int, list[Heard]] = {}  # per sender: frames heard, not yet put to the link model
        self.deliveries: list[tuple] = []  # heap of (deliver_at_usec, sender, sample usec, frame, decision)
        self.current: dict[int, Heard] = {}  # per sender: the newest state delivered by now
        self.newest_usec: dict[int, int] = {}  # per sender: newest sample time received
        self.decisions: list[Decision] = []  # link decisions not yet collected by the recorder
        self.arrival_drops: list[Decision] = []  # delivered by the model, out of range on arrival
        self.just_delivered: list[int] = []  # modelled delivery times (usec) of the frames the last step delivered
        self.last_ages_s: list[float] = []  # sim-time age of each neighbour state used in the last step
        self.aoi_s: dict[int, list[float]] = {}  # per neighbour: age of information at each step it was used
        self.link_counts: Counter = Counter()  # (sender, final reason) -> frames
        self.rx = Counter()  # frames received per sender
        self.rejected = Counter()  # reasons
        self.heartbeats = Counter()
        self.neighbours_last = 0
        self._H = {int(k): np.array(v, dtype=float) for k, v in cfg.offsets_m.items()}
        self._H_cache: dict[tuple, np.ndarray] = {}

    @property
    def t(self) -> float:
        return self.k * self.cfg.h_s

    def usec(self, k: int | None = None) -> int:
        """Time stamp (us) of step k: k h, plus this vehicle's release phase in real time."""
        return int(round((self.k if k is None else k) * self.cfg.h_s * 1e6)) + self.phase_us

    @property
    def transmits(self) -> bool:
        """Whether this step sends a state frame."""
        return self.k % self.cfg.tx_every == 0

    def frame(self) -> bytes:
        return self.encoder.odometry(self.usec() * 1e-6, self.eta, self.eta_dot)

    def heartbeat(self) -> bytes:
        return self.encoder.heartbeat()

    def receive(self, data: bytes, sender_key_id: str | None = None) -> list[Heard]:
        """Decode one payload and hold the states it brings for the link model.

        Older or repeated samples of a sender are dropped, so a retransmission is harmless.
        """
        out = []
        for item in self.decoder.decode(data):
            if isinstance(item, Heard):
                if sender_key_id is not None and str(item.sysid) != sender_key_id:
                    self.rejected["sysid_mismatch"] += 1
                    continue
                if item.sysid == self.vid:
                    continue
                if item.sysid not in self._H:
                    self.rejected["unknown_sender"] += 1
                    continue
                self.rx[item.sysid] += 1
                if item.time_usec <= self.newest_usec.get(item.sysid, -1):
                    self.rejected["duplicate_or_old"] += 1
                    continue
                self.newest_usec[item.sysid] = item.time_usec
                self.undecided.setdefault(item.sysid, []).append(item)
                out.append(item)
            elif isinstance(item, Heartbeat):
                self.heartbeats[item.sysid] += 1
            elif isinstance(item, Rejected):
                self.rejected[item.reason] += 1
        return out

    def expects_from(self, k: int | None = None) -> bool:
        """Whether step k is one at which every vehicle sends (lockstep waits only then)."""
        return (self.k if k is None else k) % self.cfg.tx_every == 0

    def has_step_from(self, senders, k: int | None = None) -> bool:
        """True when every sender in ``senders`` (but this vehicle) has sent its frame of step k or later."""
        want = self.usec(k)
        return all(s == self.vid or self.newest_usec.get(s, -1) >= want for s in senders)

    def forget(self, sender: int) -> None:
        """Drop everything heard from a sender (it left the swarm)."""
        self.undecided.pop(sender, None)
        self.current.pop(sender, None)
        self.deliveries = [d for d in self.deliveries if d[1] != sender]
        heapq.heapify(self.deliveries)

    def warm_up(self) -> None:
        """Run the codec and one control step on a copy and forget them: first calls into numpy and
        pymavlink are slow, and a real-time vehicle must not pay for them at its first deadline."""
        saved = (self.k, self.eta, self.eta_dot, self.neighbours_last, self.last_ages_s)
        Decoder().decode(self.frame())
        self.encoder.mav.seq = (self.encoder.mav.seq - 1) % 256
        self._control(self.eta, self.eta_dot, [], np.empty((0, 6)), np.empty((0, 6)))
        self.k, self.eta, self.eta_dot, self.neighbours_last, self.last_ages_s = saved

    def _link_step(self, now_us: int, p_own: np.ndarray) -> None:
        """Put the frames sent by now to the link model (receiver's position now), then deliver what is due."""
        self.decide_sent(now_us, p_own)
        self.just_delivered = self.deliver_due(now_us, p_own)

    def decide_sent(self, now_us: int, p_own: np.ndarray) -> None:
        """Decide the fate of every frame heard whose sample time is <= now_us (the receiver at p_own)."""
        if self.cfg.link.ideal:
            self._ideal_link(now_us, p_own)
            return
        p = (float(p_own[0]), float(p_own[1]), float(p_own[2]))
        for s in sorted(self.undecided):
            frames = self.undecided[s]
            if not frames:
                continue
            keep = []
            for hf in frames:
                if hf.time_usec > now_us:
                    keep.append(hf)
                    continue
                d = self.link.decide(s, hf.seq, hf.time_usec * 1e-6, hf.nbytes, hf.position, p)
                self.decisions.append(d)
                if not d.delivered:
                    self.link_counts[(s, d.reason)] += 1
                else:
                    at = hf.time_usec + int(round(d.delay_s * 1e6))
                    heapq.heappush(self.deliveries, (at, s, hf.time_usec, hf, d))
            self.undecided[s] = keep

    def _ideal_link(self, now_us: int, p_own: np.ndarray) -> None:
        """An ideal link: delivered at once when in range (the same test as the simulator's), no per-frame
        Decision objects; counts only (the events of an ideal link are its counts in summary.json)."""
        due = []
        for s in sorted(self.undecided):
            frames = self.undecided[s]
            if frames:
                keep = [hf for hf in frames if hf.time_usec > now_us]
                due.extend((s, hf) for hf in frames if hf.time_usec <= now_us)
                self.undecided[s] = keep
        if not due:
            return
        pos = np.array([hf.fields[0:3] for _, hf in due], dtype=float)
        own = np.ascontiguousarray(np.broadcast_to(np.asarray(p_own, dtype=float)[:3], pos.shape))
        ok = kernels.in_range_k(pos, own, self.cfg.link.range_m) if math.isfinite(self.cfg.link.range_m) \
            else np.ones(len(due), bool)
        counts = self.link_counts
        current = self.current
        for (s, hf), good in zip(due, ok.tolist()):
            if not good:
                counts[(s, "out_of_range")] += 1
                continue
            counts[(s, "delivered")] += 1
            cur = current.get(s)
            if cur is None or hf.time_usec > cur.time_usec:
                current[s] = hf

    def next_delivery_usec(self) -> int | None:
        return self.deliveries[0][0] if self.deliveries else None

    def deliver_due(self, now_us: int, p_own: np.ndarray) -> list[int]:
        """Deliver every decided frame due by now_us (range re-checked against p_own); their modelled times."""
        p = (float(p_own[0]), float(p_own[1]), float(p_own[2]))
        done = []
        while self.deliveries and self.deliveries[0][0] <= now_us:
            at, s, sample_us, hf, d = heapq.heappop(self.deliveries)
            done.append(at)
            if d.delay_s > 0 and not self.link.still_in_range(d, hf.position, p):
                self.arrival_drops.append(d)
                self.link_counts[(s, "out_of_range_at_arrival")] += 1
                continue
            self.link_counts[(s, "delivered")] += 1
            cur = self.current.get(s)
            if cur is None or sample_us > cur.time_usec:
                self.current[s] = hf
        return done

    def step(self) -> tuple[float, np.ndarray, np.ndarray]:
        """One control step; returns the sample (t_k, eta_k, eta_dot_k) taken before integrating."""
        t_k, eta_k, eta_dot_k = self.t, self.eta, self.eta_dot
        now_us = self.usec()
        self._link_step(now_us, eta_k)
        stale_us = self.cfg.stale_s * 1e6
        ids = sorted(s for s, h in self.current.items() if now_us - h.time_usec <= stale_us)
        eta_nb, eta_dot_nb = states([self.current[s] for s in ids])
        ages = [(now_us - self.current[s].time_usec) * 1e-6 for s in ids]
        for s, a in zip(ids, ages):
            lst = self.aoi_s.setdefault(s, [])
            lst.append(a)
            if len(lst) > 20000:
                del lst[:-10000]
        self.last_ages_s = ages
        self._control(eta_k, eta_dot_k, ids, eta_nb, eta_dot_nb)
        self.k += 1
        return t_k, eta_k, eta_dot_k

    def _control(self, eta_k, eta_dot_k, ids, eta_nb, eta_dot_nb) -> None:
        key = tuple(ids)
        H_nb = self._H_cache.get(key)
        if H_nb is None:
            if len(self._H_cache) > 256:
                self._H_cache.clear()
            H_nb = self._H_cache[key] = np.array([self._H[s] for s in ids]).reshape(-1, 3)
        self.neighbours_last = m = len(ids)
        g, lim = self.cfg.gains, self.cfg.limits
        own = np.concatenate([formation_coords(eta_k, self._H[self.vid]), eta_dot_k]).reshape(1, 12)
        heard = np.ascontiguousarray(np.concatenate([formation_coords(eta_nb, H_nb), eta_dot_nb], axis=1).reshape(-1, 12))
        u = kernels.law_k(np.zeros(m, dtype=np.int64), np.arange(m, dtype=np.int64), own, heard,
                          g.a, g.b, g.chi_x, g.chi_v, 1)
        new, v = kernels.step_k(eta_k.reshape(1, 6), eta_dot_k.reshape(1, 6), u, self.cfg.h_s, lim.max_speed_mps,
                                lim.max_rate_rad_s, lim.max_accel_mps2, lim.max_pitch_rad)
        self.eta, self.eta_dot = new[0], v[0]

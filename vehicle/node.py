"""One vehicle's step logic, independent of transport and clock.

    receive(frame)  decode, reject what is bad (counted by reason), keep the newest state per sender
    frame()         this vehicle's ODOMETRY for its current step
    step()          gather the neighbours heard (fresh, in range), u from the consensus law,
                    integrate, advance k; returns the sample it recorded (t, eta, eta_dot)

A lockstep loop calls frame -> (wait until every roster member's frame of
this step is in) -> step; a real-time loop does the same at each deadline
without waiting.  The arithmetic is that of ``swarm_emu.sim`` to the bit:
the same wire round trip, the same range test, neighbours summed in id order.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass

import numpy as np

from link.model import in_range
from vehicle.codec import Decoder, Encoder, Heard, Heartbeat, Rejected, states
from vehicle.consensus import Gains, control_single, formation_coords
from vehicle.dynamics import Limits, step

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
    range_m: float = math.inf
    stale_s: float = 1.0  # a neighbour's state older than this (sim time) is not used


class Node:
    def __init__(self, cfg: NodeConfig, eta0: np.ndarray, eta_dot0: np.ndarray):
        self.cfg = cfg
        self.vid = cfg.vid
        self.eta = np.array(eta0, dtype=float)
        self.eta_dot = np.array(eta_dot0, dtype=float)
        self.k = 0
        self.encoder = Encoder(cfg.vid)
        self.decoder = Decoder()
        self.pending: dict[int, deque[tuple[int, Heard]]] = {}  # per sender: (deliver_at_usec, frame), in order
        self.current: dict[int, Heard] = {}  # per sender: the newest state delivered by now
        self.newest_usec: dict[int, int] = {}  # per sender: newest sample time received
        self.last_ages_s: list[float] = []  # sim-time age of each neighbour state used in the last step
        self.rx = Counter()  # frames received per sender
        self.rejected = Counter()  # reasons
        self.heartbeats = Counter()
        self.neighbours_last = 0
        self._H = {int(k): np.array(v, dtype=float) for k, v in cfg.offsets_m.items()}

    @property
    def t(self) -> float:
        return self.k * self.cfg.h_s

    def usec(self, k: int | None = None) -> int:
        return int(round((self.k if k is None else k) * self.cfg.h_s * 1e6))

    def frame(self) -> bytes:
        return self.encoder.odometry(self.t, self.eta, self.eta_dot)

    def heartbeat(self) -> bytes:
        return self.encoder.heartbeat()

    def receive(self, data: bytes, sender_key_id: str | None = None, deliver_at_usec: int | None = None) -> list[Heard]:
        """Decode one payload and queue the states it brings for delivery.

        A state becomes usable at ``deliver_at_usec`` (sim time; default: its own
        sample time, the ideal link of lockstep).  Older or repeated samples of
        a sender are dropped, so a retransmission is harmless.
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
                at = item.time_usec if deliver_at_usec is None else deliver_at_usec
                self.pending.setdefault(item.sysid, deque()).append((at, item))
                out.append(item)
            elif isinstance(item, Heartbeat):
                self.heartbeats[item.sysid] += 1
            elif isinstance(item, Rejected):
                self.rejected[item.reason] += 1
        return out

    def has_step_from(self, senders, k: int | None = None) -> bool:
        """True when every sender in ``senders`` (but this vehicle) has sent its frame of step k or later."""
        want = self.usec(k)
        return all(s == self.vid or self.newest_usec.get(s, -1) >= want for s in senders)

    def missing(self, senders, k: int | None = None) -> list[int]:
        want = self.usec(k)
        return [s for s in senders if s != self.vid and self.newest_usec.get(s, -1) < want]

    def forget(self, sender: int) -> None:
        """Drop everything heard from a sender (it left the swarm)."""
        self.pending.pop(sender, None)
        self.current.pop(sender, None)

    def warm_up(self) -> None:
        """Run the codec and one control step on a copy and forget them: first calls into numpy and
        pymavlink are slow, and a real-time vehicle must not pay for them at its first deadline."""
        saved = (self.k, self.eta, self.eta_dot, self.neighbours_last, self.last_ages_s)
        Decoder().decode(self.frame())
        self.encoder.mav.seq = (self.encoder.mav.seq - 1) % 256
        self.step()
        self.k, self.eta, self.eta_dot, self.neighbours_last, self.last_ages_s = saved

    def step(self) -> tuple[float, np.ndarray, np.ndarray]:
        """One control step; returns the sample (t_k, eta_k, eta_dot_k) taken before integrating."""
        t_k, eta_k, eta_dot_k = self.t, self.eta, self.eta_dot
        now_us = self.usec()
        for s, q in self.pending.items():
            while q and q[0][0] <= now_us:
                self.current[s] = q.popleft()[1]
        stale_us = self.cfg.stale_s * 1e6
        ids = sorted(s for s, h in self.current.items() if now_us - h.time_usec <= stale_us)
        heard = [self.current[s] for s in ids]
        eta_nb, eta_dot_nb = states(heard)
        if heard:
            ok = in_range(eta_nb[:, :3], eta_k[:3], self.cfg.range_m) if math.isfinite(self.cfg.range_m) \
                else np.ones(len(heard), bool)
            eta_nb, eta_dot_nb = eta_nb[ok], eta_dot_nb[ok]
            nb_ids = [i for i, keep in zip(ids, ok) if keep]
            self.last_ages_s = [(now_us - self.current[s].time_usec) * 1e-6 for s in nb_ids]
            H_nb = np.array([self._H[s] for s in nb_ids]).reshape(-1, 3)
        else:
            H_nb = np.empty((0, 3))
            self.last_ages_s = []
        self.neighbours_last = len(eta_nb)
        u = control_single(formation_coords(eta_k, self._H[self.vid]), eta_dot_k,
                           formation_coords(eta_nb, H_nb), eta_dot_nb, self.cfg.gains)
        self.eta, self.eta_dot = step(eta_k, eta_dot_k, u, self.cfg.h_s, self.cfg.limits)
        self.k += 1
        return t_k, eta_k, eta_dot_k

"""The general link path of a vehicle (any link but an ideal one on the fast path): the frames it has
heard are put to the link model (``link.model.LinkReceiver``) once their sample time has come, with
the receiver's own position, and delivered when their modelled delay has passed, range re-checked on
arrival.  Functions of the ``Node`` (its methods of these names), kept here to keep that module small."""

from __future__ import annotations

import heapq
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from vehicle.node import Node

__all__ = ["decide_sent", "next_delivery_usec", "deliver_due"]


def decide_sent(self: "Node", now_us: int, p_own: np.ndarray) -> None:
    """Decide the fate of every frame heard whose sample time is <= now_us (the receiver at p_own)."""
    if self.ideal:  # decided at the step, inside kernels.control_k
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
                self._link_counts[(s, d.reason)] += 1
            else:
                at = hf.time_usec + int(round(d.delay_s * 1e6))
                heapq.heappush(self.deliveries, (at, s, hf.time_usec, hf, d))
                if self.link.copy_s is not None:  # a duplicate fault: the same frame once more, later
                    self._link_counts[(s, "duplicate")] += 1
                    heapq.heappush(self.deliveries, (at + int(round(self.link.copy_s * 1e6)), s, hf.time_usec,
                                                     hf, d._replace(reason="duplicate")))
        self.undecided[s] = keep

def next_delivery_usec(self: "Node") -> int | None:
    return self.deliveries[0][0] if self.deliveries else None

def deliver_due(self: "Node", now_us: int, p_own: np.ndarray) -> list[int]:
    """Deliver every decided frame due by now_us (range re-checked against p_own); their modelled times."""
    p = (float(p_own[0]), float(p_own[1]), float(p_own[2]))
    done = []
    while self.deliveries and self.deliveries[0][0] <= now_us:
        at, s, sample_us, hf, d = heapq.heappop(self.deliveries)
        done.append(at)
        if d.delay_s > 0 and not self.link.still_in_range(d, hf.position, p):
            if d.reason != "duplicate":  # (a copy is in the books once, as made)
                self.arrival_drops.append(d)
                self._link_counts[(s, "out_of_range_at_arrival")] += 1
            continue
        if d.reason != "duplicate":  # (a copy is in the books as "duplicate", counted when made)
            self._link_counts[(s, "delivered")] += 1
        j = self.slot_of[s]
        if sample_us > self.cur_usec[j]:
            self.cur_usec[j] = sample_us
            self.cur_fields[j] = hf.fields
    return done


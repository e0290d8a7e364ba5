"""The link path of a vehicle, any link but an ideal one on the step's fast path: functions of the
``Node``, kept here to keep that module small.

    link_step       at a step: the frames heard, sampled by now, decided with the receiver's position
                    now; those whose modelled arrival has come delivered (range re-checked)
    take_decisions  the decisions since the last call, as link.model.DECISION_DTYPE rows
    set_link        a new link specification (a parameter set; faults begun live on top)

by the compiled path (``vehicle.rxlink``), or, with ``NodeConfig.link_path == "reference"``, by
``link.model.LinkReceiver`` frame by frame in Python (``decide_sent``, ``deliver_due``), which the
compiled path is held to."""

from __future__ import annotations

import dataclasses
import heapq
from typing import TYPE_CHECKING, cast

import numpy as np

from link.model import LinkSpec, decision_rows

if TYPE_CHECKING:
    from link.model import LinkReceiver
    from vehicle.node import Node

__all__ = ["link_step", "take_decisions", "set_link", "decide_sent", "deliver_due"]



def link_step(self: "Node", now_us: int, p_own: np.ndarray) -> None:
    """Put the frames sent by now to the link model (receiver's position now), then deliver what is due."""
    if self.rxlink is not None:
        self.rxlink.decide(now_us, p_own)
        self.just_delivered = self.rxlink.deliver(now_us, p_own, self.cur_usec, self.cur_fields)
    else:
        decide_sent(self, now_us, p_own)
        self.just_delivered = np.array(deliver_due(self, now_us, p_own), dtype=np.int64)


def take_decisions(self: "Node") -> np.ndarray | None:
    if self.rxlink is not None:
        return self.rxlink.take_log()
    if not (self.decisions or self.arrival_drops):
        return None
    out = decision_rows(self.decisions, self.arrival_drops)
    self.decisions, self.arrival_drops = [], []
    return out


def set_link(self: "Node", spec: LinkSpec, live: tuple = ()) -> None:
    if self.rxlink is not None:
        self.rxlink.set_spec(spec, tuple(live))
    elif self.link is not None:
        self.link.spec = dataclasses.replace(spec, faults=spec.faults + tuple(live)) if live else spec

def decide_sent(self: "Node", now_us: int, p_own: np.ndarray) -> None:
    """Decide the fate of every frame heard whose sample time is <= now_us (the receiver at p_own)."""
    p = (float(p_own[0]), float(p_own[1]), float(p_own[2]))
    link = cast("LinkReceiver", self.link)  # (the reference path's: these run on it only)
    for s in sorted(self.undecided):
        frames = self.undecided[s]
        if not frames:
            continue
        keep = []
        for hf in frames:
            if hf.time_usec > now_us:
                keep.append(hf)
                continue
            d = link.decide(s, hf.seq, hf.time_usec * 1e-6, hf.nbytes, hf.position, p)
            self.decisions.append(d)
            if not d.delivered:
                self._link_counts[(s, d.reason)] += 1
            else:
                at = hf.time_usec + int(round(d.delay_s * 1e6))
                heapq.heappush(self.deliveries, (at, s, hf.time_usec, hf, d))
                if link.copy_s is not None:  # a duplicate fault: the same frame once more, later
                    self._link_counts[(s, "duplicate")] += 1
                    heapq.heappush(self.deliveries, (at + int(round(link.copy_s * 1e6)), s, hf.time_usec,
                                                     hf, d._replace(reason="duplicate")))
        self.undecided[s] = keep

def deliver_due(self: "Node", now_us: int, p_own: np.ndarray) -> list[int]:
    """Deliver every decided frame due by now_us (range re-checked against p_own); their modelled times."""
    p = (float(p_own[0]), float(p_own[1]), float(p_own[2]))
    done = []
    link = cast("LinkReceiver", self.link)
    while self.deliveries and self.deliveries[0][0] <= now_us:
        at, s, sample_us, hf, d = heapq.heappop(self.deliveries)
        done.append(at)
        if d.delay_s > 0 and not link.still_in_range(d, hf.position, p):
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


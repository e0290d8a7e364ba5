"""The reference link path of one receiver: ``link.model.LinkReceiver`` deciding frame by frame, in Python.

    ReferenceLink   the same interface as the compiled path (``vehicle.rxlink.RxLink``): hold what is
                    heard, decide the frames sampled by now, deliver those due (range re-checked), the
                    decisions since the last call, the books per sender, dropping held frames (a radio
                    that is off, a sender that left), a new specification

A Node runs it when ``NodeConfig.link_path == "reference"``; the compiled path is held to it frame by
frame (tests/unit/test_rxlink.py).  It owns its state: the frames heard and not decided, the heap of
frames decided and not yet due, the decisions not yet taken and its books.
"""

from __future__ import annotations

import dataclasses
import heapq
from collections import Counter

import numpy as np

from link.model import Decision, LinkReceiver, LinkSpec, decision_rows

__all__ = ["ReferenceLink"]


class ReferenceLink:
    """The link model of receiver ``dst`` among the swarm ``ids`` (slot order), decided in Python."""

    def __init__(self, spec: LinkSpec, ids, dst: int):
        self.ids = np.asarray(ids, dtype=np.int64)
        self.slot_of = {int(v): s for s, v in enumerate(self.ids.tolist())}
        self.model = LinkReceiver(spec, dst)
        self.undecided: dict[int, list] = {}  # per sender: frames heard (vehicle.codec.Heard), not decided
        self.deliveries: list[tuple] = []  # heap of (deliver_at_usec, sender, sample usec, frame, decision)
        self.decisions: list[Decision] = []  # decisions not yet taken
        self.arrival_drops: list[Decision] = []  # decided frames lost on arrival (out of range by then)
        self.counts: Counter = Counter()  # (sender, final reason) -> frames
        self.unheard = np.zeros(len(self.ids), dtype=np.int64)  # per slot: frames range-limited delivery forgot, ever

    def set_spec(self, spec: LinkSpec, live: tuple = ()) -> None:
        """A new specification, with the link faults begun live on top."""
        self.model.spec = dataclasses.replace(spec, faults=spec.faults + tuple(live)) if live else spec

    def hold(self, heard: list) -> None:
        """Frames admitted (Heard), each to be decided at the first step whose time has come."""
        for h in heard:
            self.undecided.setdefault(h.sysid, []).append(h)

    def decide(self, now_us: int, p_own: np.ndarray) -> None:
        """Decide the fate of every frame heard whose sample time is <= now_us (the receiver at p_own)."""
        p = (float(p_own[0]), float(p_own[1]), float(p_own[2]))
        link = self.model
        if link.spec.cells is not None:
            self._unhear_beyond(now_us, link.spec.cells, p_own)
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
                    self.counts[(s, d.reason)] += 1
                else:
                    at = hf.time_usec + int(round(d.delay_s * 1e6))
                    heapq.heappush(self.deliveries, (at, s, hf.time_usec, hf, d))
                    if link.copy_s is not None:  # a duplicate fault: the same frame once more, later
                        self.counts[(s, "duplicate")] += 1
                        heapq.heappush(
                            self.deliveries,
                            (at + int(round(link.copy_s * 1e6)), s, hf.time_usec, hf, d._replace(reason="duplicate")),
                        )
            self.undecided[s] = keep

    def deliver(self, now_us: int, p_own: np.ndarray, cur_usec: np.ndarray, cur_fields: np.ndarray) -> np.ndarray:
        """Deliver every decided frame due by now_us (range re-checked against p_own) into the newest
        state per slot (cur_usec, cur_fields); their modelled arrival times (us)."""
        p = (float(p_own[0]), float(p_own[1]), float(p_own[2]))
        done = []
        while self.deliveries and self.deliveries[0][0] <= now_us:
            at, s, sample_us, hf, d = heapq.heappop(self.deliveries)
            done.append(at)
            if d.delay_s > 0 and not self.model.still_in_range(d, hf.position, p):
                if d.reason != "duplicate":  # (a copy is in the books once, as made)
                    self.arrival_drops.append(d)
                    self.counts[(s, "out_of_range_at_arrival")] += 1
                continue
            if d.reason != "duplicate":  # (a copy is in the books as "duplicate", counted when made)
                self.counts[(s, "delivered")] += 1
            j = self.slot_of[s]
            if sample_us > cur_usec[j]:
                cur_usec[j] = sample_us
                cur_fields[j] = hf.fields
        return np.array(done, dtype=np.int64)

    def take_log(self) -> np.ndarray | None:
        """The decisions recorded since the last call (link.model.DECISION_DTYPE rows), or None."""
        if not (self.decisions or self.arrival_drops):
            return None
        out = decision_rows(self.decisions, self.arrival_drops)
        self.decisions, self.arrival_drops = [], []
        return out

    def accounts(self) -> list[dict[str, int]]:
        """Per slot: frames in flight (heard and not decided, or decided and not yet due; a duplicate's
        copies not counted) and what became of the rest, by reason."""
        out: list[dict[str, int]] = [{"in_flight": 0} for _ in self.ids]
        for s, frames in self.undecided.items():
            out[self.slot_of[s]]["in_flight"] += len(frames)
        for d in self.deliveries:
            if d[4].reason != "duplicate":
                out[self.slot_of[d[1]]]["in_flight"] += 1
        for (s, reason), n in self.counts.items():
            row = out[self.slot_of[s]]
            row[reason] = row.get(reason, 0) + n
        return out

    def _unhear_beyond(self, now_us: int, cells, p_own: np.ndarray) -> None:
        """Range-limited delivery: the frames sampled by now_us whose sender's cell is not among those
        ``cells`` decides at p_own forgotten as never heard (link.cells), counted in ``unheard``."""
        dropped = self.unheard
        for s, frames in self.undecided.items():
            due = [hf for hf in frames if hf.time_usec <= now_us]
            if not due:
                continue
            ok = cells.decided(np.array([hf.position for hf in due]).reshape(len(due), -1), p_own)
            if ok.all():
                continue
            gone = {id(hf) for hf, y in zip(due, ok.tolist()) if not y}
            self.undecided[s] = [hf for hf in frames if id(hf) not in gone]
            dropped[self.slot_of[s]] += len(gone)

    def drop_held(self, now_us: int | None = None, slot: int | None = None, reason: str | None = None) -> np.ndarray:
        """Frames dropped: those heard and sampled by now_us (a radio that is off), or every frame of
        sender ``slot`` heard or decided (it left the swarm); counted as ``reason`` if given.  Returns
        the count per slot (a duplicate's copies not counted)."""
        dropped = np.zeros(len(self.ids), dtype=np.int64)
        for s, frames in self.undecided.items():
            j = self.slot_of[s]
            keep = [hf for hf in frames if hf.time_usec > now_us] if slot is None else ([] if j == slot else frames)
            dropped[j] += len(frames) - len(keep)
            self.undecided[s] = keep
        if slot is not None:
            s = int(self.ids[slot])
            dropped[slot] += sum(1 for d in self.deliveries if d[1] == s and d[4].reason != "duplicate")
            self.deliveries = [d for d in self.deliveries if d[1] != s]
            heapq.heapify(self.deliveries)
        if reason is not None:
            for j in np.flatnonzero(dropped).tolist():
                self.counts[(int(self.ids[j]), reason)] += int(dropped[j])
        return dropped

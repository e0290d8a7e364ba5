"""The loop of a vehicle process: the node driven by a clock over an injected transport.

Protocol with the orchestrator (JSON payloads):

    clock   (orchestrator -> all)  {"mode": "lockstep", "until": K, "roster": [ids]}
                                   {"mode": "realtime", "start_wall": T0, "roster": [ids]}
                                   {"stop": true}
    status  (vehicle -> orchestrator) {"id", "state": ready|running|done, "k", "t", "eta", ...}

Lockstep: publish frame k, wait until every roster member's frame k is in
(republishing our own every ``resend_s`` in case a sample was lost before
the routes settled), step, repeat up to ``until``.  Deterministic: what a
step uses does not depend on timing.

Real time: at the absolute release time T0 + k h (monotonic clock, no
drift), take what has arrived, publish frame k, step.  A step that is not
finished by the next release (an implicit deadline of one period) is a
deadline miss; how late each step started is reported as lateness.

Zenoh callbacks only queue; all work happens on the loop's thread.
"""

from __future__ import annotations

import gc
import json
import queue
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from link.transport import Keys, Transport
from vehicle.node import NOT_A_VEHICLE_KEY, Node

__all__ = ["VehicleLoop", "Recorder", "LoopStats"]

_CLOCK, _IGNORE = -10, -11  # key ids that are not vehicles


class Recorder:
    """Where a vehicle writes what it did.  The process entry gives a file-backed one."""

    def sample(self, t: float, eta: np.ndarray, eta_dot: np.ndarray) -> None: ...

    def frame(self, data: bytes) -> None: ...

    def decisions(self, decided: list, arrival_drops: list) -> None:
        """Link decisions of the last step, and frames dropped on arrival."""

    def close(self) -> None: ...


@dataclass
class LoopStats:
    steps: int = 0
    misses: int = 0
    lateness_s: list[float] = field(default_factory=list)
    ages_s: list[float] = field(default_factory=list)
    resends: int = 0
    stall_s: float = 0.0
    delivery_err_s: list[float] = field(default_factory=list)  # real time: used - modelled delivery time
    worst_lateness_s: float = 0.0
    worst_k: int = -1

    def add_ages(self, ages: list[float], keep: int = 20000) -> None:
        self.ages_s.extend(ages)
        if len(self.ages_s) > 2 * keep:
            del self.ages_s[:-keep]


def _pct(xs: list[float], q: float) -> float | None:
    """Linear-interpolated percentile (numpy's default), in plain Python: numpy's first call costs ~10 ms,
    which twenty vehicles would pay at the same deadline."""
    if not xs:
        return None
    s = sorted(xs)
    pos = (len(s) - 1) * q / 100.0
    lo = int(pos)
    hi = min(lo + 1, len(s) - 1)
    return s[lo] + (s[hi] - s[lo]) * (pos - lo)


class VehicleLoop:
    def __init__(self, node: Node, transport: Transport, keys: Keys, recorder: Recorder, *,
                 rate_hz: float, clock: str = "lockstep", resend_s: float = 0.5, status_every_s: float = 0.5,
                 phase_spread: float = 0.5,
                 mono: Callable[[], float] = time.monotonic, wall: Callable[[], float] = time.time,
                 sleep: Callable[[float], None] = time.sleep):
        self.node, self.tr, self.keys, self.rec = node, transport, keys, recorder
        self.rate_hz, self.resend_s, self.status_every_s = rate_hz, resend_s, status_every_s
        self.phase_spread = phase_spread  # fraction of a period over which the swarm's releases are spread
        self._phase_s = 0.0
        self.mono, self.wall, self.sleep = mono, wall, sleep
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.stop = False
        self.roster: list[int] = []
        self.until = 0
        self.mode: str | None = None
        self.start_wall: float | None = None
        self.stats = LoopStats()
        self._k_frames, self._k_status, self._k_gcs = keys.frames(node.vid), keys.status(node.vid), keys.gcs(node.vid)
        self._key_ids: dict[str, int] = {}
        self._next_status = 0.0
        self._realtime_origin: float | None = None  # monotonic time of sim t = 0
        tr = transport
        # How frames reach the loop, by clock:
        #   lockstep   one queue for frames and clock messages alike, and the loop blocks on it (the
        #              orchestrator repeats the clock every second, so no wait outlasts that); no
        #              Python callback runs per frame
        #   real time, ideal link     frames are polled at each release: forty vehicles at 50 Hz do not
        #              pay a thread hand-off per frame
        #   real time, any other link a callback wakes the loop on each frame, so it is decided at once
        #              and delivered at its modelled time
        self.clock = clock
        if clock != "realtime":
            self._polled = tr.subscribe_polled(f"swarm/{keys.run}/**")
        else:
            if node.cfg.link.ideal:
                self._polled = tr.subscribe_polled(keys.all_frames)
            else:
                self._polled = None
                tr.subscribe(keys.all_frames, lambda key, data: self.inbox.put((key, data)))
            tr.subscribe(keys.clock, lambda key, data: self.inbox.put((key, data)))

    # -- messages -------------------------------------------------------------------------
    def _key_id(self, key: str) -> int:
        """What a key is: a vehicle's frames (its id; NOT_A_VEHICLE_KEY if the key names none), the
        clock (_CLOCK) or anything else (_IGNORE: other vehicles' status, ground-station views)."""
        kid = self._key_ids.get(key)
        if kid is None:
            if key == self.keys.clock:
                kid = _CLOCK
            elif key.endswith("/mavlink"):
                sender = Keys.vehicle_of(key)
                kid = int(sender) if sender.isdigit() and len(sender) < 4 else NOT_A_VEHICLE_KEY
            else:
                kid = _IGNORE
            if len(self._key_ids) < 10_000:
                self._key_ids[key] = kid
        return kid

    def _ingest(self, items: list[tuple[str, bytes]]) -> None:
        """Hand a poll's frames to the node in one batch; clock messages in their place in the order."""
        frames: list[bytes] = []
        kids: list[int] = []
        for key, data in items:
            kid = self._key_id(key)
            if kid >= 0:
                frames.append(data)
                kids.append(kid)
            elif kid == _CLOCK:
                if frames:
                    self.node.receive_batch(frames, kids)
                    frames, kids = [], []
                self._on_clock(data)
        if frames:
            self.node.receive_batch(frames, kids)

    def _on_clock(self, data: bytes) -> None:
        try:
            msg = json.loads(data)
        except ValueError:
            return
        if not isinstance(msg, dict):
            return
        if msg.get("stop"):
            self.stop = True
        if "roster" in msg:
            new = [int(x) for x in msg["roster"]]
            for gone in set(self.roster) - set(new):
                self.node.forget(gone)
            self.roster = new
        self.until = max(self.until, int(msg.get("until", 0)))
        self.mode = msg.get("mode", self.mode)
        if msg.get("start_wall") is not None:
            self.start_wall = float(msg["start_wall"])

    def _wait(self, timeout: float, block: bool = True) -> None:
        """Handle what is waiting, or wait for something: up to ``timeout`` in real time; in lockstep for
        the next message (``block``) or ``timeout`` at most (before the start, when nothing repeats yet)."""
        if self.clock == "realtime":
            self._drain(timeout=timeout)
            return
        items = self._polled.poll()
        if items:
            self._ingest(items)
        elif block:
            self._ingest([self._polled.recv()])  # bounded: the clock repeats every second
        else:
            time.sleep(min(timeout, 0.01))

    def _poll_frames(self) -> None:
        if self._polled is not None:
            items = self._polled.poll()
            if items:
                self._ingest(items)

    def _drain(self, timeout: float | None = None) -> bool:
        """Handle queued messages; with a timeout, wait that long for the first. True if any came."""
        items = []
        try:
            if timeout is not None:
                items.append(self.inbox.get(timeout=max(0.0, timeout)))
            while True:
                items.append(self.inbox.get_nowait())
        except queue.Empty:
            pass
        if items:
            self._ingest(items)
        return bool(items)

    def status(self, state: str, final: bool = False) -> dict:
        n = self.node
        st = self.stats
        if not final:  # periodic status: percentiles over the recent window only (sorting is not free)
            st = LoopStats(steps=st.steps, misses=st.misses, lateness_s=st.lateness_s[-1000:], ages_s=st.ages_s[-2000:],
                           resends=st.resends, stall_s=st.stall_s, delivery_err_s=st.delivery_err_s[-1000:],
                           worst_lateness_s=st.worst_lateness_s, worst_k=st.worst_k)
        msg = {
            "id": n.vid, "state": state, "k": n.k, "t": n.t, "eta": n.eta.tolist(), "eta_dot": n.eta_dot.tolist(),
            "rx": sum(n.rx.values()), "rx_by_sender": {str(k): v for k, v in sorted(n.rx.items())},
            "rejected": dict(n.rejected), "neighbours": n.neighbours_last, "misses": st.misses, "steps": st.steps,
            "lateness_p50_ms": _ms(_pct(st.lateness_s, 50)), "lateness_p99_ms": _ms(_pct(st.lateness_s, 99)),
            "age_p50_ms": _ms(_pct(st.ages_s, 50)), "age_p99_ms": _ms(_pct(st.ages_s, 99)),
            "age_max_ms": _ms(max(st.ages_s) if st.ages_s else None), "resends": st.resends,
            "delivery_err_p50_ms": _ms(_pct(st.delivery_err_s, 50)), "delivery_err_p99_ms": _ms(_pct(st.delivery_err_s, 99)),
            "delivery_err_max_ms": _ms(max(st.delivery_err_s) if st.delivery_err_s else None),
            "stall_s": st.stall_s, "worst_lateness_ms": _ms(st.worst_lateness_s), "worst_k": st.worst_k,
            "final": final,
        }
        if final:  # age of information per neighbour, summarised here (raw lists would be megabytes)
            msg["aoi"] = {str(s): a for s, a in sorted(n.aoi_summary().items())}
        self.tr.put(self._k_status, json.dumps(msg).encode())
        return msg

    def _maybe_status(self) -> None:
        now = self.mono()
        if now >= self._next_status:
            self._next_status = now + self.status_every_s
            self.status("running")

    # -- the run --------------------------------------------------------------------------
    def run(self) -> dict:
        """Announce readiness, wait for the start, run to the end (or a stop); returns the final status."""
        self.node.warm_up()
        for key in (self._k_frames, self._k_status, self._k_gcs):
            self.tr.prepare(key)
        # what exists now (modules, numpy, pymavlink tables) lives for the whole run: keep the cyclic
        # collector off it, or a full collection stalls a real-time step by tens of milliseconds
        gc.collect()
        gc.freeze()
        next_ready = 0.0
        while not self.stop and not (self.mode == "lockstep" and self.until > 0) \
                and not (self.mode == "realtime" and self.start_wall is not None):
            if self.mono() >= next_ready:
                self.status("ready")
                next_ready = self.mono() + 0.5
            self._wait(0.05, block=False)
        if not self.stop:
            if self.mode == "lockstep":
                self._lockstep()
            else:
                self._realtime()
        if self.node.k == self.node.cfg.steps:  # close the record with the state after the last step
            self.rec.sample(self.node.t, self.node.eta, self.node.eta_dot)
        return self.status("done", final=True)

    def _publish(self, frame: bytes) -> None:
        self.tr.put(self._k_frames, frame)
        self.rec.frame(frame)

    def _beat(self) -> None:
        """HEARTBEAT at 1 Hz on the frames key; at 4 Hz the ground-station view (map, attitude) on the gcs key."""
        k = self.node.k
        if k % max(1, int(round(self.rate_hz))) == 0:
            self._publish(self.node.heartbeat())
        if k % max(1, int(round(self.rate_hz / 4))) == 0:
            n = self.node
            for frame in n.encoder.ground_station(n.t, n.eta, n.eta_dot):
                self.tr.put(self._k_gcs, frame)
                self.rec.frame(frame)

    def _record(self, sample) -> None:
        self.rec.sample(*sample)
        self.stats.steps += 1
        node = self.node
        if node.decisions or node.arrival_drops:
            self.rec.decisions(node.decisions, node.arrival_drops)
            node.decisions = []
            node.arrival_drops = []

    def _deliver_events(self, now: float) -> float:
        """Real time, non-ideal link: decide what has arrived and deliver what is due *now*, not at the
        next control step; returns how long to sleep until the next delivery."""
        node = self.node
        self._poll_frames()
        now_us = int((now - self._realtime_origin) * 1e6)
        node.decide_sent(now_us, node.eta)
        done = node.deliver_due(now_us, node.eta)
        if done:
            t = (self.mono() - self._realtime_origin) * 1e6
            self.stats.delivery_err_s.extend((t - at) * 1e-6 for at in done)
        nxt = node.next_delivery_usec()
        return 0.05 if nxt is None else max(0.0, self._realtime_origin + nxt * 1e-6 - self.mono())

    def _lockstep(self) -> None:
        node = self.node
        while node.k < node.cfg.steps and not self.stop:
            while node.k >= self.until and not self.stop:
                self._wait(0.2)
            if self.stop:
                break
            frame = node.frame() if node.transmits else None
            if frame is not None:
                self._publish(frame)
            self._beat()
            t_wait = self.mono()
            resend_at = t_wait + self.resend_s
            while node.expects_from() and not node.has_step_from(self.roster) and not self.stop:
                self._wait(0.2)
                if self.mono() >= resend_at and frame is not None:
                    self.tr.put(self._k_frames, frame)
                    self.stats.resends += 1
                    resend_at = self.mono() + self.resend_s
            if self.stop:
                break
            self.stats.stall_s = max(self.stats.stall_s, self.mono() - t_wait)
            self._record(node.step())
            self.stats.add_ages(node.last_ages_s.tolist())
            self._maybe_status()

    def _realtime(self) -> None:
        node = self.node
        h = node.cfg.h_s
        # one origin for the whole run: absolute deadlines, no drift; each vehicle releases at its own
        # phase in the period (by id) so a swarm does not wake all at once and queue for the CPUs
        self._realtime_origin = self.mono() + (self.start_wall - self.wall())
        n = max(1, len(self.roster))
        rank = sorted(self.roster).index(node.vid) if node.vid in self.roster else 0
        self._phase_s = self.phase_spread * h * rank / n
        node.phase_us = int(round(self._phase_s * 1e6))  # states are stamped with when they are computed
        while node.k < node.cfg.steps and not self.stop:
            deadline = self._realtime_origin + node.k * h + self._phase_s
            while True:
                now = self.mono()
                # deliveries due by now go first, also those that fall on this very deadline
                next_delivery = 0.05 if node.cfg.link.ideal else self._deliver_events(now)
                remaining = deadline - now
                if remaining <= 0 or self.stop:
                    break
                self._drain(timeout=min(remaining, 0.05, next_delivery))
            if self.stop:
                break
            late = self.mono() - deadline
            self.stats.lateness_s.append(late)
            if late > self.stats.worst_lateness_s:
                self.stats.worst_lateness_s, self.stats.worst_k = late, node.k
            if len(self.stats.lateness_s) > 40000:
                del self.stats.lateness_s[:-20000]
            self._drain()
            self._poll_frames()
            if node.transmits:
                self._publish(node.frame())
            self._beat()
            now_us = (self.mono() - self._realtime_origin) * 1e6
            self._record(node.step())
            err = self.stats.delivery_err_s
            err.extend(now_us * 1e-6 - at * 1e-6 for at in node.just_delivered)
            if len(err) > 40000:
                del err[:-20000]
            if self.mono() > deadline + h:
                self.stats.misses += 1
            # wall-clock age of each state used: now - its sample time
            if len(node.last_ages_s):
                self.stats.add_ages(np.maximum(0.0, now_us * 1e-6 - (node.t - h - node.last_ages_s)).tolist())
            self._maybe_status()


def _ms(x: float | None) -> float | None:
    return None if x is None else round(1e3 * x, 3)

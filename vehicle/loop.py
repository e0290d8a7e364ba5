"""The loop of a vehicle process: the node driven by a clock over an injected transport.

Protocol with the orchestrator (JSON payloads):

    clock   (orchestrator -> all)  {"mode": "lockstep", "until": K, "roster": [ids]}
                                   {"mode": "realtime", "start_wall": T0, "roster": [ids]}
                                   {"stop": true}
    status  (vehicle -> orchestrator) {"id", "state": ready|running|done, "k", "t", "eta", ...}

Lockstep: publish frame k, do the last step's book-keeping (records,
status), wait until every roster member's frame k is in (in one call to the
subscription, ``Polled.gather``; republishing our own every ``resend_s`` in
case a sample was lost before the routes settled), step, repeat up to
``until``.  Deterministic: what a step uses does not depend on timing.

Real time: at the absolute release time T0 + k h (monotonic clock, no
drift), take what has arrived, step, publish frame k + 1 (the state the
step computed, stamped with its sample time t_{k+1}: it goes out as soon as
it is known, as in the lockstep loop, and no receiver uses it before that
time comes: frames are held until their sample time, and a modelled delay
counts from it).  So the emulator's own transport latency, up to a period,
is not added on top of the link's.  A step that is not finished by the next
release (an implicit deadline of one period) is a deadline miss; how late
each step started is reported as lateness.

Zenoh callbacks only queue; all work happens on the loop's thread.
"""

from __future__ import annotations

import gc
import json
import os
import queue
import resource
import time
from typing import Callable

import numpy as np

from link.transport import Keys, Transport
from vehicle.loopstats import LoopStats, ms, quantiles
from vehicle.node import NOT_A_VEHICLE_KEY, Node

__all__ = ["VehicleLoop", "Recorder"]

_CLOCK, _IGNORE = -10, -11  # key ids that are not vehicles


class Recorder:
    """Where a vehicle writes what it did.  The process entry gives a file-backed one."""

    def samples(self, rows: np.ndarray) -> None:
        """Own samples, rows of (t, eta (6), eta_dot (6)), oldest first."""

    def frame(self, data: bytes) -> None: ...

    def decisions(self, decided: list, arrival_drops: list) -> None:
        """Link decisions of the last step, and frames dropped on arrival."""

    def flush(self) -> None:
        """Write out what is held (the loop calls it every ``flush_every_s``)."""

    def close(self) -> None: ...


class VehicleLoop:
    def __init__(self, node: Node, transport: Transport, keys: Keys, recorder: Recorder, *,
                 rate_hz: float, clock: str = "lockstep", resend_s: float = 0.5, status_every_s: float = 0.5,
                 phase_spread: float = 0.25, flush_every_s: float = 0.5,
                 mono: Callable[[], float] = time.monotonic, wall: Callable[[], float] = time.time,
                 sleep: Callable[[float], None] = time.sleep):
        self.node, self.tr, self.keys, self.rec = node, transport, keys, recorder
        self.rate_hz, self.resend_s, self.status_every_s = rate_hz, resend_s, status_every_s
        # fraction of a period over which the swarm's releases are spread (by rank).  Measured at 40
        # vehicles and 50 Hz: 1.0 (evenly) 7% deadline misses, 0.5 ~2-3%, 0.25 ~1%: releases close
        # together let Zenoh batch the fan-out, and the idle rest of the period absorbs the bursts
        self.phase_spread = phase_spread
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
        self._every_heartbeat = max(1, int(round(rate_hz)))
        self._every_gcs = max(1, int(round(rate_hz / 4)))
        self._beat_phase = 0  # set from the vehicle's rank in the roster at the start
        self.loop_s: float | None = None  # wall time from the first step to the last
        self.loop_cpu_s: float | None = None  # CPU of the whole process (Zenoh's threads too) meanwhile
        self._next_status = 0.0
        self.flush_every_s = flush_every_s
        self._next_flush = 0.0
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
            if node.ideal:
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

    def _poll_sorted(self, need: int = 0) -> bool:
        """Take what the polled subscription holds (waiting until ``need`` frames are in, or a message
        that is not a frame): frames to the node in one batch, then the rest."""
        polled = self._polled
        if need:  # other vehicles' status and ground-station frames do not end the wait
            frames, kids, rest = polled.gather(self._key_ids, self._key_id, need, skip=_IGNORE)
        else:
            frames, kids, rest = polled.poll_sorted(self._key_ids, self._key_id)
        self._take(frames, kids)
        for key, data in rest:
            if self._key_id(key) == _CLOCK:
                self._on_clock(data)
        return bool(frames or rest)

    def _ingest(self, items: list[tuple[str, bytes]]) -> None:
        """Hand frames to the node in one batch; clock messages in their place in the order."""
        frames: list[bytes] = []
        kids: list[int] = []
        for key, data in items:
            kid = self._key_id(key)
            if kid >= 0:
                frames.append(data)
                kids.append(kid)
            elif kid == _CLOCK:
                self._take(frames, kids)
                frames, kids = [], []
                self._on_clock(data)
        self._take(frames, kids)

    def _take(self, frames: list[bytes], kids: list[int]) -> None:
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
        if self._poll_sorted():
            return
        if block:
            self._ingest([self._polled.recv()])  # bounded: the clock repeats every second
        else:
            time.sleep(min(timeout, 0.01))

    def _poll_frames(self) -> None:
        if self._polled is not None:
            self._poll_sorted()

    def _drain(self, timeout: float | None = None) -> bool:
        """Handle queued messages; with a timeout, wait that long for the first. True if any came."""
        items = []
        q = self.inbox
        if timeout is not None:
            try:
                items.append(q.get(timeout=max(0.0, timeout)))
            except queue.Empty:
                return False
        while not q.empty():  # one consumer: empty() is exact (and an exception per step is not free)
            items.append(q.get_nowait())
        if items:
            self._ingest(items)
        return bool(items)

    def status(self, state: str, final: bool = False) -> dict:
        n = self.node
        st = self.stats
        # periodic status: percentiles over the recent values only; the final one over all held
        lat, err = (1000, 1000) if not final else (None, None)
        # wall-clock age of the states used (sim-time in lockstep): over the last status period, or all held
        ages = n.aoi.recent_ages(None if final else max(1, int(self.status_every_s * self.rate_hz)),
                                 wall=self.clock == "realtime")
        lat_q, age_q, err_q = st.lateness_s.quantiles(lat), quantiles(ages), st.delivery_err_s.quantiles(err)
        msg = {
            "id": n.vid, "state": state, "k": n.k, "t": n.t, "eta": n.eta.tolist(), "eta_dot": n.eta_dot.tolist(),
            "rx": int(n.rx_n.sum()),
            "rejected": dict(n.rejected), "neighbours": n.neighbours_last, "misses": st.misses, "steps": st.steps,
            "lateness_p50_ms": ms(lat_q[0]), "lateness_p99_ms": ms(lat_q[1]),
            "age_p50_ms": ms(age_q[0]), "age_p99_ms": ms(age_q[1]),
            "age_max_ms": ms(float(ages.max()) if ages.size else None), "resends": st.resends,
            "delivery_err_p50_ms": ms(err_q[0]), "delivery_err_p99_ms": ms(err_q[1]),
            "delivery_err_max_ms": ms(st.delivery_err_s.max()),
            "stall_s": st.stall_s, "worst_lateness_ms": ms(st.worst_lateness_s), "worst_k": st.worst_k,
            "final": final, "loop_s": self.loop_s, "loop_cpu_s": self.loop_cpu_s,
        }
        if final:  # per neighbour: frames received, age of information (summarised: raw ages are megabytes)
            msg["rx_by_sender"] = {str(k): v for k, v in sorted(n.rx.items())}
            msg["aoi"] = {str(s): a for s, a in sorted(n.aoi_summary().items())}
        self.tr.put(self._k_status, json.dumps(msg).encode())
        return msg

    def _maybe_status(self) -> None:
        now = self.mono()
        if now >= self._next_flush:
            self._next_flush = now + self.flush_every_s
            self._flush()
        if now >= self._next_status:
            self._next_status = now + self.status_every_s
            self.status("running")

    # -- the run --------------------------------------------------------------------------
    def run(self) -> dict:
        """Announce readiness, wait for the start, run to the end (or a stop); returns the final status."""
        self.node.warm_up()
        quantiles(np.arange(3.0))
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
                # heartbeats from the moment a vehicle is up, as MAVLink has it (and the routes to every
                # subscriber are in place before the first state goes out)
                self._publish(self.node.heartbeat())
                next_ready = self.mono() + 0.5
            self._wait(0.05, block=False)
        if not self.stop:
            rank, n = self._rank()
            self._beat_phase = self._every_heartbeat * rank // n
            t0, cpu0 = self.mono(), _process_cpu_s()
            if self.mode == "lockstep":
                self._lockstep()
            else:
                self._realtime()
            self.loop_s, self.loop_cpu_s = self.mono() - t0, _process_cpu_s() - cpu0
        if self.clock == "realtime":
            self._wait_for_the_swarm()
            self._yield_cpu()
        if self.node.k == self.node.cfg.steps:  # close the record with the state after the last step
            self.node.record_final()
        self._flush()
        return self.status("done", final=True)

    def _wait_for_the_swarm(self) -> None:
        """Done in real time: wait (taking in what comes) until every vehicle's last step is past its
        deadline.  Forty vehicles writing their files and closing their sessions at once made the last
        steps of the others 50-380 ms late."""
        if self._realtime_origin is None or self.stop:
            return
        h = self.node.cfg.h_s
        end = self._realtime_origin + (self.node.cfg.steps + 1) * h
        while not self.stop and (remaining := end - self.mono()) > 0:
            self._drain(timeout=min(remaining, 0.05))
            self._poll_frames()

    @staticmethod
    def _yield_cpu() -> None:
        """Done in real time: what is left (the final status, the files, closing the session) must not
        make the vehicles still in their last steps late."""
        try:
            os.nice(10)
        except OSError:
            pass

    def _rank(self) -> tuple[int, int]:
        """This vehicle's rank in the roster, and the roster's size."""
        rank = sorted(self.roster).index(self.node.vid) if self.node.vid in self.roster else 0
        return rank, max(1, len(self.roster))

    def _publish(self, frame: bytes) -> None:
        self.tr.put(self._k_frames, frame)
        self.rec.frame(frame)

    def _beat(self) -> None:
        """HEARTBEAT at 1 Hz on the frames key; at 4 Hz the ground-station view (map, attitude) on the gcs
        key, its three frames in one sample (a MAVLink stream: any parser takes them one after another)."""
        k = self.node.k + self._beat_phase  # each vehicle at its own step: forty at once were a burst
        if k % self._every_heartbeat == 0:
            self._publish(self.node.heartbeat())
        if k % self._every_gcs == 0:
            n = self.node
            frames = n.encoder.ground_station(n.t, n.eta, n.eta_dot)
            self.tr.put(self._k_gcs, b"".join(frames))
            for frame in frames:
                self.rec.frame(frame)

    def _flush(self) -> None:
        if self.node.samples.n:
            self.rec.samples(self.node.samples.take())
        self.rec.flush()

    def _record(self) -> None:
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
            self.stats.delivery_err_s.extend((t - np.array(done, dtype=float)) * 1e-6)
        nxt = node.next_delivery_usec()
        return 0.05 if nxt is None else max(0.0, self._realtime_origin + nxt * 1e-6 - self.mono())

    def _lockstep(self) -> None:
        node = self.node
        owed = False  # a step whose book-keeping is still to do
        while node.k < node.cfg.steps and not self.stop:
            while node.k >= self.until and not self.stop:
                self._wait(0.2)
            if self.stop:
                break
            frame = node.frame() if node.transmits else None
            if frame is not None:
                self._publish(frame)
            self._beat()
            if owed:  # the book-keeping of the last step, while the others' frames of this one come in
                self._record()
                self._maybe_status()
                owed = False
            t_wait = self.mono()
            resend_at = t_wait + self.resend_s
            # the step's frames are waited for in one call and decoded together: they trickle in one
            # or two a wake-up, and a pass through this loop each was most of a lockstep tick.  The
            # wait is bounded: the clock message, repeated every second, ends it too
            roster = self.roster
            missing = node.expect(roster) if node.expects_from() else 0
            while missing and not self.stop:
                self._poll_sorted(need=missing)  # the node counts down ``missing`` as frames come in
                missing = node.missing if self.roster is roster else node.expect(roster := self.roster)
                if missing and frame is not None and self.mono() >= resend_at:
                    self.tr.put(self._k_frames, frame)
                    self.stats.resends += 1
                    resend_at = self.mono() + self.resend_s
            if self.stop:
                break
            self.stats.stall_s = max(self.stats.stall_s, self.mono() - t_wait)
            node.step()
            owed = True
        if owed:
            self._record()

    def _realtime(self) -> None:
        node = self.node
        h = node.cfg.h_s
        # one origin for the whole run: absolute deadlines, no drift; each vehicle releases at its own
        # phase in the period (by id) so a swarm does not wake all at once and queue for the CPUs
        origin = self._realtime_origin = self.mono() + (self.start_wall - self.wall())
        rank, n = self._rank()
        self._phase_s = self.phase_spread * h * rank / n
        node.phase_us = int(round(self._phase_s * 1e6))  # states are stamped with when they are computed
        # status and file writes of the swarm spread over their periods too: forty of each in the same
        # few milliseconds stalled every vehicle's next step
        self._next_status = origin + self.status_every_s * rank / n
        self._next_flush = origin + self.flush_every_s * (rank + 0.5) / n
        mono, stats, inbox, ideal = self.mono, self.stats, self.inbox, node.ideal
        # per step, as little Python as it takes: each wake-up finds the caches cold, and at forty
        # vehicles on two cores every microsecond of it is paid forty times
        while node.k < node.cfg.steps and not self.stop:
            deadline = origin + node.k * h + self._phase_s
            while True:
                now = mono()
                # deliveries due by now go first, also those that fall on this very deadline
                next_delivery = 0.05 if ideal else self._deliver_events(now)
                remaining = deadline - now
                if remaining <= 0 or self.stop:
                    break
                self._drain(timeout=min(remaining, 0.05, next_delivery))
            if self.stop:
                break
            late = mono() - deadline
            stats.lateness_s.add(late)
            if late > stats.worst_lateness_s:
                stats.worst_lateness_s, stats.worst_k = late, node.k
            if node.k == 0 and node.transmits:  # the initial state; every later one goes out when computed
                self._publish(node.frame())
            self._beat()
            if not inbox.empty():
                self._drain()
            self._poll_frames()
            now_us = (mono() - origin) * 1e6
            node.step(lag_s=(now_us - node.usec()) * 1e-6)  # wall-clock age of a state = its age + this lag
            if node.transmits and node.k < node.cfg.steps:
                self._publish(node.frame())
            self._record()
            if node.just_delivered:
                stats.delivery_err_s.extend(now_us * 1e-6 - np.array(node.just_delivered, dtype=float) * 1e-6)
            if mono() > deadline + h:
                stats.misses += 1
            self._maybe_status()


def _process_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime

"""The loop of a vehicle process: the node driven by a clock over an injected transport.

Protocol with the orchestrator (JSON payloads):

    clock   (orchestrator -> all)  {"until": K, "roster": [ids]}          lockstep: a step budget
                                   {"start_wall": T0, "roster": [ids]}    real time: a common origin
                                   {"stop": true}
    status  (vehicle -> orchestrator) {"id", "state": ready|running|done, "k", "t", "eta", ...}

The loop announces readiness, waits for the start, runs the steps and closes; everything that
depends on the clock (how frames arrive, when the run has started, the steps, the close) is the
clock's strategy (``vehicle.clock``), chosen once from the Clock the loop is given.  What both
share is here: messages and frames to the node, publishing, heartbeats and ground-station frames,
book-keeping, status and flushes.

Zenoh callbacks only queue; all work happens on the loop's thread.
"""

from __future__ import annotations

import gc
import json
import math
import queue
import resource
import time
from typing import TYPE_CHECKING, Any, Callable, cast

import numpy as np

from link.cells import Cells
from link.transport import UNCHECKED, Inbox, Keys, Transport
from link.udp_batch import RecvSlots
from link.udp_transport import split_frames
from vehicle import faults
from vehicle.clock import PHASE_SPREAD, STRATEGIES, Clock, Strategy
from vehicle.loopstats import LoopStats, ms, quantiles, rss_now_mb
from vehicle.node import NOT_A_VEHICLE_KEY, Node
from vehicle.records import Recorder

if TYPE_CHECKING:
    from vehicle.ground import GroundStation
    from vehicle.signing import Signer

__all__ = ["VehicleLoop", "Recorder", "READY_EVERY_S", "status_period_s"]

READY_EVERY_S = 0.5  # before the start: a ready status and a HEARTBEAT this often
QUEUE_PER_SOURCE = 64  # samples that may wait per sender (a second of states at 50 Hz, and more)
# the queue is shared by every sender: a flood on one key fills it for all, and what it pushes out is
# lost (not_heard); at 20 kHz 4096 samples are 0.2 s of flood, ~1 MB held at most
MIN_QUEUE = 4096
GROUND_EVERY_S = 0.01  # how often ground stations' messages are looked at (and answered), at most

_CLOCK, _IGNORE, _CONTROL, _RX = -10, -11, -12, -13  # key ids that are not vehicles
STATUS_PER_S = 200.0  # status messages a swarm sends a second at most (a vehicle's every 0.5 s up to 100)


def status_period_s(n_vehicles: int) -> float:
    """How often a vehicle of a swarm of n says its status: every 0.5 s, and less often past 100 vehicles
    (a status costs a vehicle most of a millisecond, and the orchestrator reads every one: at 20 Hz, one
    every 0.5 s was 86 us of each 0.8 ms step, measured at 12 vehicles on 2 cores)."""
    return max(0.5, n_vehicles / STATUS_PER_S)


class VehicleLoop:
    """One vehicle's run: ``node`` stepped under ``clock`` over ``transport``, recorded by ``recorder``."""

    def __init__(
        self,
        node: Node,
        transport: Transport,
        keys: Keys,
        recorder: Recorder,
        *,
        rate_hz: float,
        clock: Clock | str,
        resend_s: float = 0.5,
        status_every_s: float = 0.5,
        phase_spread: float = PHASE_SPREAD,
        flush_every_s: float = 0.5,
        mono: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
        sleep: Callable[[float], None] = time.sleep,
        signer: "Signer | None" = None,
        ground: "GroundStation | None" = None,
        ground_port=None,
        early_publish: bool = True,
        gcs_key: bool = True,
        join: dict | None = None,
        zenoh_stack: bool = False,
    ):
        self.node, self.tr, self.keys, self.rec = node, transport, keys, recorder
        # a new process of a vehicle that was killed (a kill or restart fault): {"life": n, "k": its first
        # step (lockstep), "start_wall" and "roster" (real time: it runs at once, from the current step)}
        self.join = join
        self._join_pending = join is not None
        self.stamped: Any = None  # what keeps receive times (a comms stack under test): a UDP transport, or _Arrivals
        # a real vehicle this process stands in for (swarm_emu.up.member): its state, not the law's, is sent
        # and recorded; the states delivered to it are sent on to it; while it is silent nothing is sent
        self.member: Any = None
        # the transport records each frame in the tlog itself, when it really sends it (a paced byte stream)
        self.records_sent = getattr(transport, "on_written", False) is not False
        self._members = set(node.ids.tolist())
        self.truth_to: tuple[tuple[str, int], Callable[..., Any]] | None = (
            None  # (address, send) of the truth feed as MAVLink, if any
        )
        self.truth_key: str | None = None  # the truth feed's Zenoh key, if any
        self.signer = signer  # message signing: every frame signed as it is sent (a resend signed again)
        # the ground-station side (vehicle.ground), and where its datagrams wait (a UdpTransport's side
        # queue: ``take_side``); its own socket (drained here) unless it is also the frames' transport
        self.ground, self.ground_port = ground, ground_port
        self._drain_ground = ground_port is not None and ground_port is not transport
        # whether a state may go out before its sample time (only the swarm's own vehicles then receive
        # it, and hold it until that time); False when frames leave for a tool swarm-emu does not own
        self.early_publish = early_publish
        self.gcs_key = gcs_key  # also put the ground-station view on swarm/<run>/<id>/gcs (Zenoh)
        self._next_ground = 0.0
        self._truth_enc: Any = None  # (a vehicle.codec.Encoder, made at the first truth frame)
        self.rate_hz, self.resend_s, self.status_every_s = rate_hz, resend_s, status_every_s
        # fraction of a period over which the swarm's releases are spread (by rank: vehicle.clock's
        # PHASE_SPREAD, measured)
        self.phase_spread = phase_spread
        self.mono, self.wall, self.sleep = mono, wall, sleep
        # every queue bounded: per source that sends to this vehicle, QUEUE_PER_SOURCE samples wait at most
        self.queue_capacity = max(MIN_QUEUE, QUEUE_PER_SOURCE * (len(node.ids) + 8))
        self.inbox = Inbox(self.queue_capacity)
        self.stop = False
        self.roster: list[int] = []
        self.until = 0  # lockstep: steps the orchestrator allows
        self.start_wall: float | None = None  # real time: wall-clock time of sim t = 0
        self.host: str | None = None  # across hosts: this vehicle's host, whose clock offset the clock message says
        self.stats = LoopStats()
        if join is not None:
            if join.get("start_wall") is not None:
                self.start_wall = float(join["start_wall"])
            self.roster = [int(v) for v in join.get("roster") or []]
        self.k_frames, self._k_status, self._k_gcs = keys.frames(node.vid), keys.status(node.vid), keys.gcs(node.vid)
        # a comms stack under test on Zenoh (link.external.zenoh): frames out on <id>/tx, in on <id>/rx (every
        # frame there its claimed sender's), each kept with its receive time to measure the stack from outside
        self.zenoh_stack = zenoh_stack
        if zenoh_stack:
            self.k_frames = keys.tx(node.vid)
            self.stamped = _Arrivals()
        self._key_ids: dict[str, int] = {}
        self._every_heartbeat = max(1, int(round(rate_hz)))
        self._every_gcs = max(1, int(round(rate_hz / 4)))
        self._beat_phase = 0  # set from the vehicle's rank in the roster at the start
        self.loop_s: float | None = None  # wall time from the first step to the last
        self.loop_cpu_s: float | None = None  # CPU of the whole process (Zenoh's threads too) meanwhile
        self.next_status = 0.0
        self.flush_every_s = flush_every_s
        self.next_flush = 0.0
        self.polled: Any = None  # the polled subscription (the transport's own kind), if the clock takes frames so
        self.clock = Clock(clock)
        self.strategy: Strategy = STRATEGIES[self.clock](self)
        # range-limited delivery (link.cells) cuts what the transport carries in real time; a lockstep step
        # hears every frame (it waits for all of them) and the node decides those of its cells, as sim does
        self.cells = node.cfg.link.cells if not self.strategy.one_queue and not zenoh_stack else None
        self._cell_span: tuple[int, int, int, int] | None = None
        self._cell_at: tuple[float, float] | None = None  # where the cells were last followed from
        self.kernel_loads: Callable[[], int] | None = None  # (vehicle.kernels.count_kernel_loads, if counted)
        self.cells_outrun = 0  # times a vehicle moved more than the margin between two looks (see follow_cells)
        self._subscribe(self.strategy.one_queue)

    def _subscribe(self, one_queue: bool) -> None:
        """Every key of the run in one polled subscription (``one_queue``: lockstep, where a clock message
        holds its place among the frames), or the frames polled and the clock and control messages queued
        as they come (real time); a comms stack's deliveries on Zenoh are queued, stamped as they come."""
        tr, keys = self.tr, self.keys
        tr.declare_keys([keys.frames(v) for v in self.node.cfg.offsets_m])  # (any other: _key_id)
        if one_queue:
            self.polled = tr.subscribe_run(keys, self.queue_capacity)
            return
        if self.zenoh_stack:
            self.polled = None
            tr.subscribe(keys.rx(self.node.vid), lambda key, data: self.stamped.on_sample(self.inbox, key, data))
        elif self.cells is not None:  # range-limited delivery: the frames of the cells near, followed as it moves
            self.polled = tr.subscribe_cells(keys.all_frames, self.queue_capacity)
            self.follow_cells()
        else:
            self.polled = tr.subscribe_polled(keys.all_frames, self.queue_capacity)
        for k in (keys.clock, keys.control):
            tr.subscribe(k, lambda key, data: self.inbox.put((key, data)))

    # -- messages -------------------------------------------------------------------------
    def _key_id(self, key: str) -> int:
        """What a key is: a vehicle's frames (its id; NOT_A_VEHICLE_KEY if the key names none), the
        clock (_CLOCK) or anything else (_IGNORE: other vehicles' status, ground-station views)."""
        kid = self._key_ids.get(key)
        if kid is None:
            if key == self.keys.clock:
                kid = _CLOCK
            elif key == self.keys.control:
                kid = _CONTROL
            elif key == self.keys.unchecked_frames:
                kid = UNCHECKED
            elif self.zenoh_stack and key == self.keys.rx(self.node.vid):
                kid = _RX  # (the claimed sysid, frame by frame: ``ingest``)
            elif key.endswith("/mavlink") or key.count("/") == 4 and key.split("/")[3] == "mavlink":  # (or a cell's)
                sender = Keys.vehicle_of(key)
                kid = int(sender) if sender.isdigit() and len(sender) < 4 else NOT_A_VEHICLE_KEY
            else:
                kid = _IGNORE
            if len(self._key_ids) < 10_000:
                self._key_ids[key] = kid
                self.tr.declare_keys((key,))  # (a cell's key, a status, the clock: routed from a cache)
        return kid

    def poll_sorted(self, need: int = 0) -> bool:
        """Take what the polled subscription holds (waiting until ``need`` frames are in, or a message
        that is not a frame): frames to the node in one batch, then the rest."""
        # (other vehicles' status and ground-station frames do not end a wait for frames)
        frames, kids, rest = self.polled.gather(self._key_ids, self._key_id, need, skip=_IGNORE if need else None)
        self._take(frames, kids)
        for key, data in rest:
            kid = self._key_id(key)
            if kid == _CLOCK:
                self._on_clock(data)
            elif kid == _CONTROL:
                self._on_control(data)
        return bool(frames or rest)

    def ingest(self, items: list[tuple[str, bytes]]) -> None:
        """Hand frames to the node in one batch; clock messages in their place in the order."""
        frames: list[bytes] = []
        kids: list[int] = []
        for key, data in items:
            kid = self._key_id(key)
            if kid == _RX:  # from a comms stack: the sender it claims (a member's budget; signing tells forgeries)
                kid = data[5] if len(data) > 5 and data[0] == 0xFD and data[5] in self._members else NOT_A_VEHICLE_KEY
            if kid >= 0 or kid == UNCHECKED:
                frames.append(data)
                kids.append(kid)
            elif kid == _CLOCK:
                self._take(frames, kids)
                frames, kids = [], []
                self._on_clock(data)
            elif kid == _CONTROL:
                self._on_control(data)
        self._take(frames, kids)

    def _take(self, frames: "list[bytes] | RecvSlots", kids: list[int] | None) -> None:
        if frames and kids is None:  # (read into slots: link.udp_batch)
            self.node.receive_packed(*cast(RecvSlots, frames).frames())
        elif frames:
            self.node.receive_batch(cast(list, frames), cast(list, kids))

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
        if msg.get("start_wall") is not None:  # (in this host's clock: the orchestrator's plus its offset)
            self.start_wall = float(msg["start_wall"]) + float((msg.get("offsets_s") or {}).get(self.host, 0.0))

    def _on_control(self, data: bytes) -> None:
        """A fault begun or ended live (swarm_emu.up.control checked it): ``faults.on_control``."""
        try:
            msg = json.loads(data)
        except ValueError:
            return
        if isinstance(msg, dict):
            events = faults.on_control(self.node, msg)
            if events:
                self.rec.events(events)

    def poll_frames(self) -> None:
        if self.polled is not None:
            self.poll_sorted()

    def next_message(self) -> None:
        """Wait for the next message of the one polled subscription, and handle it (lockstep)."""
        self.ingest([self.polled.recv()])

    def event(self, event: dict) -> None:
        self.rec.events([event])

    def spread_books(self, origin: float, rank: int, n: int) -> None:
        """Status and file writes at this vehicle's phase of their periods from ``origin``: forty of each in
        the same few milliseconds stalled every vehicle's next step."""
        self.next_status = origin + self.status_every_s * rank / n
        self.next_flush = origin + self.flush_every_s * (rank + 0.5) / n

    def drain(self, timeout: float | None = None) -> bool:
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
            self.ingest(items)
        return bool(items)

    def status(self, state: str, final: bool = False) -> dict:
        n = self.node
        st = self.stats
        # periodic status: percentiles over the recent values only; the final one over all held
        lat, err = (1000, 1000) if not final else (None, None)
        # wall-clock age of the states used (sim-time in lockstep): over the last status period, or all held
        ages = n.aoi.recent_ages(
            None if final else max(1, int(self.status_every_s * self.rate_hz)), wall=self.strategy.wall_ages
        )
        lat_q, age_q, err_q = st.lateness_s.quantiles(lat), quantiles(ages), st.delivery_err_s.quantiles(err)
        msg = {
            "id": n.vid,
            "state": state,
            "k": n.k,
            "t": n.t,
            "eta": n.eta.tolist(),
            "eta_dot": n.eta_dot.tolist(),
            "rx": int(n.rx_n.sum()),
            "rejected": dict(n.rejected),
            "neighbours": n.neighbours_last,
            "misses": st.misses,
            "steps": st.steps,
            "lateness_p50_ms": ms(lat_q[0]),
            "lateness_p99_ms": ms(lat_q[1]),
            "age_p50_ms": ms(age_q[0]),
            "age_p99_ms": ms(age_q[1]),
            "age_max_ms": ms(float(ages.max()) if ages.size else None),
            "resends": st.resends,
            "queue_dropped": self.inbox.dropped + getattr(self.polled, "dropped", 0),
            "delivery_err_p50_ms": ms(err_q[0]),
            "delivery_err_p99_ms": ms(err_q[1]),
            "delivery_err_max_ms": ms(st.delivery_err_s.max()),
            "stall_s": st.stall_s,
            "worst_lateness_ms": ms(st.worst_lateness_s),
            "worst_k": st.worst_k,
            "skipped": st.skipped,
            "life": self.join.get("life", 0) if self.join else 0,
            "final": final,
            "loop_s": self.loop_s,
            "loop_cpu_s": self.loop_cpu_s,
            "rss_now_mb": rss_now_mb(),
        }
        if self.kernel_loads is not None:  # numba compiler-lock takes: kernels compiled or loaded here (0 forked warm)
            msg["kernel_loads"] = self.kernel_loads()
        if self.cells is not None:  # range-limited delivery: cells heard now, and moves past the margin
            msg["cells"] = {"listened": len(self.polled.cells), "outrun": self.cells_outrun}
        if self.ground is not None:
            g = self.ground
            msg["ground"] = {
                **g.counts,
                "saturated": n.gcs_encoder.saturated,
                "links": [
                    {"sysid": ln["sysid"], "addr": f"{a[0]}:{a[1]}", "up": ln["up"]} for a, ln in g.links.items()
                ],
            }
        udp = self.ground_port if self.ground_port is not None else None
        if udp is not None:
            msg["udp"] = {
                "received": udp.received,
                "send_errors": udp.send_errors,
                "side_dropped": udp.side_dropped,
                "cells_foreign": udp.cells_foreign,  # (range-limited delivery: see UdpTransport)
                "own_echoes": udp.own_echoes,  # (its own frames, looped back by a multicast group: dropped)
            }
        if self.member is not None:
            msg["external"] = dict(self.member.counts)
        line_counts = getattr(self.tr, "line_counts", None)  # a swarm link on a byte stream (link.stream_transport)
        if line_counts is not None:
            msg["line"] = line_counts()
        if final:  # per neighbour: frames received, age of information (summarised: raw ages are megabytes)
            msg["rx_by_sender"] = {str(k): v for k, v in sorted(n.rx.items())}
            msg["sent"] = n.sent
            msg["accounting"] = {str(s): row for s, row in sorted(n.accounting().items())}
            msg["aoi"] = {str(s): a for s, a in sorted(n.aoi_summary().items())}
            msg["silence_max_s"] = {str(s): a for s, a in sorted(n.silences().items())}
        self.tr.put(self._k_status, json.dumps(msg).encode())
        return msg

    def service_ground(self) -> None:
        """Answer what ground stations sent since the last call (between steps: a parameter set now takes
        effect at the next step), and note their links; at most every GROUND_EVERY_S of wall time (in
        lockstep a step is a tenth of a millisecond, and a look at the socket a few microseconds)."""
        g = self.ground
        if g is None:
            return
        now = self.mono()
        if now < self._next_ground:
            return
        self._next_ground = now + GROUND_EVERY_S
        items = self.ground_port.take_side(drain=self._drain_ground)
        g.handle(items, now) if items else g.tick(now)
        if g.events:
            self.rec.events(g.events)
            g.events = []

    def maybe_status(self) -> None:
        self.service_ground()
        now = self.mono()
        if now >= self.next_flush:
            self.next_flush = now + self.flush_every_s
            self._flush()
        if now >= self.next_status:
            self.next_status = now + self.status_every_s
            self.status("running")

    # -- the run --------------------------------------------------------------------------
    def run(self) -> dict:
        """Announce readiness, wait for the start, run to the end (or a stop); returns the final status."""
        self.node.warm_up()
        if self.signer is not None:  # (its compiled part loaded now, not at the first deadline)
            self.signer.sign(b"\xfd" + bytes(11))
        quantiles(np.arange(3.0))
        for key in (self.k_frames, self._k_status, self._k_gcs):
            self.tr.prepare(key)
        # what exists now (modules, numpy, pymavlink tables) lives for the whole run: keep the cyclic
        # collector off it, or a full collection stalls a real-time step by tens of milliseconds
        gc.collect()
        gc.freeze()
        strategy = self.strategy
        next_ready = 0.0
        while not self.stop and not strategy.started():
            if self.mono() >= next_ready:
                self.status("ready")
                self.service_ground()
                if self.ground is not None:
                    self.ground.send_heartbeat()
                # heartbeats from the moment a vehicle is up, as MAVLink has it (and the routes to every
                # subscriber are in place before the first state goes out)
                self.publish(self.node.heartbeat())
                next_ready = self.mono() + READY_EVERY_S
            strategy.wait(0.05, block=False)
        self.node.started = True
        if not self.stop:
            rank, n = self.rank()
            self._beat_phase = self._every_heartbeat * rank // n
            t0, cpu0 = self.mono(), _process_cpu_s()
            strategy.run()
            self.loop_s, self.loop_cpu_s = self.mono() - t0, _process_cpu_s() - cpu0
        strategy.finish()
        if strategy.one_queue and self.polled is not None:
            # nothing is read after the last step: said now, or the router queues the others' final statuses
            # for a vehicle about to exit, and a full queue holds every BLOCK put behind it 5 s (docs/up.md)
            self.polled.close()
        if self.node.k == self.node.cfg.steps:  # close the record with the state after the last step
            self.node.record_final()
        self._flush()
        return self.status("done", final=True)

    def rank(self) -> tuple[int, int]:
        """This vehicle's rank in the roster, and the roster's size."""
        rank = sorted(self.roster).index(self.node.vid) if self.node.vid in self.roster else 0
        return rank, max(1, len(self.roster))

    def publish(self, frame: bytes) -> None:
        """Send a frame to the swarm (signed here, each time it is sent) and record it in the tlog."""
        if self.member is not None and self.member.silent:
            return  # (a real vehicle that is not heard is not spoken for)
        if self.signer is not None:
            frame = self.signer.sign(frame)
        if self._join_pending:  # a new process's first frame: when it is back (kill-to-rejoin time)
            self._join_pending = False
            self.rec.events(
                [
                    {
                        "event": "joined",
                        "vehicle": self.node.vid,
                        "life": (self.join or {}).get("life"),
                        "k": self.node.k,
                        "t": self.node.t,
                        "wall": self.wall(),
                    }
                ]
            )
        if self.cells is not None:
            self.follow_cells()
            self.tr.put_cell(self.k_frames, self.cells.own_cell(self.node.eta), frame)
        else:
            self.tr.put(self.k_frames, frame)
        if not self.records_sent:
            self.rec.frame(frame, self.strategy.tlog_time())

    def follow_cells(self) -> None:
        """Listen to the cells near the vehicle now (link.cells), if they changed since the last look: new
        ones joined before old ones are left.  A move of more than the margin since the last look is
        counted (``cells_outrun``, an event the first time): frames in range may have gone unheard."""
        cells, eta = cast(Cells, self.cells), self.node.eta
        n, e = float(eta[0]), float(eta[1])
        if self._cell_at is not None:
            dn, de = n - self._cell_at[0], e - self._cell_at[1]
            if dn * dn + de * de > cells.margin_m * cells.margin_m:
                self.cells_outrun += 1
                if self.cells_outrun == 1:
                    self.event(
                        {
                            "event": "cells_outrun",
                            "vehicle": self.node.vid,
                            "k": self.node.k,
                            "moved_m": math.hypot(dn, de),
                        }
                    )
        self._cell_at = (n, e)
        span = cells.span(n, e, cells.listen_m)
        if span != self._cell_span:
            self._cell_span = span
            self.polled.listen(cells.listened(eta))

    def beat(self) -> None:
        """HEARTBEAT at 1 Hz on the frames key; the ground-station streams due at this step (the ground
        station's, ``vehicle.gcs_streams``; without one, the view at 4 Hz) on the gcs key, in one sample (a
        MAVLink stream: any parser takes them one after another), and to the ground stations."""
        k = self.node.k + self._beat_phase  # each vehicle at its own step: forty at once were a burst
        if k % self._every_heartbeat == 0:
            self.publish(self.node.heartbeat())
            if self.ground is not None:
                self.ground.send_heartbeat()
        n = self.node
        if self.ground is not None:
            frames = self.ground.stream(k)
        elif self.gcs_key and k % self._every_gcs == 0:
            frames = n.gcs_encoder.ground_station(n.t, n.eta, n.eta_dot)
        else:
            frames = None
        if frames:
            if self.signer is not None:
                frames = [self.signer.sign(f) for f in frames]
            if self.gcs_key:
                self.tr.put(self._k_gcs, b"".join(frames))
            if self.ground is not None:
                self.ground.send_view(frames)  # (signed already)
            t = self.strategy.tlog_time()
            for frame in frames:
                self.rec.frame(frame, t)

    def flush(self) -> None:
        self._flush()

    def _flush(self) -> None:
        if self.member is not None and self.member.events:
            self.rec.events(self.member.events)
            self.member.events = []
        if self.stamped is not None:
            got = self.stamped.take_arrivals()
            if got:
                self.rec.arrivals(got)
        if self.node.samples.n:
            self.rec.samples(self.node.samples.take())
        decided = self.node.take_decisions()
        if decided is not None:
            self.rec.decisions(decided)
        self.rec.flush()

    def record(self) -> None:
        self.stats.steps += 1
        node = self.node
        if self.truth_key is not None:  # the truth feed: the true state after the step, at its sample time
            if self._truth_enc is None:  # the truth feed: a link of its own, with its own sequence
                from vehicle.codec import Encoder

                self._truth_enc = Encoder(node.vid, origin=node.encoder.origin)
            frame = self._truth_enc.odometry(node.usec() * 1e-6, node.eta, node.eta_dot)
            self.tr.put(self.truth_key, frame)  # (a UDP transport puts what is not a frame on its control side)
            if self.truth_to is not None:
                self.truth_to[1](self.truth_to[0], frame)
        if node.applied:  # scheduled parameters set at this step
            self.rec.events(node.applied)
            node.applied = []


class _Arrivals:
    """Frames a comms stack delivered on Zenoh, each with its receive time (ns, wall clock), taken in the
    subscription's callback, as they come (a list append: safe across the callback's thread).  A sample
    of several frames back to back is taken frame by frame, as a datagram of them is (split_frames)."""

    def __init__(self) -> None:
        self.items: list[tuple[int, bytes]] = []

    def on_sample(self, inbox, key: str, data: bytes) -> None:
        t = time.time_ns()
        for piece in split_frames(data) or [data]:
            self.items.append((t, piece))
            inbox.put((key, piece))

    def take_arrivals(self) -> list[tuple[int, bytes]]:
        out, self.items = self.items, []
        return out


def _process_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime

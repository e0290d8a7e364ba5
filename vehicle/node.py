"""One vehicle's step logic, independent of transport and clock.

    receive_batch(frames, key ids)  decode a poll's worth of frames at once (compiled), reject what is
                    bad (counted by reason), hold the rest for the link model; receive(frame) does one
    frame()         this vehicle's ODOMETRY for its current step
    step()          put the frames sent by now to the link model (its link path, with this vehicle's
                    position now: vehicle.rxlink compiled, or vehicle.delivery's reference), deliver
                    those due (re-checking range on arrival), take the fresh states delivered, u from
                    the consensus law, integrate, advance k; returns the sample it recorded
                    (t, eta, eta_dot)

A lockstep loop calls frame -> (wait until every roster member's frame of
this step is in) -> step; a real-time loop does the same at each deadline
without waiting.  The arithmetic is that of ``swarm_emu.sim`` to the bit:
the same wire round trip, the same range test, neighbours summed in id order.
Link decisions are made at step time, not on arrival, so what a step uses
does not depend on when the OS delivered the bytes.

Per-sender state lives in arrays indexed by *slot* (the sender's rank among
the swarm's ids), so a step costs a fixed number of array operations, not
Python per neighbour: newest sample heard, frames received, the current
(newest delivered) wire fields and their sample time.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from link.model import LinkSpec
from vehicle import faults, framing, kernels
from vehicle.codec import CRC_EXTRA, FAST_DECODE, REASONS, Decoder, Encoder, GeoOrigin, Heard, Heartbeat, Rejected
from vehicle.consensus import Gains
from vehicle.delivery import ReferenceLink
from vehicle.dynamics import Limits
from vehicle.held import HeldFrames
from vehicle.records import AgeLog, Samples
from vehicle.rxlink import RxLink

if TYPE_CHECKING:
    from vehicle.signing import Verifier

__all__ = ["NodeConfig", "Node", "AgeLog", "Samples", "NOT_A_VEHICLE_KEY", "LINK_PATHS"]

LINK_PATHS = ("auto", "compiled", "reference")  # NodeConfig.link_path

NOT_A_VEHICLE_KEY = 1 << 20  # key id of a key that names no vehicle: matches no sysid
# What a receiver takes from one source (the vehicle a key names; keys that name none share one
# bucket) before parsing: a token per frame, BUDGET_PER_STEP more each step, at most BUDGET_BURST
# held.  A sender sends one state a step, a heartbeat a second and, in lockstep, a resend every half
# second it waits: a legitimate swarm stays far inside; a flood past it is dropped unparsed (flood).
BUDGET_PER_STEP = 4.0
BUDGET_BURST = 64.0
FUTURE_SLACK_S = 0.1  # a frame may be stamped up to two transmit periods and this far ahead of its receiver
REJOIN_AFTER_S = 1.0  # a sender silent this long (or three transmit periods) is taken back whatever its stamps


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
    # how the link is decided: "auto", an ideal link inside the step's kernel (kernels.control_k) and any
    # other by the compiled link model (vehicle.rxlink); "compiled", every link by the compiled model;
    # "reference", every link by link.model.LinkReceiver, in Python, frame by frame (vehicle.delivery).
    # Tests hold the three equal, bit for bit
    link_path: str = "auto"
    origin: GeoOrigin = field(default_factory=GeoOrigin)  # of the local NED frame, for ground stations' maps
    schedule: tuple[tuple[int, str, float], ...] = ()  # (step, parameter, value), by step: set at its start
    faults: tuple[tuple[int, int, str, object], ...] = ()  # (k0, k1, kind, value): thruster, wrong, stuck


def _buffers(cap: int) -> tuple[np.ndarray, ...]:
    """Five int64 arrays and a (cap, 13) float one."""
    return (*(np.empty(cap, dtype=np.int64) for _ in range(5)), np.empty((cap, 13)))


class Node:
    """One vehicle's state and step logic, transport- and clock-free (see the module docstring): frames
    in (receive_batch), its frame out (frame), one control step (step)."""

    cfg: NodeConfig  # (declared here for the modules that read a node and are imported by this one)
    vid: int

    def __init__(self, cfg: NodeConfig, eta0: np.ndarray, eta_dot0: np.ndarray, verifier: "Verifier | None" = None):
        self.cfg = cfg
        self.vid = cfg.vid
        self.eta = np.array(eta0, dtype=float)
        self.eta_dot = np.array(eta_dot0, dtype=float)
        self.k = 0
        self.phase_us = 0  # real time: steps run (and are stamped) this long after k h
        # real time: the wall clock's sim time (us), set by the loop as it wakes; frames are judged (how far
        # ahead, the flood budget's refill) against the later of it and this vehicle's own step, so a
        # vehicle that falls behind real time does not take its neighbours' frames for the future
        self.wall_us = 0
        self.verifier = verifier  # message signing: every frame's signature checked before anything else
        self.started = False  # HEARTBEAT says ACTIVE from the start of the run, STANDBY before
        self.encoder = Encoder(cfg.vid, origin=cfg.origin)  # the swarm link: ODOMETRY and HEARTBEAT, one sequence
        # the ground-station link has a sequence of its own, consecutive on it (a ground station counts the
        # gaps of one sysid's sequence as lost frames: one counter for both links looked like 78% loss)
        self.gcs_encoder = Encoder(cfg.vid, origin=cfg.origin)
        self.decoder = Decoder()
        if cfg.link_path not in LINK_PATHS:
            raise ValueError(f"link_path must be one of {', '.join(LINK_PATHS)}, not {cfg.link_path!r}")
        ids = sorted(int(v) for v in cfg.offsets_m)
        if ids and not 0 <= ids[0] <= ids[-1] <= 255:
            raise ValueError(f"vehicle ids must be MAVLink sysids 0..255, got {ids[0]}..{ids[-1]}")
        self.ids = np.array(ids, dtype=np.int64)  # slot -> vehicle id
        self.slot_of = np.full(256, -1, dtype=np.int64)  # vehicle id -> slot
        self.slot_of[self.ids] = np.arange(len(ids))
        n = len(ids)
        self._offsets_m = np.array([cfg.offsets_m[v] for v in ids], dtype=float).reshape(n, 3)
        self._offset_own_m = np.array(cfg.offsets_m[cfg.vid], dtype=float)
        self.newest = np.full(n, -1, dtype=np.int64)  # per slot: newest sample time heard (usec)
        self.rx_n = np.zeros(n, dtype=np.int64)  # per slot: frames received
        self.cur_usec = np.full(n, -1, dtype=np.int64)  # per slot: sample time of the current state
        self.cur_fields = np.zeros((n, 13))  # per slot: wire fields of the newest state delivered by now
        self._delivered_n = np.zeros(n, dtype=np.int64)  # ideal link: per slot
        self._out_of_range_n = np.zeros(n, dtype=np.int64)
        # ideal link: the frames heard, not yet due (vehicle.held); and where a receive writes what it
        # decoded of each frame (both grown on demand)
        self.held = HeldFrames(4 * n + 16)
        self._rx_out = _buffers(4 * n + 16)  # code, slot, sysid, seq, usec (int64), fields (13 float)
        self._counts = np.zeros(framing.N_CODES, dtype=np.int64)
        tx_period_s = cfg.tx_every * cfg.h_s
        self._future_us = int(round((2 * tx_period_s + FUTURE_SLACK_S) * 1e6))
        self._h_us = max(1, int(round(cfg.h_s * 1e6)))
        self._rejoin_us = int(round(max(REJOIN_AFTER_S, 3 * tx_period_s) * 1e6))
        self._accepted_at = np.full(n, -(1 << 50), dtype=np.int64)  # per slot: receiver time of the last accepted
        self.rejoins = np.zeros(n, dtype=np.int64)  # per slot: times a sender was taken back (see ingest_k)
        self.admitted = np.zeros(n, dtype=np.int64)  # per slot: frames accepted, each then the link model's
        self.silence_us = np.zeros(n, dtype=np.int64)  # per slot: longest a sender heard once went unheard
        self.sent = 0  # state frames this vehicle made (resends of one are not counted again)
        self._tokens = np.full(n + 1, BUDGET_BURST)  # per slot, and one for keys that name no vehicle
        self._refilled_k = 0  # the step the tokens were last refilled for (refilled lazily, in budget_k)
        self._taken, self._pre = np.empty(64, dtype=np.bool_), np.empty(64, dtype=np.int64)  # budget_k's out
        self._want_slots, self._want_usec = np.empty(0, dtype=np.int64), 0  # see expect()
        self.missing = 0  # of the senders expected, how many have not sent the step's frame yet
        self.just_delivered = np.empty(
            0, dtype=np.int64
        )  # modelled arrival times (us) of the frames the last step took
        self.aoi = AgeLog(n)
        self.samples = Samples()
        self._link_counts: Counter = Counter()  # (sender, "forgotten") -> frames dropped with a sender that left
        self.rejected: Counter[str] = Counter()  # reasons
        self.heartbeats: Counter[int] = Counter()
        self.neighbours_last = 0
        self.schedule = sorted(cfg.schedule)  # the parameters schedule, not yet applied
        self.applied: list[dict] = []  # scheduled parameters set (events), not yet collected
        self._derive(cfg)
        self._stale_us = float(cfg.stale_s * 1e6)
        self._roster_slots: tuple[object, np.ndarray] = (None, np.empty(0, dtype=np.int64))
        # (a computed property of the link spec: asked for every frame)
        self.ideal = cfg.link.ideal and cfg.link_path == "auto"
        self.reference = cfg.link_path == "reference"
        # any link but the ideal one (whose frames control_k settles itself): the compiled link path, or the
        # reference it is held to; each owns its frames, its decisions and its books
        self.rxlink: RxLink | ReferenceLink | None = (
            None
            if self.ideal
            else ReferenceLink(cfg.link, ids, cfg.vid)
            if self.reference
            else RxLink(cfg.link, ids, cfg.vid)
        )
        self.fault_state = faults.FaultState.of(cfg, ids, self.ideal)  # what the vehicle's faults keep
        self._dropped_n: dict[str, np.ndarray] = {}  # ideal link: reason -> frames dropped per slot

    @property
    def t(self) -> float:
        return self.k * self.cfg.h_s

    def usec(self, k: int | None = None) -> int:
        """Time stamp (us) of step k: k h, plus this vehicle's release phase in real time."""
        return int(round((self.k if k is None else k) * self.cfg.h_s * 1e6)) + self.phase_us

    def now_us(self) -> int:
        """The receiver's clock for judging frames: its step's stamp, or the wall clock's if that is later."""
        u = self.usec()
        return u if u >= self.wall_us else self.wall_us

    @property
    def transmits(self) -> bool:
        """Whether this step sends a state frame."""
        return self.k % self.cfg.tx_every == 0 and not (self.cfg.faults and faults.muted(self))

    @property
    def rx(self) -> Counter:
        """Frames received per sender id."""
        return Counter({int(self.ids[j]): int(self.rx_n[j]) for j in np.flatnonzero(self.rx_n)})

    def silences(self) -> dict[int, float]:
        """Per sender heard: the longest it went unheard at a step (s: sample time of the newest frame
        heard of it to the step's time)."""
        return {int(self.ids[j]): float(self.silence_us[j]) * 1e-6 for j in np.flatnonzero(self.newest >= 0)}

    def aoi_summary(self) -> dict[int, dict]:
        return self.aoi.summary(self.ids)

    def frame(self) -> bytes:
        self.sent += 1
        eta, eta_dot = self.eta, self.eta_dot
        if self.cfg.faults:  # wrong: a bias on what it says of its position; stuck: the state it had at k0
            eta, eta_dot = faults.broadcast(self, eta, eta_dot)
        return self.encoder.odometry(self.usec() * 1e-6, eta, eta_dot)

    def accounting(self) -> dict[int, dict[str, int]]:
        """Per sender heard: frames admitted, and what became of them (delivered, dropped by reason, still
        in flight); admitted == the sum of the rest, always (``balanced`` checks it)."""
        out: dict[int, dict[str, int]] = {}
        h = self.held
        held = np.bincount(h.slot[: h.n], minlength=len(self.ids)) if h.n else None
        accounts = self.rxlink.accounts() if self.rxlink is not None else []
        # (range-limited delivery: what the link forgot as never heard was never admitted)
        admitted = self.admitted - self.rxlink.unheard if self.rxlink is not None else self.admitted
        for j in np.flatnonzero(admitted).tolist():
            s = int(self.ids[j])
            row = {"admitted": int(admitted[j])}
            if self.ideal:
                row["delivered"], row["out_of_range"] = int(self._delivered_n[j]), int(self._out_of_range_n[j])
                row["in_flight"] = int(held[j]) if held is not None else 0
                for reason, n in self._dropped_n.items():
                    if n[j]:
                        row[reason] = int(n[j])
            else:
                row.update(accounts[j])
            for (src, reason), count in self._link_counts.items():
                if src == s:
                    row[reason] = row.get(reason, 0) + count
            out[s] = row
        return out

    def heartbeat(self) -> bytes:
        return self.encoder.heartbeat(active=self.started or self.k > 0)

    # -- receiving ---------------------------------------------------------------------------
    def receive(self, data: bytes, sender_key_id: str | None = None) -> list[Heard]:
        """Decode one payload (``sender_key_id``: the vehicle its key names, checked against the
        sysid) and hold the states it brings; returns them."""
        key = -1 if sender_key_id is None else (int(sender_key_id) if sender_key_id.isdigit() else NOT_A_VEHICLE_KEY)
        return self.receive_batch([data], [key], keep=True)

    def receive_batch(self, frames: list[bytes], key_ids: list[int], keep: bool = False) -> list[Heard]:
        """Decode and admit frames in arrival order.  key_ids[i] is the vehicle id frame i's key names
        (-1: no key to check against; NOT_A_VEHICLE_KEY: a key that names none).  Older or repeated
        samples of a sender are dropped, so a retransmission is harmless.  Updates ``missing`` (see
        ``expect``).  Returns the admitted states as Heard only if ``keep`` (building them costs; the
        loop does not need them)."""
        m = len(frames)
        if not m:
            return []
        if not FAST_DECODE:
            if self.verifier is not None and (ok := self._verified(frames)) is not None:
                frames, key_ids = [frames[i] for i in ok.tolist()], [key_ids[i] for i in ok.tolist()]
            heard = self._receive_others(frames, key_ids, range(len(frames)), keep)
            self.missing = int(framing.missing_k(self.newest, self._want_slots, self._want_usec))
            return heard
        return self.receive_packed(*framing.pack(frames, key_ids), keep)

    def receive_packed(self, buf, starts, lens, kids, keep: bool = False) -> list[Heard]:
        """``receive_batch`` of frames laid in one buffer: frame i is ``lens[i]`` bytes of ``buf`` from
        ``starts[i]`` (``framing.END_TO_END``: one after another), its key id ``kids[i]`` (a transport that reads many datagrams at once into slots
        hands them on so: link.udp_batch)."""
        m = len(lens)
        if not m:
            return []
        if not FAST_DECODE:
            return self.receive_batch(framing.cut(buf, framing.laid(starts, lens), lens, range(m)), kids.tolist(), keep)
        if m > len(self._taken):
            self._taken, self._pre = np.empty(2 * m, dtype=np.bool_), np.empty(2 * m, dtype=np.int64)
        k_now, taken, code = max(self.k, self.wall_us // self._h_us), self._taken, self._pre
        steps = k_now - self._refilled_k
        kept = framing.budget_k(
            kids, lens, self.slot_of, self._tokens, taken, code, steps, BUDGET_PER_STEP, BUDGET_BURST
        )
        self._refilled_k = k_now
        if kept != m:  # oversize and flood: counted, never parsed
            taken = taken[:m]
            for c in code[:m][~taken].tolist():
                self.rejected[REASONS[c]] += 1
            idx = np.flatnonzero(taken)
            starts, lens, kids = framing.laid(starts, lens)[idx], lens[idx], kids[idx]
            m = len(lens)
            if not m:
                self.missing = int(framing.missing_k(self.newest, self._want_slots, self._want_usec))
                return []
        if self.verifier is not None:  # after the flood budget (hashing is the dearer work), before parsing
            starts = framing.laid(starts, lens)
            ok = self._verified(framing.cut(buf, starts, lens, range(m)))
            if ok is not None:
                starts, lens, kids = starts[ok], lens[ok], kids[ok]
                m = len(lens)
                if not m:
                    self.missing = int(framing.missing_k(self.newest, self._want_slots, self._want_usec))
                    return []
        held = self.held
        if m > len(self._rx_out[0]):
            self._rx_out = _buffers(2 * max(m, held.n + m))
        held.room(m, 2 * max(m, held.n + m))
        out, counts, ideal = self._rx_out, self._counts, self.ideal
        held.n, self.missing = framing.receive_k(
            buf,
            starts,
            lens,
            kids,
            CRC_EXTRA,
            self.vid,
            self.slot_of,
            self.newest,
            self.rx_n,
            *out,
            counts,
            ideal,
            held.usec,
            held.slot,
            held.fields,
            held.n,
            self._want_slots,
            self._want_usec,
            self.now_us(),
            self._future_us,
            self._rejoin_us,
            self._accepted_at,
            self.rejoins,
            self.admitted,
        )
        n_ok = counts[framing.OK]
        if n_ok == m and not keep:  # the common case: every frame an admitted state, held for the step
            if isinstance(self.rxlink, RxLink):  # (an ideal link: held by the receive kernel already)
                self.rxlink.hold(out[1][:m], out[3][:m], out[4][:m], out[5][:m], lens)
                return []
            if ideal:
                return []
        code, slot, sysid, seq, tus, fields = (a[:m] for a in out)
        c = counts.tolist()
        for i, n in enumerate(c):
            if n and i in REASONS:
                self.rejected[REASONS[i]] += n
        heard = []
        if n_ok:
            ok = code == framing.OK
            heard = self._hold(slot[ok], sysid[ok], seq[ok], tus[ok], fields[ok], lens[ok], keep, held=ideal)
        if c[framing.HEARTBEAT]:
            for v in sysid[code == framing.HEARTBEAT].tolist():
                self.heartbeats[v] += 1
        if c[framing.OTHER]:  # signed frames, other messages, garbage: pymavlink's robust parser
            which = np.flatnonzero(code == framing.OTHER).tolist()
            heard.extend(
                self._receive_others(
                    framing.cut(buf, framing.laid(starts, lens), lens, which),
                    kids[which].tolist(),
                    range(len(which)),
                    keep,
                )
            )
            self.missing = int(framing.missing_k(self.newest, self._want_slots, self._want_usec))
        return heard

    def _verified(self, frames: list[bytes]) -> np.ndarray | None:
        """Which frames the verifier accepts (vehicle.signing): None if all, else their indices; the rest
        counted by reason."""
        verdicts = self.verifier.check_batch(frames) if self.verifier is not None else []
        if not any(verdicts):
            return None
        for why in verdicts:
            if why is not None:
                self.rejected[why] += 1
        return np.array([i for i, why in enumerate(verdicts) if why is None], dtype=np.int64)

    def _hold(self, slot, sysid, seq, tus, fields, lens, keep, held: bool = False) -> list[Heard]:
        """Hold admitted frames for the link model (``held``: the receive kernel already has)."""
        heard = []
        if keep or self.reference:
            heard = [
                Heard(s, q, t, tuple(f), nb)
                for s, q, t, f, nb in zip(sysid.tolist(), seq.tolist(), tus.tolist(), fields.tolist(), lens.tolist())
            ]
        if isinstance(self.rxlink, RxLink):
            self.rxlink.hold(slot, seq, tus, fields, lens)
        elif isinstance(self.rxlink, ReferenceLink):
            self.rxlink.hold(heard)
        elif not held:
            self.held.append(tus, slot, fields)
        return heard

    def _receive_others(self, frames, key_ids, which, keep: bool) -> list[Heard]:
        heard = []
        for i in which:
            data, kid = frames[i], int(key_ids[i])
            for item in self.decoder.decode_other(data):
                if isinstance(item, Heard):
                    code = np.array([framing.OK])
                    sysid = np.array([item.sysid])
                    tus = np.array([item.time_usec])
                    slot = framing.ingest_k(
                        code,
                        sysid,
                        tus,
                        np.array([kid]),
                        self.vid,
                        self.slot_of,
                        self.newest,
                        self.rx_n,
                        self.now_us(),
                        self._future_us,
                        self._rejoin_us,
                        self._accepted_at,
                        self.rejoins,
                        self.admitted,
                    )
                    if code[0] == framing.OK:
                        heard.extend(
                            self._hold(
                                slot,
                                sysid,
                                np.array([item.seq]),
                                tus,
                                np.array([item.fields], dtype=float),
                                np.array([item.nbytes]),
                                keep,
                            )
                        )
                    elif int(code[0]) in REASONS:
                        self.rejected[REASONS[int(code[0])]] += 1
                elif isinstance(item, Heartbeat):
                    self.heartbeats[item.sysid] += 1
                elif isinstance(item, Rejected):
                    self.rejected[item.reason] += 1
        return heard

    def expects_from(self, k: int | None = None) -> bool:
        """Whether step k is one at which every vehicle sends (lockstep waits only then)."""
        return (self.k if k is None else k) % self.cfg.tx_every == 0

    def expect(self, senders, k: int | None = None) -> int:
        """From now on ``missing`` counts the senders in ``senders`` (but this vehicle) that have not yet
        sent their frame of step k (a lockstep step waits for them); returns that count now."""
        key, slots = self._roster_slots
        if key is not senders:  # the loop replaces its roster list when the roster changes
            slots = np.array(
                [self.slot_of[s] if 0 <= s < 256 else -1 for s in senders if s != self.vid], dtype=np.int64
            )  # -1: a sender outside the swarm, that never sends
            self._roster_slots = senders, slots
        self._want_slots, self._want_usec = slots, self.usec(k)
        self.missing = int(framing.missing_k(self.newest, slots, self._want_usec))
        return self.missing

    def forget(self, sender: int) -> None:
        """Drop everything heard from a sender (it left the swarm)."""
        j = self.slot_of[sender] if 0 <= sender < 256 else -1
        dropped = 0
        if j >= 0 and self.rxlink is not None:
            dropped += int(self.rxlink.drop_held(slot=int(j))[j])
        if j >= 0:
            self.cur_usec[j] = -1
            dropped += self.drop_held_frames(self.held_frames()[1] == j)
        if dropped:  # admitted, then dropped with their sender: accounted for as "forgotten"
            self._link_counts[(sender, "forgotten")] += dropped

    # -- what faults and parameters change -------------------------------------------------------
    def _derive(self, cfg: NodeConfig) -> None:
        g, lim = cfg.gains, cfg.limits
        self.params = kernels.StepParams(
            g.a,
            g.b,
            g.chi_x,
            g.chi_v,
            cfg.h_s,
            lim.max_speed_mps,
            lim.max_rate_rad_s,
            lim.max_accel_mps2,
            lim.max_pitch_rad,
        )  # the step's, without faults
        self._range_from_m = cfg.link.ranges_to(cfg.vid, self.ids)  # per slot: that sender's range to us (m)

    def reconfigure(self, cfg: NodeConfig) -> None:
        """A new configuration (a parameter set: vehicle.params), in force from the next step."""
        self.cfg = cfg
        self._derive(cfg)
        self.set_link(cfg.link, tuple(self.fault_state.live_links))

    def held_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """Ideal link: (sample usec, slot) of the frames held, not yet due (views)."""
        h = self.held
        return h.usec[: h.n], h.slot[: h.n]

    def drop_held_frames(self, hit: np.ndarray, reason: str | None = None) -> int:
        """Ideal link: the held frames where ``hit`` (over held_frames()) dropped, counted as ``reason``
        in the books if given; how many."""
        h = self.held
        if not h.n or not hit.any():
            return 0
        if reason is not None:
            counts = self._dropped_n.setdefault(reason, np.zeros(len(self.ids), dtype=np.int64))
            np.add.at(counts, h.slot[: h.n][hit], 1)
        return h.drop(hit)

    def warm_up(self) -> None:
        """Take every path of a step once on a scratch copy (frames from a neighbour, a repeat, a
        HEARTBEAT, garbage; the link; the control step; the book-keeping): a first call into a
        compiled kernel loads it from numba's cache and a first pymavlink call builds its tables, tens
        of milliseconds that a real-time vehicle must not pay at its first deadlines."""
        scratch = Node(self.cfg, self.eta, self.eta_dot)
        others = [v for v in self.ids.tolist() if v != self.vid]
        if others:
            enc = Encoder(others[0])
            f = enc.odometry(0.0, self.eta, self.eta_dot)
            scratch.receive_batch([f, f, enc.heartbeat(), b"\xfd\x00"], [others[0]] * 4)
        scratch.receive(scratch.frame(), str(self.vid))
        scratch.encoder.ground_station(0.0, self.eta, self.eta_dot)
        scratch.step()
        scratch.step()
        scratch.samples.take()
        scratch.aoi.recent_ages(10)
        scratch.aoi_summary()

    # -- the link and the step -----------------------------------------------------------------
    def take_decisions(self) -> np.ndarray | None:
        """The link decisions made since the last call, as link.model.DECISION_DTYPE rows (None: none)."""
        return self.rxlink.take_log() if self.rxlink is not None else None

    def set_link(self, spec: LinkSpec, live: tuple = ()) -> None:
        """A new link (a parameter set), with the link faults begun live on top."""
        if self.rxlink is not None:
            self.rxlink.set_spec(spec, tuple(live))

    def step(self, lag_s: float = 0.0) -> tuple[float, np.ndarray, np.ndarray]:
        """One control step; returns the sample (t_k, eta_k, eta_dot_k) taken before integrating (also
        kept in ``samples``).  lag_s: how late the step runs in real time (for state ages)."""
        if self.schedule and self.schedule[0][0] <= self.k:
            faults.apply_schedule(self)
        t_k, eta_k, eta_dot_k = self.t, self.eta, self.eta_dot
        now_us = self.usec()
        if self.cfg.faults and faults.muted(self):  # radio off: nothing heard is used
            faults.drop_heard(self, now_us)
        rx = self.rxlink
        if rx is not None:  # (an ideal link is decided inside kernels.control_k)
            # the frames sent by now to the link model (the receiver's position now), then those due
            rx.decide(now_us, eta_k)
            self.just_delivered = rx.deliver(now_us, eta_k, self.cur_usec, self.cur_fields)
        elif self.fault_state.drops and self.held.n:
            faults.drop_held(self)
        a = self.aoi
        params = faults.step_params(self) if self.cfg.faults else self.params
        h = self.held
        self.eta, self.eta_dot, self.neighbours_last, h.n = kernels.control_k(
            eta_k,
            eta_dot_k,
            t_k,
            self._offset_own_m,
            self.cur_usec,
            self.cur_fields,
            self._offsets_m,
            now_us,
            self._stale_us,
            params,
            a.tally,
            a.ring,
            a.lag,
            a.next_row(),
            lag_s,
            self.samples.next_row(),
            h.usec,
            h.slot,
            h.fields,
            h.n,
            self._range_from_m,
            self._delivered_n,
            self._out_of_range_n,
            self.newest,  # (how long since each sender was last heard: a silent one shows in silence_us)
            self.silence_us,
        )
        self.k += 1
        return t_k, eta_k, eta_dot_k

    def record_final(self) -> None:
        """Keep the state after the last step as a sample too."""
        row = self.samples.next_row()
        row[0] = self.t
        row[1:7] = self.eta
        row[7:13] = self.eta_dot

"""``swarm-emu channel SCENARIO --model MODEL``: swarm-emu's own link model as a comms stack out of process.

The worked example of the ``link.external`` contract, and the closed-loop check of the measurement:

    in       every vehicle hands its frames to ``link.external.send_to`` (or send_to_base_port + id),
             where this process listens; the truth feed (``link.external.truth_to``), if the scenario
             has one, gives each receiver's true position (else the positions the frames carry)
    decide   for each state frame and every other vehicle, MODEL's link (``link.model.LinkReceiver``,
             its range, delay, jitter, loss, modem, overrides, faults and seed) decides its fate from
             the sender's position in the frame and the receiver's
    out      a delivered frame is sent to the receiver's port of the MAVLink plan (mavlink.base_port +
             id) when its modelled delay after its arrival here has passed; HEARTBEATs and other
             messages pass at once; frames due together for one vehicle share a datagram (or a Zenoh
             sample: ``--pack-bytes``)

It runs until SIGINT or SIGTERM, ``--duration-s``, or ``IDLE_STOP_S`` without traffic after some came,
and prints what it did as JSON.
"""

from __future__ import annotations

import heapq
import json
import select
import signal
import socket
import threading
import time
from collections import Counter
from typing import Any, Callable

from link.udp_transport import SO_TIMESTAMPNS, PortPlan, kernel_time_ns
from swarm_emu.errors import InputError, RunError

__all__ = ["run_channel", "run_channel_zenoh", "IDLE_STOP_S", "PACK_BYTES"]

IDLE_STOP_S = 5.0  # no frame for this long, after frames came: the run is over
PACK_BYTES = 1400  # frames due together for one vehicle share a datagram up to this size (one Ethernet MTU, no
#                    IP fragments): at 40 x 50 Hz one datagram a frame was 78,000 sends a second, more than
#                    the channel and the vehicles' receiving could carry on two cores with the swarm running


def _bind(addr: tuple[str, int], what: str) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
    s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)  # (kernel receive times: link.udp_transport.kernel_time_ns)
    try:
        s.bind(addr)
    except OSError as e:
        s.close()
        raise RunError(f"{what} {addr[0]}:{addr[1]}: {e.strerror}") from None
    s.setblocking(False)
    return s


class _Channel:
    """What both forms share: every frame's fate at every other vehicle by the model's link (all of them in
    one compiled call, ``vehicle.linkbatch``: LinkReceiver's decisions to the bit), the deliveries waiting
    for their time (one entry per frame, its receivers in time order), the counts, and (``log``) what was
    really done."""

    def __init__(
        self,
        ids: list[int],
        spec,
        log: bool,
        truth_fed: bool,
        duration_s: float | None = None,
        wall=time.time,
        mono=time.monotonic,
    ):
        """``wall``, ``mono``: the clocks deliveries are timed by (the wall clock: frames' arrival times are
        kernel stamps of it) and idleness is; injected in tests."""
        import numpy as np

        from link.model import REASONS
        from vehicle.codec import Decoder
        from vehicle.linkbatch import LinkTable, warm_up

        warm_up()  # (compiled before the first frame comes, not while it waits)
        self.wall, self.mono = wall, mono
        self.ids, self.log, self.truth_fed = ids, log, truth_fed
        self.table = LinkTable(spec, ids)
        self.reasons = REASONS
        self._delivered = REASONS.index("delivered")
        self.fates = np.zeros(len(REASONS), dtype=np.int64)
        n = len(ids)
        self.where = np.zeros((n, 3))  # each vehicle's true position, or as it says (rows of `known`)
        self.known = np.zeros(n, dtype=bool)
        self.others = [np.array([j for j in range(n) if j != i], dtype=np.int64) for i in range(n)]
        self.dec = Decoder()
        self.heap: list[tuple[float, int, list]] = []  # (next due, n, [ats, dsts, logged, k, data, src, tus, t_in])
        self.done: list[tuple[int, int, int, float, float]] = []
        self.counts: Counter = Counter()
        self._n = 0
        self._t_end = None if duration_s is None else mono() + duration_s
        self._last: float | None = None  # when anything last came (monotonic)

    def over(self) -> bool:
        """``duration_s`` is up, or nothing has come for IDLE_STOP_S since something did."""
        mono = self.mono()
        return (self._t_end is not None and mono > self._t_end) or (
            self._last is not None and mono - self._last > IDLE_STOP_S
        )

    def _push(
        self, ats: list[float], dsts: list[int], logged: list[bool], data: bytes, src: int, tus: int, t_in: float
    ) -> None:
        if ats:
            self._n += 1
            heapq.heappush(self.heap, (ats[0], self._n, [ats, dsts, logged, 0, data, src, tus, t_in]))

    def truth(self, data: bytes) -> None:
        from vehicle.codec import Heard

        self._last = self.mono()
        for h in self.dec.decode(data):
            if not isinstance(h, Heard):
                continue
            i = self.table.index.get(h.sysid)
            if i is not None:
                self.where[i] = h.position
                self.known[i] = True

    def frame(self, data: bytes, t_in: float) -> None:
        """A frame handed to the stack at ``t_in`` (wall clock): its fate at every other vehicle."""
        import numpy as np

        from vehicle.codec import Heard

        self._last = self.mono()
        self.counts["frames_in"] += 1
        heard = [h for h in self.dec.decode(data) if isinstance(h, Heard)]
        if not heard:  # a HEARTBEAT or another message: to everyone, at once
            src = data[5] if len(data) > 5 else -1
            dsts = [d for d in self.ids if d != src]
            self._push([t_in] * len(dsts), dsts, [False] * len(dsts), data, src, -1, t_in)
            return
        h = heard[0]
        s = self.table.index.get(h.sysid)
        if s is None:  # a state frame of a system that is not one of the swarm's vehicles: no link carries it
            self.counts["not_a_vehicle"] += 1
            return
        p_src = np.asarray(h.position, dtype=float)
        if not self.truth_fed:
            self.where[s], self.known[s] = p_src, True
        dis = self.others[s]
        p_dst = np.where(self.known[dis, None], self.where[dis], p_src)  # (unknown: where the sender is)
        reason, delay, copy = self.table.decide(h.sysid, h.time_usec * 1e-6, len(data), p_src, p_dst, dis)
        self.fates += np.bincount(reason, minlength=self.fates.size)
        ok = reason == self._delivered
        at = t_in + delay[ok]
        dst = dis[ok]
        logged = np.ones(at.size, dtype=bool)
        dup = ~np.isnan(copy[ok])
        if dup.any():
            self.counts["duplicate"] += int(dup.sum())
            at = np.concatenate([at, at[dup] + copy[ok][dup]])
            dst = np.concatenate([dst, dst[dup]])
            logged = np.concatenate([logged, np.zeros(int(dup.sum()), dtype=bool)])
        order = np.argsort(at, kind="stable")
        ids = self.table.ids
        self._push(
            at[order].tolist(),
            [ids[j] for j in dst[order].tolist()],
            logged[order].tolist(),
            data,
            h.sysid,
            h.time_usec,
            t_in,
        )

    def deliver_due(self, send, pack_bytes: int = 0) -> None:
        """Send what is due by now with ``send(dst, data)`` (False: the send failed).  ``pack_bytes``: the
        frames due together for one vehicle go in datagrams of up to that many bytes, back to back (0: one
        frame a datagram), as a modem driver hands on what it read at once; nothing waits for company."""
        heap = self.heap
        now = self.wall()
        due: dict[int, list[tuple[bytes, bool, int, int, float]]] = {}
        while heap and heap[0][0] <= now:
            _, n, item = heapq.heappop(heap)
            ats, dsts, logged, k, data, src, tus, t_in = item
            m = len(ats)
            while k < m and ats[k] <= now:
                d = dsts[k]
                q = due.get(d)
                if q is None:
                    q = due[d] = []
                q.append((data, logged[k], src, tus, t_in))
                k += 1
            if k < m:
                item[3] = k
                heapq.heappush(heap, (ats[k], n, item))
            now = self.wall()
        if due:
            self._send(due, send, pack_bytes)

    def _send(self, due: dict, send, pack_bytes: int) -> None:
        done, log = self.done, self.log
        sent = errors = datagrams = 0
        for dst, frames in due.items():
            i, m = 0, len(frames)
            while i < m:
                j, size = i + 1, len(frames[i][0])
                while j < m and size + len(frames[j][0]) <= pack_bytes:
                    size += len(frames[j][0])
                    j += 1
                payload = frames[i][0] if j == i + 1 else b"".join(f[0] for f in frames[i:j])
                if send(dst, payload):
                    datagrams += 1
                    sent += j - i
                    if log:
                        t_out = self.wall()
                        done.extend((src, dst, tus, t_in, t_out) for _, lg, src, tus, t_in in frames[i:j] if lg)
                else:
                    errors += j - i
                i = j
        self.counts["sent"] += sent
        if datagrams:
            self.counts["datagrams"] += datagrams
        if errors:
            self.counts["send_errors"] += errors

    def wait_s(self) -> float:
        return 0.2 if not self.heap else max(0.0, min(0.2, self.heap[0][0] - self.wall()))

    def all_counts(self) -> dict[str, int]:
        """What it did: frames in, each fate (link.model.REASONS), duplicates, sends."""
        out = {r: int(c) for r, c in zip(self.reasons, self.fates.tolist()) if c}
        return {**out, **self.counts}

    def save(self, log: str | None) -> None:
        if log is not None:
            import numpy as np

            np.save(
                log,
                np.array(
                    self.done, dtype=[("src", "i2"), ("dst", "i2"), ("tus", "i8"), ("t_in", "f8"), ("t_out", "f8")]
                ),
            )


def _stop_on_signals() -> threading.Event:
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    return stop


def run_channel(
    sc, model, *, duration_s: float | None = None, log: str | None = None, pack_bytes: int = PACK_BYTES
) -> dict[str, Any]:
    """Carry ``sc``'s frames through ``model``'s link until stopped; returns the counts.  ``pack_bytes``: the
    frames due together for one vehicle share datagrams of up to that many bytes (0: one frame each).  ``log``: write
    every state frame it delivered, (src, dst, time_usec, t_in, t_out) in wall-clock s (t_in: when the
    kernel took it in), to that .npy file (what it really did: the truth a measurement of it is checked
    against)."""

    ext = sc.link.external
    if ext is None:
        raise InputError(f"{sc.source}: link.external is not set: there is no stack to be")
    if ext.zenoh:
        raise InputError(f"{sc.source}: link.external.zenoh: this is the UDP form's loop (run_channel_zenoh)")
    if sc.mavlink.base_port is None:
        raise InputError(
            f"{sc.source}: mavlink.base_port: null: the channel delivers to the vehicles' ports, so "
            "the scenario must fix them (e.g. mavlink: {base_port: 14700})"
        )
    if model.count != sc.count:
        raise InputError(f"{model.source}: vehicles.count {model.count}, but {sc.source} has {sc.count}")
    plan = PortPlan(sc.mavlink.host, sc.mavlink.base_port)
    ins: dict[tuple[str, int], socket.socket] = {}
    for v in sc.ids:
        a = ext.addr_of(v)
        if a not in ins:
            ins[a] = _bind(a, "link.external send_to")
    out_sock = next(iter(ins.values()))
    truth = _bind(ext.truth_addr, "link.external.truth_to") if ext.truth_addr else None
    ch = _Channel(sc.ids, model.link_spec, log is not None, truth is not None, duration_s)

    addrs = {v: plan.addr_of(v) for v in sc.ids}
    sendto = out_sock.sendto

    def send(dst: int, data: bytes) -> bool:
        try:
            sendto(data, addrs[dst])
            return True
        except OSError:
            return False

    stop = _stop_on_signals()
    socks = list(ins.values()) + ([truth] if truth else [])
    try:
        while not stop.is_set() and not ch.over():
            ch.deliver_due(send, pack_bytes)
            ready, _, _ = select.select(socks, [], [], ch.wait_s())
            for s in ready:
                while True:
                    try:
                        data, anc, _, _ = s.recvmsg(65535, 64)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        continue
                    if s is truth:
                        ch.truth(data)
                    else:
                        ch.frame(data, kernel_time_ns(anc) * 1e-9)  # when it reached this host, not when we woke
    finally:
        for s in socks:
            s.close()
        ch.save(log)
    return {"counts": ch.all_counts(), "listen": [f"{h}:{p}" for h, p in ins], "model": model.source}


def run_channel_zenoh(
    sc,
    model,
    run_dir,
    *,
    duration_s: float | None = None,
    log: str | None = None,
    wait_s: float = 60.0,
    pack_bytes: int = PACK_BYTES,
) -> dict[str, Any]:
    """The Zenoh form (link.external.zenoh): frames taken from swarm/<run>/*/tx, the truth from
    swarm/<run>/*/truth, deliveries put on swarm/<run>/<dst>/rx, in a session with the run's external
    credentials (``run_dir``/private/zenoh-external.json5), once the run has written them."""
    import queue
    from pathlib import Path

    import zenoh

    run_dir = Path(run_dir)
    creds = run_dir / "private" / "zenoh-external.json5"
    deadline = time.monotonic() + wait_s
    while not creds.exists():
        if time.monotonic() > deadline:
            raise RunError(f"{run_dir}: no run there wrote its external credentials within {wait_s:g} s")
        time.sleep(0.05)
    time.sleep(0.2)  # (the file written whole)
    run = sc.name
    inbox: queue.Queue = queue.Queue()
    session = zenoh.open(zenoh.Config.from_file(str(creds)))

    def _put(leaf: str) -> Callable[[Any], None]:
        return lambda smp: inbox.put((time.time(), leaf, smp.payload.to_bytes()))

    subs = [session.declare_subscriber(f"swarm/{run}/*/{leaf}", _put(leaf)) for leaf in ("tx", "truth")]
    ch = _Channel(sc.ids, model.link_spec, log is not None, True, duration_s)

    def send(dst: int, data: bytes) -> bool:
        session.put(f"swarm/{run}/{dst}/rx", data)
        return True

    stop = _stop_on_signals()
    try:
        while not stop.is_set() and not ch.over():
            ch.deliver_due(send, pack_bytes)
            try:
                t_in, leaf, data = inbox.get(timeout=ch.wait_s())
            except queue.Empty:
                continue
            ch.truth(data) if leaf == "truth" else ch.frame(data, t_in)
    finally:
        for sub in subs:
            sub.undeclare()
        session.close()
        ch.save(log)
    return {"counts": ch.all_counts(), "zenoh": f"swarm/{run}/*/tx -> swarm/{run}/<id>/rx", "model": model.source}


def main_channel(
    scenario: str,
    model: str,
    duration_s: float | None,
    log: str | None = None,
    run: str | None = None,
    pack_bytes: int | None = None,
) -> int:
    from swarm_emu.scenario import load_scenario

    pack_bytes = PACK_BYTES if pack_bytes is None else pack_bytes
    if pack_bytes < 0:
        raise InputError(f"--pack-bytes {pack_bytes}: give 0 (one frame a datagram) or a size in bytes")
    sc, mdl = load_scenario(scenario), load_scenario(model)
    if sc.link.external is not None and sc.link.external.zenoh:
        if run is None:
            raise InputError(
                f"{sc.source}: link.external.zenoh: the channel joins the run's router with its external "
                "credentials: give --run RUN (the run's --out folder)"
            )
        print(
            json.dumps(run_channel_zenoh(sc, mdl, run, duration_s=duration_s, log=log, pack_bytes=pack_bytes)),
            flush=True,
        )
        return 0
    print(json.dumps(run_channel(sc, mdl, duration_s=duration_s, log=log, pack_bytes=pack_bytes)), flush=True)
    return 0

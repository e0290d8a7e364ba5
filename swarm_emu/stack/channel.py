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
             messages pass at once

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
from typing import Any

from link.udp_transport import SO_TIMESTAMPNS, PortPlan, kernel_time_ns
from swarm_emu.errors import InputError, RunError

__all__ = ["run_channel", "IDLE_STOP_S"]

IDLE_STOP_S = 5.0  # no frame for this long, after frames came: the run is over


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
    """What both forms share: every frame's fate at every other vehicle by the model's link, the deliveries
    waiting for their time, the counts, and (``log``) what was really done."""

    def __init__(self, ids: list[int], spec, log: bool, truth_fed: bool, duration_s: float | None = None):
        from link.model import LinkReceiver
        from vehicle.codec import Decoder

        self.ids, self.log, self.truth_fed = ids, log, truth_fed
        self.receivers = {v: LinkReceiver(spec, v) for v in ids}
        self.where: dict[int, tuple[float, float, float]] = {}  # vehicle -> its true position, or as it says
        self.dec = Decoder()
        self.heap: list[tuple[float, int, int, bytes, int, int, float]] = []  # at, n, dst, data, src, usec, t_in
        self.done: list[tuple[int, int, int, float, float]] = []
        self.counts: Counter = Counter()
        self._n = 0
        self._t_end = None if duration_s is None else time.monotonic() + duration_s
        self._last: float | None = None  # when anything last came (monotonic)

    def over(self) -> bool:
        """``duration_s`` is up, or nothing has come for IDLE_STOP_S since something did."""
        mono = time.monotonic()
        return ((self._t_end is not None and mono > self._t_end)
                or (self._last is not None and mono - self._last > IDLE_STOP_S))

    def _push(self, at: float, dst: int, data: bytes, src: int, tus: int, t_in: float) -> None:
        self._n += 1
        heapq.heappush(self.heap, (at, self._n, dst, data, src, tus, t_in))

    def truth(self, data: bytes) -> None:
        from vehicle.codec import Heard

        self._last = time.monotonic()
        for h in self.dec.decode(data):
            if isinstance(h, Heard):
                self.where[h.sysid] = h.position

    def frame(self, data: bytes, t_in: float) -> None:
        """A frame handed to the stack at ``t_in`` (wall clock): its fate at every other vehicle."""
        from vehicle.codec import Heard

        self._last = time.monotonic()
        self.counts["frames_in"] += 1
        heard = [h for h in self.dec.decode(data) if isinstance(h, Heard)]
        if not heard:  # a HEARTBEAT or another message: to everyone, at once
            src = data[5] if len(data) > 5 else -1
            for dst in self.ids:
                if dst != src:
                    self._push(t_in, dst, data, src, -1, t_in)
            return
        h = heard[0]
        if not self.truth_fed:
            self.where[h.sysid] = h.position
        for dst in self.ids:
            if dst == h.sysid:
                continue
            r = self.receivers[dst]
            d = r.decide(h.sysid, h.seq, h.time_usec * 1e-6, len(data), h.position, self.where.get(dst, h.position))
            self.counts[d.reason] += 1
            if d.delivered:
                self._push(t_in + d.delay_s, dst, data, h.sysid, h.time_usec, t_in)
                if r.copy_s is not None:
                    self.counts["duplicate"] += 1
                    self._push(t_in + d.delay_s + r.copy_s, dst, data, h.sysid, -1, t_in)

    def deliver_due(self, send) -> None:
        """Send what is due by now with ``send(dst, data)`` (False: the send failed)."""
        heap = self.heap
        while heap and heap[0][0] <= time.time():
            _, _, dst, data, src, tus, t_in = heapq.heappop(heap)
            t_out = time.time()
            if send(dst, data):
                self.counts["sent"] += 1
                if self.log and tus >= 0:
                    self.done.append((src, dst, tus, t_in, t_out))
            else:
                self.counts["send_errors"] += 1

    def wait_s(self) -> float:
        return 0.2 if not self.heap else max(0.0, min(0.2, self.heap[0][0] - time.time()))

    def save(self, log: str | None) -> None:
        if log is not None:
            import numpy as np

            np.save(log, np.array(self.done, dtype=[("src", "i2"), ("dst", "i2"), ("tus", "i8"), ("t_in", "f8"),
                                                    ("t_out", "f8")]))


def _stop_on_signals() -> threading.Event:
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    return stop


def run_channel(sc, model, *, duration_s: float | None = None, log: str | None = None) -> dict[str, Any]:
    """Carry ``sc``'s frames through ``model``'s link until stopped; returns the counts.  ``log``: write
    every state frame it delivered, (src, dst, time_usec, t_in, t_out) in wall-clock s (t_in: when the
    kernel took it in), to that .npy file (what it really did: the truth a measurement of it is checked
    against)."""

    ext = sc.link.external
    if ext is None:
        raise InputError(f"{sc.source}: link.external is not set: there is no stack to be")
    if ext.zenoh:
        raise InputError(f"{sc.source}: link.external.zenoh: this is the UDP form's loop (run_channel_zenoh)")
    if sc.mavlink.base_port is None:
        raise InputError(f"{sc.source}: mavlink.base_port: null: the channel delivers to the vehicles' ports, so "
                         "the scenario must fix them (e.g. mavlink: {base_port: 14700})")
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

    def send(dst: int, data: bytes) -> bool:
        try:
            out_sock.sendto(data, plan.addr_of(dst))
            return True
        except OSError:
            return False

    stop = _stop_on_signals()
    socks = list(ins.values()) + ([truth] if truth else [])
    try:
        while not stop.is_set() and not ch.over():
            ch.deliver_due(send)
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
    return {"counts": dict(ch.counts), "listen": [f"{h}:{p}" for h, p in ins], "model": model.source}


def run_channel_zenoh(sc, model, run_dir, *, duration_s: float | None = None, log: str | None = None,
                      wait_s: float = 60.0) -> dict[str, Any]:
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
    subs = [session.declare_subscriber(f"swarm/{run}/*/{leaf}", lambda smp, leaf=leaf: inbox.put(
                (time.time(), leaf, smp.payload.to_bytes()))) for leaf in ("tx", "truth")]
    ch = _Channel(sc.ids, model.link_spec, log is not None, True, duration_s)

    def send(dst: int, data: bytes) -> bool:
        session.put(f"swarm/{run}/{dst}/rx", data)
        return True

    stop = _stop_on_signals()
    try:
        while not stop.is_set() and not ch.over():
            ch.deliver_due(send)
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
    return {"counts": dict(ch.counts), "zenoh": f"swarm/{run}/*/tx -> swarm/{run}/<id>/rx", "model": model.source}


def main_channel(scenario: str, model: str, duration_s: float | None, log: str | None = None,
                 run: str | None = None) -> int:
    from swarm_emu.scenario import load_scenario

    sc, mdl = load_scenario(scenario), load_scenario(model)
    if sc.link.external is not None and sc.link.external.zenoh:
        if run is None:
            raise InputError(f"{sc.source}: link.external.zenoh: the channel joins the run's router with its external "
                             "credentials: give --run RUN (the run's --out folder)")
        print(json.dumps(run_channel_zenoh(sc, mdl, run, duration_s=duration_s, log=log)), flush=True)
        return 0
    print(json.dumps(run_channel(sc, mdl, duration_s=duration_s, log=log)), flush=True)
    return 0

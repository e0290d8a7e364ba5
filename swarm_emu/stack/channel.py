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
import struct
import threading
import time
from collections import Counter
from typing import Any

from swarm_emu.errors import InputError, RunError

__all__ = ["run_channel", "IDLE_STOP_S"]

IDLE_STOP_S = 5.0  # no frame for this long, after frames came: the run is over
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)


def _kernel_time(anc) -> float:
    for level, kind, raw in anc:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(raw) >= 16:
            sec, nsec = struct.unpack_from("qq", raw)
            return sec + nsec * 1e-9
    return time.time()


def _bind(addr: tuple[str, int], what: str) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
    s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    try:
        s.bind(addr)
    except OSError as e:
        s.close()
        raise RunError(f"{what} {addr[0]}:{addr[1]}: {e.strerror}") from None
    s.setblocking(False)
    return s


def run_channel(sc, model, *, duration_s: float | None = None, ready: threading.Event | None = None,
                stop: threading.Event | None = None, log: str | None = None) -> dict[str, Any]:
    """Carry ``sc``'s frames through ``model``'s link until stopped; returns the counts.  ``log``: write
    every state frame it delivered, (src, dst, time_usec, t_in, t_out) in wall-clock s, to that .npy file
    (what it really did: the truth a measurement of it is checked against)."""
    from link.model import LinkReceiver
    from link.udp_transport import PortPlan
    from vehicle.codec import Decoder, Heard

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
    ids = sc.ids
    plan = PortPlan(sc.mavlink.host, sc.mavlink.base_port)
    ins = {}
    for v in ids:
        a = ext.addr_of(v)
        if a not in ins:
            ins[a] = _bind(a, "link.external send_to")
    out_sock = next(iter(ins.values()))
    truth = _bind(ext.truth_addr, "link.external.truth_to") if ext.truth_addr else None
    spec = model.link_spec
    receivers = {v: LinkReceiver(spec, v) for v in ids}
    where: dict[int, tuple[float, float, float]] = {}  # vehicle -> its true position (truth feed), or as it says
    dec = Decoder()
    heap: list[tuple[float, int, int, bytes, int, int, float]] = []  # (at, n, dst, data, src, time_usec, t_in)
    done: list[tuple[int, int, int, float, float]] = []
    counts: Counter = Counter()
    n = 0
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    socks = list(ins.values()) + ([truth] if truth else [])
    t_end = None if duration_s is None else time.monotonic() + duration_s
    last_frame = None
    if ready is not None:
        ready.set()
    try:
        while not stop.is_set():
            now = time.time()
            while heap and heap[0][0] <= now:
                _, _, dst, data, src, tus, t_in = heapq.heappop(heap)
                try:
                    t_out = time.time()
                    out_sock.sendto(data, plan.addr_of(dst))
                    counts["sent"] += 1
                    if log is not None and tus >= 0:
                        done.append((src, dst, tus, t_in, t_out))
                except OSError:
                    counts["send_errors"] += 1
            mono = time.monotonic()
            if (t_end is not None and mono > t_end) or (last_frame is not None and mono - last_frame > IDLE_STOP_S):
                break
            wait = 0.2 if not heap else max(0.0, min(0.2, heap[0][0] - time.time()))
            ready_socks, _, _ = select.select(socks, [], [], wait)
            for s in ready_socks:
                while True:
                    try:
                        data, anc, _, _ = s.recvmsg(65535, 64)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        continue
                    t_in = _kernel_time(anc)  # when it reached this host's stack, not when we woke
                    last_frame = time.monotonic()
                    if s is truth:
                        for h in dec.decode(data):
                            if isinstance(h, Heard):
                                where[h.sysid] = h.position
                        continue
                    counts["frames_in"] += 1
                    heard = [h for h in dec.decode(data) if isinstance(h, Heard)]
                    src = data[5] if len(data) > 5 else -1
                    if not heard:  # a HEARTBEAT or another message: to everyone, at once
                        for dst in ids:
                            if dst != src:
                                n += 1
                                heapq.heappush(heap, (t_in, n, dst, data, src, -1, t_in))
                        continue
                    h = heard[0]
                    src = h.sysid
                    if truth is None:
                        where[src] = h.position
                    for dst in ids:
                        if dst == src:
                            continue
                        r = receivers[dst]
                        d = r.decide(src, h.seq, h.time_usec * 1e-6, len(data), h.position, where.get(dst, h.position))
                        counts[d.reason] += 1
                        if d.delivered:
                            n += 1
                            heapq.heappush(heap, (t_in + d.delay_s, n, dst, data, src, h.time_usec, t_in))
                            if r.copy_s is not None:
                                n += 1
                                counts["duplicate"] += 1
                                heapq.heappush(heap, (t_in + d.delay_s + r.copy_s, n, dst, data, src, -1, t_in))
    finally:
        for s in socks:
            s.close()
        if log is not None:
            import numpy as np

            np.save(log, np.array(done, dtype=[("src", "i2"), ("dst", "i2"), ("tus", "i8"), ("t_in", "f8"),
                                               ("t_out", "f8")]))
    return {"counts": dict(counts), "listen": [f"{h}:{p}" for h, p in ins], "model": model.source}


def run_channel_zenoh(sc, model, run_dir, *, duration_s: float | None = None, log: str | None = None,
                      wait_s: float = 60.0) -> dict[str, Any]:
    """The Zenoh form (link.external.zenoh): frames taken from swarm/<run>/*/tx, the truth from
    swarm/<run>/*/truth, deliveries put on swarm/<run>/<dst>/rx, in a session with the run's external
    credentials (``run_dir``/private/zenoh-external.json5), once the run has written them."""
    import queue
    from pathlib import Path

    import numpy as np
    import zenoh

    from link.model import LinkReceiver
    from vehicle.codec import Decoder, Heard

    run_dir = Path(run_dir)
    creds = run_dir / "private" / "zenoh-external.json5"
    deadline = time.monotonic() + wait_s
    while not creds.exists():
        if time.monotonic() > deadline:
            raise RunError(f"{run_dir}: no run there wrote its external credentials within {wait_s:g} s")
        time.sleep(0.05)
    time.sleep(0.2)  # (the file written whole)
    ids, run = sc.ids, sc.name
    inbox: queue.Queue = queue.Queue()
    session = zenoh.open(zenoh.Config.from_file(str(creds)))
    subs = [session.declare_subscriber(f"swarm/{run}/*/tx", lambda smp: inbox.put(
                (time.time(), "tx", smp.payload.to_bytes()))),
            session.declare_subscriber(f"swarm/{run}/*/truth", lambda smp: inbox.put(
                (time.time(), "truth", smp.payload.to_bytes())))]
    receivers = {v: LinkReceiver(model.link_spec, v) for v in ids}
    where: dict[int, tuple[float, float, float]] = {}
    dec = Decoder()
    heap: list = []
    done: list = []
    counts: Counter = Counter()
    n = 0
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    t_end = None if duration_s is None else time.monotonic() + duration_s
    last = None
    try:
        while not stop.is_set():
            now = time.time()
            while heap and heap[0][0] <= now:
                _, _, dst, data, src, tus, t_in = heapq.heappop(heap)
                t_out = time.time()
                session.put(f"swarm/{run}/{dst}/rx", data)
                counts["sent"] += 1
                if log is not None and tus >= 0:
                    done.append((src, dst, tus, t_in, t_out))
            mono = time.monotonic()
            if (t_end is not None and mono > t_end) or (last is not None and mono - last > IDLE_STOP_S):
                break
            try:
                t_in, kind, data = inbox.get(timeout=0.2 if not heap else max(0.0, min(0.2, heap[0][0] - time.time())))
            except queue.Empty:
                continue
            last = time.monotonic()
            heard = [h for h in dec.decode(data) if isinstance(h, Heard)]
            if kind == "truth":
                for h in heard:
                    where[h.sysid] = h.position
                continue
            counts["frames_in"] += 1
            src = data[5] if len(data) > 5 else -1
            if not heard:
                for dst in ids:
                    if dst != src:
                        n += 1
                        heapq.heappush(heap, (t_in, n, dst, data, src, -1, t_in))
                continue
            h = heard[0]
            for dst in ids:
                if dst == h.sysid:
                    continue
                r = receivers[dst]
                d = r.decide(h.sysid, h.seq, h.time_usec * 1e-6, len(data), h.position, where.get(dst, h.position))
                counts[d.reason] += 1
                if d.delivered:
                    n += 1
                    heapq.heappush(heap, (t_in + d.delay_s, n, dst, data, h.sysid, h.time_usec, t_in))
    finally:
        for sub in subs:
            sub.undeclare()
        session.close()
        if log is not None:
            np.save(log, np.array(done, dtype=[("src", "i2"), ("dst", "i2"), ("tus", "i8"), ("t_in", "f8"),
                                               ("t_out", "f8")]))
    return {"counts": dict(counts), "zenoh": f"swarm/{run}/*/tx -> swarm/{run}/<id>/rx", "model": model.source}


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

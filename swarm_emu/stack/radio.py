"""``swarm-emu radio SCENARIO --model MODEL``: a reference radio network for swarm links on serial ports.

The stand-in for a set of telemetry radios (SiK, RFD900), so that serial swarm links are tested without
hardware.  For every vehicle it makes a pseudo-terminal and names it where the scenario's
``mavlink.swarm_link`` endpoint says (``serial:{radio}/{id}:57600``: a link in ``radio_dir(run)``, a
folder only its user may enter; or wherever an endpoint names them), and writes ``endpoints.json``
beside the first once all are open.  Then, per radio:

    in       bytes the vehicle writes, split into MAVLink frames as SiK's MAVLink framing does (what is
             no frame is counted and dropped); a frame that does not fit the radio's buffer
             (``--buffer-bytes``) is dropped, counted (``overflow``)
    air      at the radio's air rate (the endpoint's baud, 10 bits a byte): on a ``shared`` channel one
             radio talks at a time (the others wait their turn, round robin), with ``pairs`` each has
             its own air
    decide   once a frame is on the air, MODEL's link (its range, delay, jitter, loss and seed, as
             ``swarm-emu channel`` applies it: ``_Channel``) decides its fate at every other vehicle
    out      a delivered frame is written to the receiver's port when its delay is over, each byte
             corrupted with probability ``--byte-error-rate`` (the receiver's CRC check finds it)
    status   with ``--radio-status``, each radio reports RADIO_STATUS to its vehicle once a second
             (sysid 51, compid 68, as SiK does) with its free buffer in txbuf, which the vehicle's pacer
             backs off from as ArduPilot does

It runs until SIGINT or SIGTERM, ``--duration-s``, or IDLE_STOP_S without traffic after some came, then
removes its links and prints what it did as JSON.  ``--log FILE`` writes every state frame it delivered
as ``swarm-emu channel`` does (t_in: the end of its air time).
"""

from __future__ import annotations

import json
import logging
import os
import select
import stat
import time
import tty
from collections import deque
from pathlib import Path
from typing import Any

from link.stream import FrameStream
from swarm_emu.errors import InputError, RunError

__all__ = ["run_radio", "main_radio", "RADIO_SYSID", "RADIO_COMPID", "BUFFER_BYTES", "STATUS_EVERY_S"]

logger = logging.getLogger(__name__)

RADIO_SYSID, RADIO_COMPID = 51, 68  # SiK's RADIO_SOURCE_SYSTEM '3' and RADIO_SOURCE_COMPONENT 'D'
BUFFER_BYTES = 2048  # a radio's transmit buffer (SiK's serial buffer is about this size)
STATUS_EVERY_S = 1.0
BITS_PER_BYTE = 10
CHANNELS = ("shared", "pairs")


class _Port:
    """One radio: its pty, the frames waiting for the air, its counts."""

    def __init__(self, vid: int, baud: int, link: Path, buffer_bytes: int):
        self.vid, self.baud, self.link = vid, baud, link
        self.master, slave = os.openpty()
        tty.setraw(slave)  # (no echo, no line discipline before the vehicle sets its own raw mode)
        os.chmod(os.ttyname(slave), 0o600)  # only its user may open it
        self.slave = slave  # held open: the pty stays up between a vehicle's processes
        os.set_blocking(self.master, False)
        self.device = os.ttyname(slave)
        self.frames = FrameStream()
        self.queue: deque[bytes] = deque()
        self.queued_bytes = 0
        self.buffer_bytes = buffer_bytes
        self.air_free_s = 0.0
        self.counts = {
            "frames_in": 0,
            "overflow": 0,
            "on_air": 0,
            "bytes_on_air": 0,
            "written": 0,
            "write_dropped": 0,
            "status_sent": 0,
        }

    @property
    def free_pct(self) -> int:
        return max(0, min(100, int(100 * (1 - self.queued_bytes / self.buffer_bytes))))

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


def _make_link(link: Path, device: str) -> None:
    """``link`` -> ``device``; a stale link of an earlier radio is replaced, anything else is refused."""
    try:
        st = os.lstat(link)
    except FileNotFoundError:
        st = None
    if st is not None:
        if not stat.S_ISLNK(st.st_mode):
            raise RunError(f"{link} exists and is not a link of a radio's: remove it, or name another endpoint")
        link.unlink()
    try:
        os.symlink(device, link)
    except OSError as e:
        raise RunError(
            f"cannot name the radio port {link} ({e.strerror}): name endpoints in a folder of "
            "yours, e.g. serial:{radio}/{id}:57600"
        ) from None


def _private_dir(path: Path, top: Path) -> None:
    """``path`` made, with every folder from ``top`` down to it, each a real folder (not a link) of this
    user's, mode 0700: in /tmp, anyone may have made /tmp/swarm-emu-<uid> first, and whoever owns a parent
    can swap what is in it."""
    parts = [top, *[p for p in reversed(path.parents) if top in p.parents], path]
    for p in parts:
        try:
            p.mkdir(mode=0o700)
        except FileExistsError:
            pass
        st = os.lstat(p)
        if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid():
            raise RunError(
                f"{p} is not a folder of yours (a link, or another user's): the radio's ports must be "
                "in folders only you own; remove it, or set XDG_RUNTIME_DIR"
            )
        os.chmod(p, 0o700)


def _radio_status(port: _Port, mav) -> bytes:
    return mav.radio_status_encode(
        rssi=200, remrssi=200, txbuf=port.free_pct, noise=40, remnoise=40, rxerrors=0, fixed=0
    ).pack(mav)


def run_radio(
    sc,
    model,
    *,
    channel: str = "shared",
    byte_error_rate: float = 0.0,
    radio_status: bool = False,
    buffer_bytes: int = BUFFER_BYTES,
    duration_s: float | None = None,
    log: str | None = None,
    ready=None,
) -> dict[str, Any]:
    """Carry ``sc``'s serial swarm links through ``model``'s link until stopped; returns the counts.
    ``ready(ports)``: called once every port is named (the test's and the CLI's cue)."""
    import numpy as np
    from pymavlink.dialects.v20 import common as mavlink2

    from swarm_emu.scenario.swarmlink import endpoint_of, radio_dir
    from swarm_emu.stack.channel import _stop_on_signals

    if channel not in CHANNELS:
        raise InputError(f"--channel {channel!r}: valid: {', '.join(CHANNELS)}")
    if not 0.0 <= byte_error_rate < 1.0:
        raise InputError(f"--byte-error-rate {byte_error_rate!r}: a probability in [0, 1)")
    if buffer_bytes < 280:
        raise InputError(f"--buffer-bytes {buffer_bytes}: at least 280 (one whole MAVLink frame)")
    if sc.mavlink.swarm_link is None:
        raise InputError(
            f"{sc.source}: mavlink.swarm_link is not set: there are no serial ports to join "
            "(e.g. mavlink: {swarm_link: {endpoint: 'serial:{radio}/{id}:57600'}})"
        )
    if model.count != sc.count:
        raise InputError(f"{model.source}: vehicles.count {model.count}, but {sc.source} has {sc.count}")
    eps = {v: endpoint_of(sc, v) for v in sc.ids}
    not_serial = [f"vehicle {v}: {e}" for v, e in eps.items() if e.kind != "serial"]
    if not_serial:
        raise InputError(f"{sc.source}: mavlink.swarm_link: the radio joins serial ports; {not_serial[0]} is not one")
    mine = radio_dir(sc.name)
    home = Path(eps[sc.ids[0]].serial()[0]).parent  # (endpoints.json goes beside the first port)
    ports: dict[int, _Port] = {}
    stop = _stop_on_signals()
    try:
        for v, ep in eps.items():
            device, baud = ep.serial()
            link = Path(device)
            if link.parent == mine:
                _private_dir(
                    link.parent, mine.parent.parent
                )  # (from /tmp/swarm-emu-<uid>, or $XDG_RUNTIME_DIR/swarm-emu)
            elif not link.parent.is_dir():
                raise RunError(f"{sc.source}: vehicle {v}'s port {link}: its folder {link.parent} does not exist")
            ports[v] = p = _Port(v, baud, link, buffer_bytes)
            _make_link(link, p.device)
        (home / "endpoints.json").write_text(
            json.dumps(
                {
                    "run": sc.name,
                    "pid": os.getpid(),
                    "channel": channel,
                    "ports": {
                        str(v): {"link": str(p.link), "device": p.device, "baud": p.baud} for v, p in ports.items()
                    },
                },
                indent=2,
            )
            + "\n"
        )
        if ready is not None:
            ready(ports)
        return _carry(
            sc,
            model,
            ports,
            channel,
            byte_error_rate,
            radio_status,
            duration_s,
            log,
            stop,
            np.random.default_rng([model.seed, 0x7AD10]),
            mavlink2,
        )
    finally:
        for p in ports.values():
            try:
                if os.readlink(p.link) == p.device:
                    p.link.unlink()
            except OSError:
                pass
            p.close()
        try:
            (home / "endpoints.json").unlink()
        except OSError:
            pass


def _carry(sc, model, ports, channel, byte_error_rate, radio_status, duration_s, log, stop, rng, mavlink2):
    from swarm_emu.stack.channel import _Channel

    ch = _Channel(sc.ids, model.link_spec, log is not None, False, duration_s)
    order = list(ports)
    by_fd = {p.master: p for p in ports.values()}
    mav = mavlink2.MAVLink(None, srcSystem=RADIO_SYSID, srcComponent=RADIO_COMPID)
    shared_free = [0.0]
    rr = [0]
    counts = {"corrupted_bytes": 0, "not_frames": 0}
    next_status = time.time() + STATUS_EVERY_S

    def send(dst: int, data: bytes) -> bool:
        p = ports[dst]
        if byte_error_rate > 0.0:
            k = int(rng.binomial(len(data), byte_error_rate))
            if k:
                buf = bytearray(data)
                for i in rng.choice(len(buf), size=k, replace=False).tolist():
                    buf[i] ^= int(rng.integers(1, 256))
                data = bytes(buf)
                counts["corrupted_bytes"] += k
        try:
            n = os.write(p.master, data)
        except (BlockingIOError, OSError):
            n = 0
        if n < len(data):  # (the vehicle is not reading: what its port cannot hold is lost, as a radio's would be)
            p.counts["write_dropped"] += 1
            return n > 0
        p.counts["written"] += 1
        return True

    def on_air(p: _Port, now: float, free_s: float) -> float:
        """Put p's next frame on the air at the later of now and free_s; returns when the air is free again."""
        frame = p.queue.popleft()
        p.queued_bytes -= len(frame)
        start = max(now, free_s)
        end = start + len(frame) * BITS_PER_BYTE / p.baud
        p.counts["on_air"] += 1
        p.counts["bytes_on_air"] += len(frame)
        ch.frame(frame, end)  # its fate at every other radio, delivered its delay after its air time ends
        return end

    def schedule(now: float) -> float | None:
        """Start what may go on the air by now; the next time something will (None: nothing waits)."""
        nxt = None
        if channel == "shared":
            while shared_free[0] <= now:
                waiting = [v for v in order[rr[0] :] + order[: rr[0]] if ports[v].queue]
                if not waiting:
                    break
                v = waiting[0]
                rr[0] = (order.index(v) + 1) % len(order)
                shared_free[0] = on_air(ports[v], now, shared_free[0])
            if any(p.queue for p in ports.values()):
                nxt = shared_free[0]
        else:
            for p in ports.values():
                while p.queue and p.air_free_s <= now:
                    p.air_free_s = on_air(p, now, p.air_free_s)
                if p.queue:
                    nxt = p.air_free_s if nxt is None else min(nxt, p.air_free_s)
        return nxt

    fds = list(by_fd)
    while not stop.is_set() and not ch.over():
        now = time.time()
        nxt = schedule(now)
        ch.deliver_due(send, pack_bytes=0)
        if radio_status and now >= next_status:
            next_status = now + STATUS_EVERY_S
            for p in ports.values():
                try:
                    os.write(p.master, _radio_status(p, mav))
                    p.counts["status_sent"] += 1
                except OSError:
                    pass
        wait = ch.wait_s()
        if nxt is not None:
            wait = min(wait, max(0.0, nxt - time.time()))
        if radio_status:
            wait = min(wait, max(0.0, next_status - time.time()))
        ready, _, _ = select.select(fds, [], [], wait)
        for fd in ready:
            p = by_fd[fd]
            try:
                data = os.read(fd, 65536)
            except (BlockingIOError, OSError):  # EIO: no vehicle has the port open (yet, or any more)
                continue
            before = p.frames.noise_bytes
            for f in p.frames.feed(data):
                p.counts["frames_in"] += 1
                if p.queued_bytes + len(f) > p.buffer_bytes:
                    p.counts["overflow"] += 1
                    continue
                p.queue.append(f)
                p.queued_bytes += len(f)
            counts["not_frames"] += p.frames.noise_bytes - before
    ch.save(log)
    air = sum(p.counts["bytes_on_air"] * BITS_PER_BYTE / p.baud for p in ports.values())
    return {
        "counts": {**ch.all_counts(), **counts},
        "channel": channel,
        "model": model.source,
        "air_s": air,
        "ports": {str(v): {"device": p.device, "baud": p.baud, **p.counts} for v, p in ports.items()},
        "byte_error_rate": byte_error_rate,
        "radio_status": radio_status,
        "seed": int(model.seed),
        "cpu_s": _cpu_s(),
    }


def _cpu_s() -> float:
    import resource

    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def main_radio(
    scenario: str,
    model: str,
    *,
    channel: str,
    byte_error_rate: float,
    radio_status: bool,
    buffer_bytes: int,
    duration_s: float | None,
    log: str | None,
) -> int:
    from swarm_emu.scenario import load_scenario

    sc, mdl = load_scenario(scenario), load_scenario(model)

    def ready(ports) -> None:
        first = next(iter(ports.values()))
        logger.info(
            "%d radio ports up (%s channel, %d baud), named in %s; Ctrl-C ends them",
            len(ports),
            channel,
            first.baud,
            first.link.parent,
        )

    print(
        json.dumps(
            run_radio(
                sc,
                mdl,
                channel=channel,
                byte_error_rate=byte_error_rate,
                radio_status=radio_status,
                buffer_bytes=buffer_bytes,
                duration_s=duration_s,
                log=log,
                ready=ready,
            )
        ),
        flush=True,
    )
    return 0

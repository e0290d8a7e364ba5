"""``swarm-emu attack RUN``: an adversary on the MAVLink/UDP side of a running swarm, for experiments.

It reads ``RUN/endpoints.json`` (waiting for the run to start) and sends to every vehicle's port, from
a port of its own, at ``rate_hz`` for ``duration_s``, one or more kinds of hostile datagrams:

    spoof     unsigned ODOMETRY claiming ``sysid``, the state a fixed point ``at_m`` at rest, or (``offset_m``)
              the victim's own latest state (read from its tlog as it is written) moved by an offset, so
              the neighbours keep it in range and steer by it; stamped a little ahead of the swarm's
              clock so that it wins over the real frames of that sender
    forged    the same, signed with a key that is not the swarm's
    huge      a forged frame stamped as far ahead as a stamp goes (the pymavlink jam, docs/architecture.md section 3)
    replay    frames captured earlier from the victim (its tlog), sent again as they are
    fuzz      random bytes, bad lengths, bad CRCs, and a datagram of 64 KiB
    babble    well-formed, unsigned ODOMETRY claiming ``sysid``, a random state each, as fast as asked
              (a babbling idiot: the vehicles' flood budget is what stands against it)

Without signing, ``spoof`` moves the formation (the neighbours steer by a vehicle that is not there);
with signing every kind is refused and counted by reason in the run's summary.json.  It prints what it
sent as JSON and exits 0; it only ever sends to the endpoints the run itself lists.
"""

from __future__ import annotations

import os
import secrets
import signal
import socket
import struct
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from swarm_emu.errors import InputError, RunError

__all__ = ["attack", "KINDS"]

KINDS = ("spoof", "forged", "huge", "replay", "fuzz", "babble")
LEAD_S = 0.08  # how far ahead of the swarm's clock the spoofed states are stamped (inside its 0.14 s window)


def _captured(run: Path, sysid: int) -> list[bytes]:
    """The frames of the victim's tlog (8-byte time stamp, then one MAVLink frame, each)."""
    from swarm_emu.files import FileRefused, read_bounded

    tlog = run / f"vehicle-{sysid}.tlog"
    try:
        data = read_bounded(tlog, 1 << 30, "tlog") if tlog.exists() else b""
    except FileRefused as e:
        raise InputError(str(e)) from None
    from swarm_emu.results.runfolder import tlog_index

    return [data[j : j + n] for _, j, n in tlog_index(data)]


LOOK_EVERY_S = 0.25  # how often a spoof with an offset reads the victim's latest state


def _latest_state(run: Path, sysid: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The victim's latest ODOMETRY in its tlog (its last 8 KiB), as (eta, eta_dot)."""
    from vehicle.codec import Decoder, Heard, states

    f = run / f"vehicle-{sysid}.tlog"
    try:
        with open(f, "rb") as fh:
            fh.seek(max(0, f.stat().st_size - 8192))
            tail = fh.read()
    except OSError:
        return None
    heard = [h for h in Decoder().decode(tail) if isinstance(h, Heard) and h.sysid == sysid]
    if not heard:
        return None
    eta, eta_dot = states(heard[-1:])
    return eta[0], eta_dot[0]


def _fuzz(rng: np.random.Generator, good: bytes) -> list[bytes]:
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    bad_len = bytearray(good)
    bad_len[1] = (bad_len[1] + 7) & 0xFF
    return [
        rng.bytes(int(rng.integers(1, 300))),
        bytes(bad_crc),
        bytes(bad_len),
        good[: len(good) // 2],
        b"\xfd" + rng.bytes(64 * 1024 - 1),
    ]


def attack(
    run: str | Path,
    kinds: list[str],
    *,
    sysid: int = 3,
    rate_hz: float = 50.0,
    duration_s: float = 10.0,
    at_m: tuple[float, float, float] = (60.0, 60.0, 0.0),
    wait_s: float = 60.0,
    seed: int = 0,
    offset_m: tuple[float, float, float] | None = None,
    to: list[int] | None = None,
) -> dict[str, Any]:
    """Run the attack (see the module docstring); returns what was sent, by kind."""
    from vehicle.codec import Encoder
    from vehicle.signing import Signer

    run = Path(run)
    bad = [k for k in kinds if k not in KINDS]
    if bad or not kinds:
        raise InputError(f"--kind {bad[0] if bad else ''!r}: valid: {', '.join(KINDS)}")
    if not 1 <= sysid <= 250:
        raise InputError(f"--sysid {sysid}: valid: 1..250")
    from swarm_emu.up.control import wait_started

    ep, start_wall = wait_started(run, wait_s)
    mav = ep.get("mavlink") or {}
    if mav.get("transport") != "mavlink":
        raise RunError(
            f"{run}: the run's frames do not go over UDP (transport {mav.get('transport', 'zenoh')!r}); "
            "this tool attacks transport: mavlink"
        )
    listed = {int(v): a for v, a in mav["vehicles"].items()}
    missing = [v for v in to or () if v not in listed]
    if missing:
        raise InputError(f"--to {missing[0]}: not a vehicle of {run}; valid: {', '.join(map(str, sorted(listed)))}")
    # (only the vehicles it reaches: an adversary in range of some of the swarm sets them against the rest)
    targets = [
        (h, int(p))
        for h, p in (a.rsplit(":", 1) for v, a in sorted(listed.items()) if v != sysid and (not to or v in to))
    ]
    rng = np.random.default_rng(seed)
    enc = Encoder(sysid)
    wrong = Signer(secrets.token_bytes(32), link_id=sysid)
    eta = np.array([*at_m, 0.0, 0.0, 0.0])
    captured = _captured(run, sysid) if "replay" in kinds else []
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = {k: 0 for k in kinds}
    period = 1.0 / rate_hz
    t_end = time.monotonic() + duration_s
    k = 0
    stop: list[int] = []
    if threading.current_thread() is threading.main_thread():  # SIGTERM (the orchestrator's end of it): report
        signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    t_next = time.monotonic()
    victim = (eta, np.zeros(6))
    next_look = 0.0
    try:
        while time.monotonic() < t_end and not stop:
            now_s = (time.time() - start_wall) if start_wall else 0.0
            frames: dict[str, list[bytes]] = {}
            if offset_m is not None and time.monotonic() >= next_look:  # the victim where it now is, moved
                next_look = time.monotonic() + LOOK_EVERY_S
                got = _latest_state(run, sysid)
                if got is not None:
                    victim = (got[0] + np.array([*offset_m, 0.0, 0.0, 0.0]), got[1])
            spoof = enc.odometry(max(0.0, now_s + LEAD_S), *victim)
            # each round in its own order: the vehicles' flood budget takes the first few of a source's frames
            # a step, and a fixed order would let the later kinds never through
            for kind in [kinds[i] for i in rng.permutation(len(kinds))]:
                if kind == "spoof":
                    frames[kind] = [spoof]
                elif kind == "forged":
                    frames[kind] = [wrong.sign(spoof)]
                elif kind == "huge":
                    jam = bytearray(wrong.sign(spoof))
                    jam[-12:-6] = struct.pack("<Q", (1 << 48) - 1)[:6]
                    frames[kind] = [bytes(jam), enc.odometry(9.2e12, eta, np.zeros(6))]  # and a time_usec near 2^63
                elif kind == "replay":
                    if not captured:
                        captured = _captured(run, sysid)
                    frames[kind] = [captured[k % len(captured)]] if captured else []
                elif kind == "babble":
                    frames[kind] = [enc.odometry(max(0.0, now_s), rng.normal(0.0, 50.0, 6), rng.normal(0.0, 1.0, 6))]
                else:
                    frames[kind] = _fuzz(rng, spoof)
            for kind, fs in frames.items():
                for f in fs:
                    for addr in targets:
                        try:
                            sock.sendto(f, addr)
                            sent[kind] += 1
                        except OSError:
                            pass
            k += 1
            t_next += period  # (absolute: a babble at kHz rates keeps its rate)
            time.sleep(max(0.0, t_next - time.monotonic()))
    finally:
        sock.close()
    return {"run": str(run), "sysid": sysid, "targets": len(targets), "sent": sent, "pid": os.getpid()}

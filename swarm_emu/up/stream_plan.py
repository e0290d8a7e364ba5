"""The byte-stream side of an `up` run (``mavlink.swarm_link``): every vehicle's line checked before any
starts, the load it will be offered said, and what endpoints.json says of it.

    check_lines(sc)     each serial device there, a tty, and not held by another process; each TCP
                        server's port free.  A RunError (exit 3) in one line naming the vehicle and the
                        endpoint: a device that is missing or busy stops the run before it starts.  (A
                        device taken in between is the vehicle's error, the same one line.)
    load_lines(sc)      the line of ``link.pacing.load_line`` for each line the swarm overloads
    announce_load(...)  those lines at the start: an event, and a note in the log
    describe_lines(sc)  {vehicle id: endpoint} for endpoints.json
"""

from __future__ import annotations

import errno
import fcntl
import logging
import os
import socket
import stat

from link.pacing import load_line
from link.stream_transport import line_bytes_per_s
from swarm_emu.errors import RunError
from swarm_emu.scenario.swarmlink import endpoint_of

__all__ = ["check_lines", "load_lines", "announce_load", "describe_lines", "STATE_FRAME_BYTES"]

log = logging.getLogger(__name__)

STATE_FRAME_BYTES = 245  # an ODOMETRY frame as the vehicles send it (MAVLink 2, 233-byte payload); +13 signed


def check_lines(sc) -> None:
    if sc.mavlink.swarm_link is None:
        return
    for vid in sc.ids:
        ep = endpoint_of(sc, vid)
        what = f"{sc.source}: vehicle {vid}'s swarm link {ep}"
        if ep.kind == "serial":
            _check_device(ep.device, what)
        elif ep.kind == "tcp":
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            try:
                s.bind((ep.host, ep.port))
            except OSError as e:
                raise RunError(f"{what}: TCP port {ep.host}:{ep.port} "
                               f"{'is in use' if e.errno == errno.EADDRINUSE else 'cannot be bound: ' + e.strerror}") \
                    from None
            finally:
                s.close()


def _check_device(device: str, what: str) -> None:
    try:
        st = os.stat(device)
    except FileNotFoundError:
        raise RunError(f"{what}: {device} does not exist (is the radio plugged in, or `swarm-emu radio` running?)") \
            from None
    except OSError as e:
        raise RunError(f"{what}: {device}: {e.strerror}") from None
    if not stat.S_ISCHR(st.st_mode):
        raise RunError(f"{what}: {device} is not a serial device (not a character device)")
    try:
        fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    except OSError as e:
        why = "is busy (another process has it open exclusively)" if e.errno == errno.EBUSY else \
            f"cannot be opened ({e.strerror})"
        raise RunError(f"{what}: {device} {why}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        raise RunError(f"{what}: {device} is busy (another process holds its lock)") from None
    finally:
        os.close(fd)  # (the lock goes with it)


def load_lines(sc) -> list[str]:
    """What each overloaded line will do: one line for the whole swarm when every vehicle's is the same,
    else one per vehicle whose line is overloaded."""
    sl = sc.mavlink.swarm_link
    if sl is None:
        return []
    rate = sc.rate_hz / sc.tx_every
    frame = STATE_FRAME_BYTES + (13 if sc.signing.key_file else 0)
    said: dict[int, str | None] = {}
    for vid in sc.ids:
        ep = endpoint_of(sc, vid)
        cap = line_bytes_per_s(ep, sl.line_bytes_per_s)
        said[vid] = None if cap == float("inf") else load_line(1, rate, frame, cap, shared=False,
                                                                tx_rate_hz=sl.tx_rate_hz)
    texts = set(said.values())
    if len(texts) == 1:
        text = texts.pop()
        return [] if text is None else [f"every vehicle's swarm link: {text}"]
    return [f"vehicle {v}'s swarm link ({endpoint_of(sc, v)}): {t}" for v, t in said.items() if t is not None]


def announce_load(sc, event) -> None:
    """Each overloaded line said at the start: an event ``line_load``, and a note in the log."""
    for text in load_lines(sc):
        event("line_load", note=text)
        log.info("%s", text)


def describe_lines(sc) -> dict[str, str] | None:
    if sc.mavlink.swarm_link is None:
        return None
    return {str(v): str(endpoint_of(sc, v)) for v in sc.ids}

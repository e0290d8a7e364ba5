"""The byte-stream side of an `up` run (``mavlink.swarm_link``): every vehicle's line checked before any
starts, the load it will be offered said, and what endpoints.json says of it.

    check_lines(sc)     each serial device there, a tty, and not held by another process; each TCP
                        server's port free (link.lines' own checks, so the run and the vehicle say alike).  A RunError (exit 3) in one line naming the vehicle and the
                        endpoint: a device that is missing or busy stops the run before it starts.  (A
                        device taken in between is the vehicle's error, the same one line.)
    load_lines(sc)      the line of ``link.pacing.load_line`` for each line the swarm overloads
    announce_load(...)  those lines at the start: an event, and a note in the log
    describe_lines(sc)  {vehicle id: endpoint} for endpoints.json
"""

from __future__ import annotations

import logging
import socket

from link.lines import bind_socket, probe_serial
from link.pacing import load_line
from link.stream_transport import line_bytes_per_s
from swarm_emu.errors import RunError
from swarm_emu.scenario.swarmlink import endpoint_of

__all__ = ["check_lines", "load_lines", "announce_load", "describe_lines", "STATE_FRAME_BYTES"]

log = logging.getLogger(__name__)

STATE_FRAME_BYTES = 245  # an ODOMETRY frame as the vehicles send it (MAVLink 2, 233-byte payload); +13 signed


def check_lines(sc) -> None:
    from link.transport import TransportError

    if sc.mavlink.swarm_link is None:
        return
    for vid in sc.ids:
        ep = endpoint_of(sc, vid)
        try:
            if ep.kind == "serial":
                probe_serial(ep.serial()[0])
            elif ep.kind == "tcp":
                bind_socket(socket.SOCK_STREAM, *ep.addr(), "the swarm link's").close()
        except TransportError as e:
            raise RunError(f"{sc.source}: vehicle {vid}'s swarm link {ep}: {e}") from None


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
        said[vid] = (
            None if cap == float("inf") else load_line(1, rate, frame, cap, shared=False, tx_rate_hz=sl.tx_rate_hz)
        )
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

"""The MAVLink/UDP side of an `up` run: the port plan chosen and checked, and what endpoints.json says of it.

    resolve_ports(sc)   the scenario with ``mavlink.base_port`` set: the one given, every port of it
                        free; or, unset, the first block of 14600 + 300 k whose ports are all free
                        (so two swarms side by side take different blocks), and the block's lock: the
                        socket on base_port + 0 (no vehicle's: ids start at 1), held by the
                        orchestrator for the whole run, so a second run started at the same moment
                        takes the next block instead of the same one; past the first AUTO_BLOCKS
                        blocks, blocks at random bases (so that whoever holds those ports, another
                        user squatting them included, cannot stop a run).  A port in use is a RunError
                        (exit 3) naming it.  The chosen base port is written to scenario.yaml, so a
                        rerun asks for the same ports.
    describe(sc)        the MAVLink endpoints of every vehicle, for endpoints.json (never the key)
    udp_holder(addr)    who listens on a UDP address (uid, user, pid where this user may see it): the
                        ground station's port, said in an event, since whoever holds it gets the telemetry

Each vehicle binds its own port itself (exclusively); the check here only makes a clash a clear
error before anything starts instead of a vehicle that fails.  A port taken in between is still
the vehicle's error: it exits 3 with the same one-line message.
"""

from __future__ import annotations

import logging
import os
import random
import socket
from pathlib import Path
from typing import Any, Callable

from swarm_emu.errors import RunError
from swarm_emu.scenario import Scenario, with_overrides
from swarm_emu.scenario.spec import BASE_PORT_MAX, MULTICAST_GROUP

__all__ = [
    "resolve_ports",
    "describe",
    "frames_on_udp",
    "needs_udp",
    "udp_holder",
    "announce_gcs_port",
    "AUTO_BASE_PORT",
    "AUTO_BLOCK",
    "AUTO_BLOCKS",
]

log = logging.getLogger(__name__)

AUTO_BASE_PORT = 14600  # above the ground stations' 14550-14560
AUTO_BLOCK = 300  # ports per block: room for the 250 sysids of a swarm
AUTO_BLOCKS = 100
RANDOM_TRIES = 400  # random blocks tried after the AUTO_BLOCKS


def _lock(host: str, port: int) -> socket.socket | None:
    """The block's lock: base_port bound (exclusively) by this process, or None if someone holds it."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, port))
        return s
    except OSError:
        s.close()
        return None


def _in_use(host: str, port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, port))
        return False
    except OSError:
        return True
    finally:
        s.close()


def frames_on_udp(sc: Scenario) -> bool:
    """The vehicles' frames go between them over UDP (not Zenoh, not a stream: ``mavlink.swarm_link``)."""
    return sc.transport == "mavlink" and sc.mavlink.swarm_link is None


def needs_udp(sc: Scenario) -> bool:
    """Each vehicle needs its UDP port: frames on it, a ground station, or a truth feed sent from it."""
    ext = sc.link.external
    return frames_on_udp(sc) or sc.mavlink.gcs_addr is not None or (ext is not None and ext.truth_addr is not None)


def resolve_ports(sc: Scenario) -> tuple[Scenario, socket.socket | None]:
    if not needs_udp(sc):
        return sc, None
    m = sc.mavlink
    gcs = m.gcs_addr
    if m.base_port is not None:
        lock = _lock(m.host, m.base_port)
        if lock is None:
            raise RunError(
                f"{sc.source}: mavlink.base_port {m.base_port}: UDP port {m.host}:{m.base_port} (the block's "
                "lock) is in use, by another run perhaps; choose another base_port, or leave it unset"
            )
        ports = [m.base_port + v for v in sc.ids]
        if gcs is not None and gcs[1] in ports and gcs[0] in (m.host, "127.0.0.1", "0.0.0.0"):
            raise RunError(
                f"{sc.source}: mavlink.base_port {m.base_port}: vehicle {gcs[1] - m.base_port}'s port "
                f"{gcs[1]} is the ground station's (mavlink.gcs {m.gcs}); choose another base_port"
            )
        for v, p in zip(sc.ids, ports):
            if _in_use(m.host, p):
                lock.close()
                raise RunError(
                    f"{sc.source}: mavlink.base_port {m.base_port}: UDP port {m.host}:{p} (vehicle {v}) is "
                    "in use; choose another base_port, or leave it unset to take a free block"
                )
        return sc, lock
    top = min(BASE_PORT_MAX, 65535 - sc.count)  # (a random base above the schema's maximum was refused by it)
    rng = random.Random()  # (not the scenario's seed: a squatter must not know the next base)
    bases = [AUTO_BASE_PORT + AUTO_BLOCK * k for k in range(AUTO_BLOCKS)]
    bases = [b for b in bases if b <= top] + [rng.randint(AUTO_BASE_PORT, top) for _ in range(RANDOM_TRIES)]
    for base in bases:
        lock = _lock(m.host, base)
        if lock is None:
            continue
        if not any(_in_use(m.host, base + v) for v in sc.ids):
            return with_overrides(sc, "mavlink.base_port", mavlink={**_plain(m), "base_port": base}), lock
        lock.close()
    raise RunError(
        f"no block of {sc.count} free UDP ports on {m.host} from {AUTO_BASE_PORT} on (the first "
        f"{AUTO_BLOCKS} blocks and {RANDOM_TRIES} at random were taken); set mavlink.base_port"
    )


def announce_gcs_port(sc: Scenario, event: Callable[..., None]) -> dict[str, Any] | None:
    """Whoever listens on the ground station's port receives every vehicle's telemetry: say who it is
    (event ``gcs_port``; and a warning in the log if it is another user's), or that nobody does yet."""
    gcs = sc.mavlink.gcs_addr
    if gcs is None:
        return None
    holder = udp_holder(*gcs) if gcs[0].startswith("127.") or gcs[0] == "0.0.0.0" else None
    event(
        "gcs_port",
        addr=f"{gcs[0]}:{gcs[1]}",
        holder=holder,
        note=None
        if holder
        else "nobody listens there yet: the first process to bind it receives the swarm's telemetry",
    )
    if holder is not None and not holder["mine"]:
        log.warning(
            "the ground station's port %s:%s is held by another user (%s%s): it receives every vehicle's "
            "telemetry (--gcs none, or another --gcs, to keep it to yourself)",
            gcs[0],
            gcs[1],
            holder.get("user") or holder["uid"],
            f", pid {holder['pid']}" if "pid" in holder else "",
        )
    return holder


def udp_holder(host: str, port: int) -> dict[str, Any] | None:
    """Who has a UDP socket bound to host:port (or to every address on that port), from /proc/net/udp:
    its uid and user name, and its pid and command where this user may see them; None if nobody (or
    not Linux)."""
    want = {f"{_hex_addr(host)}:{port:04X}", f"00000000:{port:04X}"}
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return None
    for line in lines:
        f = line.split()
        if len(f) > 9 and f[1] in want:
            uid, inode = int(f[7]), f[9]
            out: dict[str, Any] = {"addr": f"{host}:{port}", "uid": uid, "user": _user(uid), "mine": uid == os.getuid()}
            pid = _pid_of_socket(inode)
            if pid is not None:
                out["pid"] = pid
                try:
                    out["command"] = (
                        Path(f"/proc/{pid}/cmdline")
                        .read_bytes()
                        .replace(b"\0", b" ")
                        .decode(errors="replace")
                        .strip()[:200]
                    )
                except OSError:
                    pass
            return out
    return None


def _hex_addr(host: str) -> str:
    return socket.inet_aton(host)[::-1].hex().upper()  # (/proc/net/udp: the address in host byte order, x86)


def _user(uid: int) -> str | None:
    try:
        import pwd

        return pwd.getpwuid(uid).pw_name
    except (KeyError, ImportError):
        return None


def _pid_of_socket(inode: str) -> int | None:
    target = f"socket:[{inode}]"
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            for fd in (proc / "fd").iterdir():
                if os.readlink(fd) == target:
                    return int(proc.name)
        except OSError:
            continue
    return None


def _plain(m) -> dict[str, Any]:
    import msgspec

    return {k: v for k, v in msgspec.to_builtins(m).items() if v is not None}


def describe(sc: Scenario) -> dict[str, Any] | None:
    """What a MAVLink tool needs to reach the swarm: each vehicle's UDP endpoint, the ground station,
    the router in between (``via``), whether frames are signed (never the key)."""
    if not needs_udp(sc):
        return None
    m = sc.mavlink
    if m.base_port is None:
        raise ValueError("describe() takes a scenario whose mavlink.base_port is chosen (the run's, not its file's)")
    return {
        "transport": str(sc.transport),
        "host": m.host,
        "base_port": m.base_port,
        "gcs": m.gcs,
        "via": m.via,
        "fanout": None
        if sc.transport != "mavlink" or m.via
        else (f"multicast {MULTICAST_GROUP}:{m.base_port}" if m.fanout == "multicast" else "unicast"),
        "signing": {
            "on": sc.signing.key_file is not None,
            "require": sc.signing.require if sc.signing.key_file else False,
        },
        "gcs_control": sc.gcs_control,  # what the vehicles' ports let change them: read_only, signed, open
        "vehicles": {str(v): f"{m.host}:{m.base_port + v}" for v in sc.ids},
        "origin": {"lat_deg": m.origin.lat_deg, "lon_deg": m.origin.lon_deg, "alt_m": m.origin.alt_m},
    }

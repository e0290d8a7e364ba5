"""The MAVLink/UDP side of an `up` run: the port plan chosen and checked, and what endpoints.json says of it.

    resolve_ports(sc)   the scenario with ``mavlink.base_port`` set: the one given, every port of it
                        free; or, unset, the first block of 14600 + 300 k whose ports are all free
                        (so two swarms side by side take different blocks), and the block's lock: the
                        socket on base_port + 0 (no vehicle's: ids start at 1), held by the
                        orchestrator for the whole run, so a second run started at the same moment
                        takes the next block instead of the same one.  A port in use is a RunError
                        (exit 3) naming it.  The chosen base port is written to scenario.yaml, so a
                        rerun asks for the same ports.
    describe(sc)        the MAVLink endpoints of every vehicle, for endpoints.json (never the key)

Each vehicle binds its own port itself (exclusively); the check here only makes a clash a clear
error before anything starts instead of a vehicle that fails.  A port taken in between is still
the vehicle's error: it exits 3 with the same one-line message.
"""

from __future__ import annotations

import socket
from typing import Any

from swarm_emu.errors import RunError
from swarm_emu.scenario import Scenario, with_overrides
from swarm_emu.scenario.spec import MULTICAST_GROUP

__all__ = ["resolve_ports", "describe", "AUTO_BASE_PORT", "AUTO_BLOCK", "AUTO_BLOCKS"]

AUTO_BASE_PORT = 14600  # above the ground stations' 14550-14560
AUTO_BLOCK = 300  # ports per block: room for the 250 sysids of a swarm
AUTO_BLOCKS = 100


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


def _needs_udp(sc: Scenario) -> bool:
    return sc.transport == "mavlink" or sc.mavlink.gcs_addr is not None


def resolve_ports(sc: Scenario) -> tuple[Scenario, socket.socket | None]:
    if not _needs_udp(sc):
        return sc, None
    m = sc.mavlink
    gcs = m.gcs_addr
    if m.base_port is not None:
        lock = _lock(m.host, m.base_port)
        if lock is None:
            raise RunError(f"{sc.source}: mavlink.base_port {m.base_port}: UDP port {m.host}:{m.base_port} (the block's "
                           "lock) is in use, by another run perhaps; choose another base_port, or leave it unset")
        ports = [m.base_port + v for v in sc.ids]
        if gcs is not None and gcs[1] in ports and gcs[0] in (m.host, "127.0.0.1", "0.0.0.0"):
            raise RunError(f"{sc.source}: mavlink.base_port {m.base_port}: vehicle {gcs[1] - m.base_port}'s port "
                           f"{gcs[1]} is the ground station's (mavlink.gcs {m.gcs}); choose another base_port")
        for v, p in zip(sc.ids, ports):
            if _in_use(m.host, p):
                lock.close()
                raise RunError(f"{sc.source}: mavlink.base_port {m.base_port}: UDP port {m.host}:{p} (vehicle {v}) is "
                               "in use; choose another base_port, or leave it unset to take a free block")
        return sc, lock
    for k in range(AUTO_BLOCKS):
        base = AUTO_BASE_PORT + AUTO_BLOCK * k
        if base + sc.count > 65535:
            break
        lock = _lock(m.host, base)
        if lock is None:
            continue
        if not any(_in_use(m.host, base + v) for v in sc.ids):
            return with_overrides(sc, "mavlink.base_port", mavlink={**_plain(m), "base_port": base}), lock
        lock.close()
    raise RunError(f"no block of {sc.count} free UDP ports on {m.host} from {AUTO_BASE_PORT} on; set mavlink.base_port")


def _plain(m) -> dict[str, Any]:
    import msgspec

    return {k: v for k, v in msgspec.to_builtins(m).items() if v is not None}


def describe(sc: Scenario) -> dict[str, Any] | None:
    """What a MAVLink tool needs to reach the swarm: each vehicle's UDP endpoint, the ground station,
    the router in between (``via``), whether frames are signed (never the key)."""
    if not _needs_udp(sc):
        return None
    m = sc.mavlink
    return {"transport": str(sc.transport), "host": m.host, "base_port": m.base_port,
            "gcs": m.gcs, "via": m.via,
            "fanout": None if sc.transport != "mavlink" or m.via else
            (f"multicast {MULTICAST_GROUP}:{m.base_port}" if m.fanout == "multicast" else "unicast"),
            "signing": {"on": sc.signing.key_file is not None, "require": sc.signing.require
                        if sc.signing.key_file else False},
            "gcs_control": sc.gcs_control,  # what the vehicles' ports let change them: read_only, signed, open
            "vehicles": {str(v): f"{m.host}:{m.base_port + v}" for v in sc.ids},
            "origin": {"lat_deg": m.origin.lat_deg, "lon_deg": m.origin.lon_deg, "alt_m": m.origin.alt_m}}

"""Who may reach a run's embedded routers, and what they may put: Zenoh's own authentication (usrpwd) and
access control, on two routers in the orchestrator's process.

    core     the vehicles' router, on a loopback port of its own (``endpoints.json`` ``vehicles_router``;
             across hosts, on the address the hosts reach this one by, and each host's router its user).
             It authenticates every session (each vehicle with its own fresh credentials; nobody else's
             are in its dictionary, the tools' included) and checks nothing per message: the vehicles are
             the run's own processes, and their frames cross it 80,000 times a second at 40 x 50 Hz
    gate     the tools' router, on the run's endpoint (``--listen``; ``endpoints.json`` ``router``), joined
             to the core by the core's own authenticated session.  Its access control holds outsiders:
    external   for tools, bridges, ground stations: subscribes to swarm/<run>/**; puts on
               swarm/<run>/request (what `swarm-emu inject` asks the orchestrator, who checks it) and where
               the scenario's ``access.external_publish`` (or ``--allow-publish``) says, by default nowhere
               else: that is how an experiment lets an attacker in on purpose
    (the orchestrator's clock and control messages are the core router's own)

Everything else is denied: an anonymous session or a wrong password is refused at connect on either
router, and a put outside the tools' keys is dropped at the gate (a forged clock stop never reaches a
vehicle).  The gate checks only what tools send and what is delivered to them: a message crosses into it
only where a tool has subscribed.  One router checking every delivery (the design before) cost 2-5 points
of deadline misses at 40 x 50 Hz and let that router fall seconds behind.

Where the credentials live: the routers' dictionaries in a private temporary folder (0700, removed
with the run); each vehicle's through its process environment (the fork server's spawn message, a
pipe), never on disk; the external ones in ``<run>/private/zenoh-external.json5`` (0600): a client
configuration a Zenoh tool opens as it is.  None is ever in a log, ``endpoints.json`` or
``scenario.yaml``.  ``--insecure`` keeps one open router, as earlier versions had, and the summary says so.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from swarm_emu.up.tls import RunTls

__all__ = ["Access", "AUTH_ENV", "EXTERNAL_USER", "vehicle_user", "host_user"]

AUTH_ENV = "SWARM_EMU_ZENOH_AUTH"  # "user:password" of a vehicle's session, read once and removed
EXTERNAL_USER = "external"
ROUTER_USER = "router"


def vehicle_user(vid: int) -> str:
    return f"vehicle-{vid}"


def host_user(name: str) -> str:
    """The user a host's router (a swarm across hosts: swarm_emu.up.hosts) is on the core."""
    return f"host-{name}"


@dataclass
class Access:
    """The credentials and rules of one run's embedded router (``secure``), or none (insecure)."""

    run: str
    ids: list[int]
    external_publish: list[str] = field(default_factory=list)  # key expressions under swarm/<run>/
    secure: bool = True
    passwords: dict[str, str] = field(default_factory=dict)
    hosts: list[str] = field(default_factory=list)  # across hosts: each host's router, a user of the core
    tls: "RunTls | None" = None  # across hosts: the core speaks only TLS (swarm_emu.up.tls)
    _dir: Path | None = None

    def __post_init__(self) -> None:
        if self.secure:
            users = (
                [ROUTER_USER, EXTERNAL_USER] + [vehicle_user(v) for v in self.ids] + [host_user(h) for h in self.hosts]
            )
            self.passwords = {u: secrets.token_hex(16) for u in users}

    # -- the routers' side ------------------------------------------------------------------------------
    def _dictionary(self, name: str, users: list[str]) -> str:
        if self._dir is None:
            self._dir = Path(tempfile.mkdtemp(prefix="swarm-emu-auth-"))  # 0700
        path = self._dir / name
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            f.writelines(f"{u}:{self.passwords[u]}\n" for u in users)
        return str(path)

    def gate_config(self) -> dict[str, object]:
        """The config entries (key path -> value) of the tools' router: usrpwd (the external user and the
        core's session) and access control."""
        if not self.secure:
            return {}
        return {
            "transport/auth/usrpwd": {"dictionary_file": self._dictionary("gate.txt", [EXTERNAL_USER, ROUTER_USER])},
            "access_control": self.acl(),
        }

    def core_config(self, gate_endpoint: str) -> dict[str, object]:
        """The config entries of the vehicles' router: usrpwd (each vehicle; its own credentials for the
        gate), and its connection to the gate."""
        if not self.secure:
            return {}
        users = [vehicle_user(v) for v in self.ids] + [host_user(h) for h in self.hosts]
        return {
            "transport/auth/usrpwd": {
                "user": ROUTER_USER,
                "password": self.passwords[ROUTER_USER],
                "dictionary_file": self._dictionary("core.txt", users),
            },
            "connect/endpoints": [gate_endpoint],
            **(self.tls.listen_config() if self.tls else {}),
        }

    def acl(self) -> dict[str, object]:
        """The gate's rules: tools read everything of the run and put on its request key (and where the
        scenario allows); the core's session carries the swarm both ways."""
        run = f"swarm/{self.run}"
        rules = [
            {
                "id": "subscribe",
                "permission": "allow",
                "flows": ["ingress", "egress"],
                "messages": ["declare_subscriber"],
                "key_exprs": [f"{run}/**"],
            },
            {
                "id": "deliver",
                "permission": "allow",
                "flows": ["egress"],
                "messages": ["put"],
                "key_exprs": [f"{run}/**"],
            },
            # tools ask the orchestrator on <run>/request (swarm-emu inject, clear, status): it checks and answers
            {
                "id": "put-external",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["put"],
                # (a frame key granted covers its cells' keys, one level down: link.cells in real time)
                "key_exprs": [f"{run}/request"]
                + [e for k in self.external_publish for e in (f"{run}/{k}", f"{run}/{k}/*")],
            },
            {
                "id": "core",
                "permission": "allow",
                "flows": ["ingress", "egress"],
                "messages": ["put", "declare_subscriber"],
                "key_exprs": [f"{run}/**"],
            },
        ]
        subjects = [{"id": "external", "usernames": [EXTERNAL_USER]}, {"id": "core", "usernames": [ROUTER_USER]}]
        policies = [
            {"rules": ["subscribe", "deliver", "put-external"], "subjects": ["external"]},
            {"rules": ["core"], "subjects": ["core"]},
        ]
        return {
            "enabled": True,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        }

    # -- the clients' side ---------------------------------------------------------------------------
    def vehicle_auth(self, vid: int) -> str | None:
        """The AUTH_ENV value for vehicle ``vid`` ("user:password"), or None when insecure."""
        if not self.secure:
            return None
        user = vehicle_user(vid)
        return f"{user}:{self.passwords[user]}"

    def host_auth(self, name: str) -> tuple[str, str] | tuple[None, None]:
        """(user, password) of host ``name``'s router on the core, or (None, None) when insecure."""
        if not self.secure:
            return None, None
        return host_user(name), self.passwords[host_user(name)]

    def write_external(self, folder: Path, endpoint: str) -> Path | None:
        """``<folder>/private/zenoh-external.json5`` (0600): a Zenoh client configuration for tools."""
        if not self.secure:
            return None
        private = folder / "private"
        private.mkdir(mode=0o700, exist_ok=True)
        os.chmod(private, 0o700)
        path = private / "zenoh-external.json5"
        conf = {
            "mode": "client",
            "connect": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"auth": {"usrpwd": {"user": EXTERNAL_USER, "password": self.passwords[EXTERNAL_USER]}}},
        }
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(
                "// swarm-emu: a Zenoh client configuration for this run (read-only unless the scenario's\n"
                "// access.external_publish allows more). Private: do not share.\n"
            )
            f.write(json.dumps(conf, indent=2) + "\n")
        return path

    def summary(self, external: Path | None) -> dict[str, object]:
        """The Zenoh side's access (``mode``: of the embedded router); the MAVLink ports' is the scenario's
        ``gcs_control``, beside it in summary.json and endpoints.json."""
        return {
            "mode": "authenticated" if self.secure else "insecure",
            "external_publish": self.external_publish,
            "external_credentials": str(external) if external else None,
        }

    def close(self) -> None:
        if self._dir is not None:
            shutil.rmtree(self._dir, ignore_errors=True)
            self._dir = None

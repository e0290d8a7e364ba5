"""Network namespaces that stand in for hosts: each joined to this one by a veth pair on a bridge.

    with hosts(2) as net:        net.ip (this host's address), net.hosts[i].name / .ip, net.argv(i, argv)
        ...
    with hosts(2, rate_mbit=100) as net:   each host's link shaped by a tbf qdisc, where the kernel has
        ...                                one (net.shaped says what was applied, or why not)

The addresses are link-local (169.254.77.0/24): they exist only inside the namespaces and the bridge this
makes, and every one of them is gone on the way out, even when the test fails.  ``available()`` says whether
this machine lets us make them (root, iproute2), and why not.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import uuid
from dataclasses import dataclass, field
from typing import Iterator

__all__ = ["available", "hosts", "Net", "Host"]

SUBNET = "169.254.77"


def _ip(*args: str, ns: str | None = None, check: bool = True) -> subprocess.CompletedProcess:
    cmd = (["ip", "netns", "exec", ns] if ns else []) + ["ip", *args]
    return subprocess.run(cmd, capture_output=True, text=True, check=check, timeout=30)


def available() -> tuple[bool, str]:
    """(can we make namespaces here, why not)."""
    if shutil.which("ip") is None:
        return False, "no `ip` (iproute2) on this machine"
    if os.geteuid() != 0:
        return False, "making network namespaces needs root"
    name = f"swemu-probe-{uuid.uuid4().hex[:6]}"
    r = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
    if r.returncode != 0:
        return False, f"`ip netns add` refused: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", name], capture_output=True)
    return True, ""


@dataclass
class Host:
    name: str  # the namespace
    ip: str


@dataclass
class Net:
    ip: str  # this (the root) namespace's address on the bridge
    hosts: list[Host] = field(default_factory=list)
    shaped: str = "not shaped"  # the qdisc on each host's link, or why there is none

    def argv(self, i: int, argv: list[str]) -> list[str]:
        """``argv`` run inside host ``i``."""
        return ["ip", "netns", "exec", self.hosts[i].name, *argv]


@contextlib.contextmanager
def hosts(n: int, rate_mbit: float | None = None) -> Iterator[Net]:
    """``n`` namespaces on a bridge with this one, each with its loopback up; ``rate_mbit``: each host's
    link through a token bucket (tbf) of that rate, where the kernel allows (netem is often missing)."""
    tag = uuid.uuid4().hex[:5]
    bridge = f"swbr{tag}"
    made_ns: list[str] = []
    made_links: list[str] = []
    try:
        _ip("link", "add", bridge, "type", "bridge")
        made_links.append(bridge)
        _ip("addr", "add", f"{SUBNET}.1/24", "dev", bridge)
        _ip("link", "set", bridge, "up")
        net = Net(ip=f"{SUBNET}.1")
        for i in range(n):
            ns = f"swemu-{tag}-{i}"
            subprocess.run(["ip", "netns", "add", ns], check=True, capture_output=True, timeout=30)
            made_ns.append(ns)
            outside, inside = f"swv{tag}{i}", f"swp{tag}{i}"
            _ip("link", "add", outside, "type", "veth", "peer", "name", inside)
            made_links.append(outside)
            _ip("link", "set", inside, "netns", ns)
            _ip("link", "set", outside, "master", bridge)
            _ip("link", "set", outside, "up")
            addr = f"{SUBNET}.{10 + i}"
            _ip("addr", "add", f"{addr}/24", "dev", inside, ns=ns)
            _ip("link", "set", inside, "up", ns=ns)
            _ip("link", "set", "lo", "up", ns=ns)
            net.hosts.append(Host(ns, addr))
            if rate_mbit is not None:
                r = subprocess.run(
                    [
                        "ip",
                        "netns",
                        "exec",
                        ns,
                        "tc",
                        "qdisc",
                        "add",
                        "dev",
                        inside,
                        "root",
                        "tbf",
                        "rate",
                        f"{rate_mbit:g}mbit",
                        "burst",
                        "64kb",
                        "latency",
                        "50ms",
                    ],
                    capture_output=True,
                    text=True,
                    timeout=30,
                )
                net.shaped = (
                    f"tbf {rate_mbit:g} Mbit/s on each host's link"
                    if r.returncode == 0
                    else f"no qdisc: `tc qdisc add ... tbf` refused: {r.stderr.strip()}"
                )
        yield net
    finally:
        for ns in made_ns:
            subprocess.run(["ip", "netns", "pids", ns], capture_output=True)  # (a namespace with processes in
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)  # it lingers until they end)
        for link in reversed(made_links):
            subprocess.run(["ip", "link", "del", link], capture_output=True)

"""A swarm link's endpoint in ArduPilot's syntax (SITL's ``--serialN``): serial lines, TCP, UDP.

    parse_endpoint("serial:/dev/ttyUSB0:57600")   -> Endpoint(kind="serial", device=..., baud=57600)
    parse_endpoint("tcp:5762:wait")               -> a TCP server on 127.0.0.1:5762, waiting for its peer
    parse_endpoint("tcp:0.0.0.0:5762")            -> the same on every interface (said out loud)
    parse_endpoint("tcpclient:192.0.2.10:9200")   -> a TCP client (a modem's socket)
    parse_endpoint("udpclient:127.0.0.1:14700")   -> UDP to HOST:PORT (today's swarm link)
    parse_endpoint("udpin:127.0.0.1:14570")       -> UDP received on HOST:PORT, answered to its sender
                                                     (where SITL's ``udpclient:`` port sends)

``free_port()`` is a TCP port free on loopback now (for a router or a server this process starts).
``parse_udp_endpoint`` reads the older UDP form of a ground station's or a router's address
(``udpout:HOST:PORT``, ``udpin:HOST:PORT`` or ``HOST:PORT``).  ``uart:`` is read as ``serial:`` (ArduPilot's name).  A TCP server binds loopback unless given a host: a
port that listens is something an outsider can send to.  ValueError names what is wrong and what is valid.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass

__all__ = ["Endpoint", "parse_endpoint", "parse_udp_endpoint", "free_port", "KINDS", "BAUD_MIN", "BAUD_MAX"]

KINDS = ("serial", "tcp", "tcpclient", "udpclient", "udpin")
BAUD_MIN, BAUD_MAX = 300, 4_000_000
_FORMS = (
    "serial:DEVICE:BAUD (e.g. serial:/dev/ttyUSB0:57600), tcp:[HOST:]PORT[:wait], tcpclient:HOST:PORT, "
    "udpclient:HOST:PORT, udpin:HOST:PORT"
)


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (the kernel's pick; free until someone else takes it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass(frozen=True)
class Endpoint:
    """Where a swarm link's bytes go: a serial device at a baud rate, or a TCP/UDP address."""

    kind: str
    device: str | None = None
    baud: int | None = None
    host: str | None = None
    port: int | None = None
    wait: bool = False  # tcp server: hold the vehicle's start until its peer connects

    def addr(self) -> tuple[str, int]:
        """(host, port) of a TCP or UDP endpoint."""
        if self.host is None or self.port is None:
            raise ValueError(f"{self}: not a network endpoint")
        return self.host, self.port

    def serial(self) -> tuple[str, int]:
        """(device, baud) of a serial endpoint."""
        if self.device is None or self.baud is None:
            raise ValueError(f"{self}: not a serial endpoint")
        return self.device, self.baud

    @property
    def stream(self) -> bool:
        """A byte stream (frames found by FrameStream), not one frame a datagram."""
        return self.kind in ("serial", "tcp", "tcpclient")

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}" + (":wait" if self.wait else "")


def _port(text: str, value: str) -> int:
    if not text.isdigit() or not 1 <= int(text) <= 65535:
        raise ValueError(f"{value!r}: {text!r} is not a port (1-65535); valid: {_FORMS}")
    return int(text)


def _host(text: str, value: str) -> str:
    try:
        socket.inet_aton(text)
    except OSError:
        raise ValueError(f"{value!r}: {text!r} is not an IPv4 address; valid: {_FORMS}") from None
    if text.count(".") != 3:
        raise ValueError(f"{value!r}: {text!r} is not a dotted IPv4 address; valid: {_FORMS}")
    return text


def parse_endpoint(value: str) -> Endpoint:
    """An Endpoint from ArduPilot's syntax (see the module docstring); ValueError if it is none."""
    if not isinstance(value, str) or ":" not in value:
        raise ValueError(f"{value!r} is not an endpoint; valid: {_FORMS}")
    kind, _, rest = value.partition(":")
    kind = "serial" if kind == "uart" else kind
    if kind not in KINDS:
        raise ValueError(f"{value!r}: {kind!r} is not a kind of endpoint; valid: {_FORMS}")
    parts = rest.split(":")
    if kind == "serial":
        if len(parts) != 2 or not parts[0]:
            raise ValueError(f"{value!r}: a serial endpoint is serial:DEVICE:BAUD, e.g. serial:/dev/ttyUSB0:57600")
        device, baud = parts
        if not device.startswith("/"):
            raise ValueError(f"{value!r}: {device!r} is not a device path; give it whole, e.g. /dev/ttyUSB0")
        if not baud.isdigit() or not BAUD_MIN <= int(baud) <= BAUD_MAX:
            raise ValueError(f"{value!r}: {baud!r} is not a baud rate ({BAUD_MIN}-{BAUD_MAX:,}, e.g. 57600)")
        return Endpoint("serial", device=device, baud=int(baud))
    wait = False
    if kind == "tcp":
        if parts and parts[-1] == "wait":
            wait, parts = True, parts[:-1]
        if len(parts) == 1:
            return Endpoint("tcp", host="127.0.0.1", port=_port(parts[0], value), wait=wait)
    if len(parts) != 2:
        raise ValueError(
            f"{value!r}: a {kind} endpoint is {kind}:HOST:PORT"
            + ("[:wait]" if kind == "tcp" else "")
            + f"; valid: {_FORMS}"
        )
    return Endpoint(kind, host=_host(parts[0], value), port=_port(parts[1], value), wait=wait)


def parse_udp_endpoint(value: str) -> tuple[str, str, int]:
    """'udpout:HOST:PORT', 'udpin:HOST:PORT' or 'HOST:PORT' (udpout) as (mode, host, port); ValueError if not."""
    mode, _, rest = value.partition(":") if value.startswith(("udpout:", "udpin:")) else ("udpout", "", value)
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(
            f"{value!r} is not a UDP endpoint; valid: udpout:HOST:PORT (or HOST:PORT), e.g. udpout:127.0.0.1:14550"
        )
    try:
        socket.inet_aton(host)
    except OSError:
        raise ValueError(f"{value!r}: {host!r} is not an IPv4 address") from None
    return mode, host, int(port)

"""What every section of a scenario is made of: a frozen, keyword-only struct that refuses unknown keys,
and the annotated number types that carry each key's help and bounds (spec.py and faultspec.py)."""

from typing import Annotated, Any, Union

import msgspec
from msgspec import Meta

__all__ = [
    "Section",
    "num",
    "integer",
    "opt",
    "require",
    "Vec3",
    "Probability",
    "Ipv4",
    "HostPort",
    "IP_RE",
    "check_address",
]


class Section(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A mapping of a scenario: frozen, keyword-only, unknown keys refused."""


def num(help: str, **bounds) -> Any:
    return Annotated[float, Meta(description=help, **bounds)]


def integer(help: str, **bounds) -> Any:
    return Annotated[int, Meta(description=help, **bounds)]


def opt(help: str, **bounds) -> Any:
    return Union[Annotated[float, Meta(description=help, **bounds)], None]


Vec3 = Annotated[tuple[float, float, float], Meta(description="[x, y, z] or [roll, pitch, yaw]")]
Probability = Annotated[float, Meta(ge=0.0, le=1.0)]


def require(cond: bool, key: str, message: str) -> None:
    """A rule local to a section, broken at ``key`` (the error then points at that key)."""
    if not cond:
        raise ValueError(f"{key}: {message}")


# Addresses, declared once for every section that takes one (mavlink.*, link.external.*): the pattern
# for the schema and a first check, then ``check_address`` for what a pattern cannot say (octets, ports).
IP_RE = r"\d{1,3}\.\d{1,3}\.\d{1,3}\.\d{1,3}"
Ipv4 = Annotated[str, Meta(pattern=f"^{IP_RE}$", description="an IPv4 address")]
HostPort = Annotated[str, Meta(pattern=f"^{IP_RE}:\\d{{1,5}}$", description="HOST:PORT, an IPv4 host and a port")]


def check_address(key: str, value: str | None) -> None:
    """``value`` (an IPv4 address, HOST:PORT or udpout:HOST:PORT) has octets 0-255 and a port 1-65535."""
    if not value or value == "none":
        return
    text = value.removeprefix("udpout:")
    host, sep, port = text.rpartition(":") if ":" in text else (text, "", "1")
    ok = all(0 <= int(b) <= 255 for b in host.split(".")) and 1 <= int(port) <= 65535
    require(ok, key, f"{value!r} is not an IPv4 address{' and port 1-65535' if sep else ''}")

"""``link.external``: a comms stack under test carries the frames (docs/comms-stack.md);
declared as spec.py's sections are, which imports this module."""

from __future__ import annotations

from typing import Annotated, Union

from msgspec import Meta

from link.endpoint import parse_udp_endpoint
from swarm_emu.scenario._base import HostPort, Ipv4, Section as _Section, check_address, require as _require

__all__ = ["External"]


class External(_Section):
    """A comms stack under test carries the frames; the link model steps aside (docs/comms-stack.md).  Each vehicle hands its frames to the stack at ``send_to`` (one endpoint for all) or at
    host:send_to_base_port + its id, and takes what the stack delivers to its own port of the MAVLink
    plan (mavlink.base_port + id) as received."""

    zenoh: Annotated[
        bool,
        Meta(
            description=(
                "the Zenoh form: vehicle i puts its frames on swarm/<run>/<i>/tx and takes what the stack puts on "
                "swarm/<run>/<i>/rx (transport: zenoh; the stack connects with the run's external credentials)"
            )
        ),
    ] = False
    send_to: Union[HostPort, None] = None
    send_to_base_port: Union[
        Annotated[
            int,
            Meta(
                ge=1024,
                le=65000,
                description=("vehicle i hands its frames to host:send_to_base_port + i (a stack endpoint per vehicle)"),
            ),
        ],
        None,
    ] = None
    host: Annotated[Ipv4, Meta(description="the host of send_to_base_port")] = "127.0.0.1"
    truth_to: Union[HostPort, None] = None  # the truth feed as MAVLink: each vehicle's true ODOMETRY, every step
    swarm_link: Annotated[
        bool,
        Meta(
            description=(
                "the stream form: the stack is on the far end of each vehicle's mavlink.swarm_link (a radio network, a "
                "modem), and takes and delivers the frames there"
            )
        ),
    ] = False

    def __post_init__(self) -> None:
        given = [self.zenoh, self.send_to is not None, self.send_to_base_port is not None, self.swarm_link]
        _require(
            sum(given) == 1,
            "send_to",
            "give send_to (one endpoint, HOST:PORT), send_to_base_port (one per "
            "vehicle), zenoh: true or swarm_link: true, one of them",
        )
        for key in ("send_to", "truth_to", "host"):  # (the octets and ports a pattern cannot check)
            check_address(key, getattr(self, key))

    def addr_of(self, vid: int) -> "tuple[str, int]":
        """Where vehicle ``vid`` hands its frames."""
        if self.send_to is not None:
            _, host, port = parse_udp_endpoint(self.send_to)
            return host, port
        if self.send_to_base_port is None:
            raise ValueError("the stack takes its frames on Zenoh or a swarm link: no UDP address to hand them to")
        return self.host, self.send_to_base_port + vid

    @property
    def truth_addr(self) -> "tuple[str, int] | None":
        if self.truth_to is None:
            return None
        _, host, port = parse_udp_endpoint(self.truth_to)
        return host, port

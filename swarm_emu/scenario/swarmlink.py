"""Links to hardware, declared as spec.py's sections are (spec.py imports them): ``mavlink.swarm_link``
(each vehicle's swarm link on a byte stream) and ``vehicles.external`` (a real vehicle as a member of
the formation); each endpoint filled in and parsed (docs/hardware.md).

    radio_dir(run)         the folder where ``swarm-emu radio`` names its ports for run ``run``:
                           $XDG_RUNTIME_DIR/swarm-emu/radio/<run> (else /tmp/swarm-emu-<uid>/radio/<run>),
                           the ``{radio}`` of an endpoint
    fill(template, vid)    the placeholders {id}, {N+id} and {radio} replaced
    endpoint_of(sc, vid)   vehicle ``vid``'s Endpoint; ValueError saying what is wrong
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Annotated, Literal, Union

from msgspec import Meta

from link.endpoint import Endpoint, parse_endpoint
from swarm_emu.scenario._base import Section, integer, opt

__all__ = ["SwarmLink", "ExternalVehicle", "MEMBER_KINDS", "radio_dir", "fill", "endpoint_of", "STREAM_KINDS"]

STREAM_KINDS = ("serial", "tcp", "tcpclient")
MEMBER_KINDS = ("serial", "tcp", "tcpclient", "udpin")  # where a real vehicle's MAVLink can come from
_PLACEHOLDER = re.compile(r"\{([^{}]*)\}")
_PLUS_ID = re.compile(r"^\s*(\d{1,5})\s*\+\s*id\s*$")


ENDPOINT_HELP = (
    "ArduPilot's syntax: serial:DEVICE:BAUD, tcp:[HOST:]PORT[:wait], tcpclient:HOST:PORT; {id} is the "
    "vehicle's id, {N+id} N plus it (a port), {radio} the folder of `swarm-emu radio`'s ports"
)


class SwarmLink(Section):
    """Each vehicle's swarm link on a byte stream instead of UDP (link/stream_transport.py): a serial
    radio, a TCP modem or router.  Frames are paced to the line (link/pacing.py); a ground station
    stays on the vehicle's UDP port."""

    endpoint: Union[Annotated[str, Meta(description="every vehicle's endpoint, " + ENDPOINT_HELP)], None] = None
    endpoints: Annotated[
        dict[str, str], Meta(description=("a vehicle's own endpoint, by id (over endpoint); " + ENDPOINT_HELP))
    ] = {}
    tx_rate_hz: opt("frames written to the line per second at most; null: whenever the line is idle", gt=0.0) = None
    queue_frames: integer("frames waiting for the line; a full queue drops its oldest, counted", ge=1, le=1000) = 4
    line_bytes_per_s: opt(
        "what the line carries (a modem's rate); null: a serial line's baud / 10, a TCP "
        "stream unpaced (held back by the socket only)",
        gt=0.0,
    ) = None
    radio_status: Annotated[
        bool,
        Meta(description=("back off as ArduPilot does when the radio reports RADIO_STATUS with a low free buffer")),
    ] = True

    def template(self, vid: int) -> "str | None":
        """Vehicle ``vid``'s endpoint as written (placeholders not yet filled)."""
        return self.endpoints.get(str(vid), self.endpoint)


class ExternalVehicle(Section):
    """A real vehicle (an autopilot, ArduPilot SITL, an AUV's companion computer) as a member of the
    formation: swarm-emu runs no law for it.  Its state comes from its MAVLink; the swarm's states go
    to it through the link model, as to any member (swarm_emu/up/member.py)."""

    id: integer("its vehicle id in the formation (its H_i is the formation's for that id)", ge=1, le=250)
    endpoint: Annotated[
        str,
        Meta(
            description=(
                "where its MAVLink comes from: udpin:HOST:PORT (it sends there, e.g. SITL's udpclient:), tcp:[HOST:]PORT "
                "(it connects), tcpclient:HOST:PORT (SITL's tcp:5760), serial:DEVICE:BAUD"
            )
        ),
    ]
    state: Annotated[
        Literal["odometry", "local_position_ned"],
        Meta(description=("what gives its state: ODOMETRY (body velocities), or LOCAL_POSITION_NED with ATTITUDE")),
    ] = "odometry"
    sysid: Union[Annotated[int, Meta(ge=1, le=255, description="the sysid it sends with; default its id")], None] = None
    silent_after_s: opt(
        "no state for this long is a blackout: it sends nothing to the swarm until it is back", gt=0.0
    ) = None

    @property
    def mav_sysid(self) -> int:
        return self.id if self.sysid is None else self.sysid

    @property
    def silence_s(self) -> float:
        return 1.0 if self.silent_after_s is None else self.silent_after_s


def radio_dir(run: str) -> Path:
    base = os.environ.get("XDG_RUNTIME_DIR")
    root = Path(base) / "swarm-emu" if base and Path(base).is_dir() else Path(f"/tmp/swarm-emu-{os.getuid()}")
    return root / "radio" / run


def fill(template: str, vid: int, run: str) -> str:
    def one(m: re.Match) -> str:
        inner = m.group(1)
        if inner.strip() == "id":
            return str(vid)
        if inner.strip() == "radio":
            return str(radio_dir(run))
        plus = _PLUS_ID.match(inner)
        if plus:
            return str(int(plus.group(1)) + vid)
        raise ValueError(f"{{{inner}}} is not a placeholder; valid: {{id}}, {{N+id}} (e.g. {{5760+id}}), {{radio}}")

    return _PLACEHOLDER.sub(one, template)


def endpoint_of(sc, vid: int) -> Endpoint:
    """Vehicle ``vid``'s swarm-link endpoint (``sc.mavlink.swarm_link`` must be set)."""
    sl = sc.mavlink.swarm_link
    template = sl.template(vid)
    if template is None:
        raise ValueError(
            f"vehicle {vid} has no endpoint: give swarm_link.endpoint (every vehicle's) or swarm_link.endpoints[{vid}]"
        )
    ep = parse_endpoint(fill(template, vid, sc.name))
    if ep.kind not in STREAM_KINDS:
        raise ValueError(
            f"{template!r}: a swarm link is a byte stream ({', '.join(STREAM_KINDS)}); UDP is the "
            "default swarm link (leave swarm_link out)"
        )
    return ep

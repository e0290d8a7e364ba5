"""Checks of a scenario's members that need the whole of it: the real vehicles among the formation's
(``vehicles.external``) and where each vehicle runs across hosts (``placement``).

    check_members(sc, src)     each real vehicle is one of the formation's, once, on an endpoint it can
                               come from, in real time
    check_placement(sc, src)   each placed vehicle is one of the formation's, on one host
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from swarm_emu.scenario.spec import Scenario
    from swarm_emu.scenario.yamlsrc import Source

__all__ = ["check_members", "check_placement"]


def check_members(sc: Scenario, src: Source) -> None:
    """Each real vehicle (vehicles.external) is one of the formation's, once, on an endpoint it can come
    from, in real time (a real vehicle keeps no lockstep)."""
    from link.endpoint import parse_endpoint
    from swarm_emu.scenario.swarmlink import MEMBER_KINDS, fill

    seen: set[int] = set()
    for i, m in enumerate(sc.vehicles.external):
        at = ("vehicles", "external", i)
        if m.id > sc.count:
            raise src.bad(at + ("id",), m.id, "is not a vehicle id of the formation", valid=f"1..{sc.count}")
        if m.id in seen:
            raise src.bad(at + ("id",), m.id, "is named twice in vehicles.external")
        seen.add(m.id)
        try:
            ep = parse_endpoint(fill(m.endpoint, m.id, sc.name))
        except ValueError as e:
            raise src.bad(at + ("endpoint",), m.endpoint, str(e)) from None
        if ep.kind not in MEMBER_KINDS:
            raise src.bad(
                at + ("endpoint",),
                m.endpoint,
                "is not where a vehicle's MAVLink can come from",
                valid=", ".join(MEMBER_KINDS),
            )
        if sc.clock != "realtime":
            raise src.bad(
                at,
                "...",
                "needs clock: realtime (a real vehicle keeps its own time: it cannot wait for the swarm's lockstep)",
            )


HOST_NAME = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def check_placement(sc: Scenario, src: Source) -> None:
    """``placement``: each host a name, each with a list of the formation's vehicle ids, and no vehicle on
    two hosts."""
    seen: dict[int, str] = {}
    for host, ids in sc.placement.items():
        if not HOST_NAME.match(str(host)):
            raise src.bad(
                ("placement",), host, "is not a host name", valid="1-64 of A-Z a-z 0-9 _ - (a worker's --name)"
            )
        if not isinstance(ids, list) or not ids:
            raise src.bad(("placement", host), ids, "must be a list of the vehicle ids this host runs, e.g. [1, 2, 3]")
        for i, v in enumerate(ids):
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= sc.count:
                raise src.bad(("placement", host, i), v, "is not a vehicle id of the formation", valid=f"1..{sc.count}")
            if v in seen:
                raise src.bad(("placement", host, i), v, f"is placed on {seen[v]} already: a vehicle runs on one host")
            seen[v] = host

"""A scenario turned into vehicle configurations: the one place both ``sim`` and ``up`` take them from.

    node_config(sc, vid, clock)   the NodeConfig of one vehicle (the simulator builds one per vehicle
                                  on its node path; every vehicle process builds its own)
    child_config(...)             what the orchestrator hands a vehicle process (JSON): the resolved
                                  scenario itself, its id, clock, endpoint, folder and initial state
    from_child_config(c)          the child's side: the same Scenario and NodeConfig back

The child parses the resolved scenario with the same declaration, so a vehicle process and the
simulator cannot disagree on a default.  Initial states travel as repr floats (JSON round-trips
them exactly).  The clock and run name travel once, inside the scenario.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from swarm_emu.scenario.load import parse_scenario, scenario_to_dict
from swarm_emu.scenario.spec import Clock, Scenario

if TYPE_CHECKING:  # vehicle.node loads the compiled kernels: the orchestrator, which needs none, never imports it
    from vehicle.node import NodeConfig

__all__ = ["node_config", "child_config", "from_child_config", "vehicle_faults", "SIM"]

SIM = "sim"  # the simulator's information pattern: lockstep, without processes


def node_config(sc: Scenario, vid: int, clock: Clock | str = SIM, link_path: str = "auto") -> NodeConfig:
    """The NodeConfig of vehicle ``vid``; ``clock`` (SIM, lockstep or realtime) sets the default staleness."""
    from vehicle.codec import GeoOrigin
    from vehicle.node import NodeConfig

    H, o = sc.offsets, sc.mavlink.origin
    return NodeConfig(
        vid=vid,
        h_s=sc.h_s,
        steps=sc.steps,
        offsets_m={i + 1: tuple(float(x) for x in H[i]) for i in range(sc.count)},
        gains=sc.gains,
        limits=sc.core_limits,
        link=_node_link(sc),
        stale_s=sc.stale_s(clock),
        tx_every=sc.tx_every,
        link_path=link_path,
        origin=GeoOrigin(o.lat_deg, o.lon_deg, o.alt_m),
        schedule=tuple((int(round(p.at_s * sc.rate_hz)), p.name, p.value) for p in sc.parameters if p.vehicle == vid),
        faults=vehicle_faults(sc, vid),
    )


def _node_link(sc: Scenario):
    """The link as a vehicle applies it: the scenario's; with link.external a perfect one of unlimited range
    (the stack under test decides every frame's fate; range_m is only checked against), faults kept."""
    spec = sc.link_spec
    if sc.link.external is None:
        return spec
    from link.model import LinkParams, LinkSpec

    return LinkSpec(default=LinkParams(), seed=spec.seed, faults=spec.faults)


def vehicle_faults(sc: Scenario, vid: int) -> tuple:
    """The vehicle faults of the scenario that target ``vid``, as the node takes them: (k0, k1, kind, value)."""
    from swarm_emu.scenario.faultspec import VEHICLE_FAULTS
    from swarm_emu.scenario.linkspec import fault_steps

    out = []
    f: Any
    for f in sc.faults:  # (each kind's own fields, looked at by kind)
        kind = f.__struct_config__.tag
        if kind in VEHICLE_FAULTS and vid in f.vehicles:
            k0, k1 = fault_steps(f, sc.h_s, sc.duration_s)
            value = f.fraction if kind == "thruster" else tuple(f.bias_m) if kind == "wrong" else None  # (stuck: none)
            out.append((k0, k1, kind, value))
    return tuple(out)


def child_config(
    sc: Scenario,
    vid: int,
    eta0: np.ndarray,
    eta_dot0: np.ndarray,
    *,
    endpoint: str,
    folder: str,
    join: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The JSON configuration of vehicle ``vid``'s process.  Its run name and clock are the scenario's
    and travel only in it: nothing beside it can disagree.  ``join``: a new process of a killed vehicle
    (vehicle.loop.VehicleLoop's ``join``), with ``eta0``/``eta_dot0`` the state it starts from."""
    return {
        "vid": vid,
        "endpoint": endpoint,
        "folder": folder,
        "scenario": scenario_to_dict(sc),
        "eta0": [float(x) for x in eta0],
        "eta_dot0": [float(x) for x in eta_dot0],
        **({"join": join} if join is not None else {}),
    }


def from_child_config(c: dict[str, Any]) -> tuple[Scenario, NodeConfig]:
    sc = parse_scenario(c["scenario"])
    return sc, node_config(sc, int(c["vid"]), sc.clock)

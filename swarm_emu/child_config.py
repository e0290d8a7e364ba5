"""What the orchestrator tells a vehicle process: the JSON config of one child.

The child gets the resolved scenario itself (``scenario_to_dict``) and parses
it with the same validator, so a vehicle process and the simulator build
their NodeConfig by one function, ``node_config``.  Initial states travel as
repr floats (JSON round-trips them exactly).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from swarm_emu.scenario import Scenario, parse_scenario, scenario_to_dict
from vehicle.node import NodeConfig

__all__ = ["node_config", "child_config", "from_child_config"]


def node_config(sc: Scenario, vid: int, clock: str = "sim", fast_ideal_link: bool = True) -> NodeConfig:
    """The NodeConfig of vehicle ``vid``; ``clock`` (sim, lockstep or realtime) sets the default staleness."""
    H = sc.offsets
    return NodeConfig(vid=vid, h_s=sc.h_s, steps=sc.steps,
                      offsets_m={i + 1: tuple(float(x) for x in H[i]) for i in range(sc.count)},
                      gains=sc.gains, limits=sc.limits.to_limits(), link=sc.link, stale_s=sc.stale_s(clock),
                      tx_every=sc.tx_every, fast_ideal_link=fast_ideal_link)


def child_config(sc: Scenario, vid: int, eta0: np.ndarray, eta_dot0: np.ndarray, *, run: str, endpoint: str,
                 clock: str, folder: str) -> dict[str, Any]:
    return {"vid": vid, "run": run, "endpoint": endpoint, "clock": clock, "folder": folder,
            "scenario": scenario_to_dict(sc), "eta0": [float(x) for x in eta0],
            "eta_dot0": [float(x) for x in eta_dot0]}


def from_child_config(c: dict[str, Any]) -> tuple[Scenario, NodeConfig]:
    sc = parse_scenario(c["scenario"])
    return sc, node_config(sc, int(c["vid"]), c["clock"])

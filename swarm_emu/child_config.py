"""What the orchestrator tells a vehicle process, and back: the JSON config of one child.

``child_config`` serialises everything a vehicle needs (floats in repr form,
so they cross exactly); ``node_config`` rebuilds the vehicle's NodeConfig from
a scenario, the same way for the in-memory tests and for a real process.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from swarm_emu.scenario import Scenario
from vehicle.consensus import Gains
from vehicle.dynamics import Limits
from vehicle.node import NodeConfig

__all__ = ["node_config", "child_config", "node_config_from_json"]


def node_config(sc: Scenario, vid: int) -> NodeConfig:
    H = sc.offsets
    return NodeConfig(vid=vid, h_s=sc.h_s, steps=sc.steps,
                      offsets_m={i + 1: tuple(float(x) for x in H[i]) for i in range(sc.count)},
                      gains=sc.gains, limits=sc.limits.to_limits(), range_m=sc.link.range_m)


def _f(x: float) -> Any:
    return x if math.isfinite(x) else ("inf" if x > 0 else "-inf")


def _unf(x: Any) -> float:
    return float(x)


def child_config(sc: Scenario, vid: int, eta0: np.ndarray, eta_dot0: np.ndarray, *, run: str, endpoint: str,
                 clock: str, folder: str) -> dict[str, Any]:
    nc = node_config(sc, vid)
    lim = nc.limits
    return {
        "vid": vid, "run": run, "endpoint": endpoint, "clock": clock, "folder": folder,
        "h_s": nc.h_s, "steps": nc.steps, "rate_hz": sc.rate_hz,
        "offsets_m": {str(k): list(v) for k, v in nc.offsets_m.items()},
        "gains": {"a": nc.gains.a, "b": nc.gains.b, "chi_x": nc.gains.chi_x, "chi_v": nc.gains.chi_v},
        "limits": {"max_speed_mps": _f(lim.max_speed_mps), "max_rate_rad_s": _f(lim.max_rate_rad_s),
                   "max_accel_mps2": _f(lim.max_accel_mps2), "max_pitch_rad": lim.max_pitch_rad},
        "range_m": _f(nc.range_m), "stale_s": nc.stale_s,
        "eta0": [float(x) for x in eta0], "eta_dot0": [float(x) for x in eta_dot0],
    }


def node_config_from_json(c: dict[str, Any]) -> NodeConfig:
    lim = c["limits"]
    return NodeConfig(
        vid=int(c["vid"]), h_s=float(c["h_s"]), steps=int(c["steps"]),
        offsets_m={int(k): tuple(float(x) for x in v) for k, v in c["offsets_m"].items()},
        gains=Gains(**{k: float(v) for k, v in c["gains"].items()}),
        limits=Limits(**{k: _unf(v) for k, v in lim.items()}),
        range_m=_unf(c["range_m"]), stale_s=float(c["stale_s"]),
    )

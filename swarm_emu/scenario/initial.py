"""Initial states of a scenario's vehicles, drawn from its seed, so the simulator and every vehicle
process start from the same numbers."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from swarm_emu.errors import ScenarioError
from swarm_emu.scenario.spec import Scenario

__all__ = ["initial_states", "MAX_DRAWS"]

MAX_DRAWS = 1000  # box draws tried before the box is declared unable to give a connected swarm


def initial_states(sc: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """(eta0, eta_dot0), each (N, 6) (NED m, rad; inertial m/s, rad/s), from the scenario.

    A box draw is repeated (same seed stream) until the graph at the default link.range_m is
    connected, up to MAX_DRAWS draws; ScenarioError if it never is.
    """
    n = sc.count
    ini = sc.vehicles.initial
    if isinstance(ini, list):
        eta = np.array([[*s.position_m, *np.radians(s.attitude_deg)] for s in ini], dtype=float)
        eta_dot = np.array([[*s.velocity_mps, *np.radians(s.rate_dps)] for s in ini], dtype=float)
        return eta, eta_dot
    from swarm_emu.scenario.topology import range_edges, weak_components  # compiled kernels: not for validate

    # Connected at the default range, the pairs left out: they state the experiment (a vehicle cut
    # off on purpose), not the deployment, and a run with and without them starts from the same draw.
    nominal = replace(sc.link_spec, overrides=())
    rng = np.random.default_rng([sc.seed, 0x1A17])
    lo, hi = np.array(ini.box_m[0]), np.array(ini.box_m[1])
    for _ in range(MAX_DRAWS):
        pos = rng.uniform(lo, hi, size=(n, 3))
        if weak_components(n, *range_edges(pos, nominal, sc.ids)) == 1:
            break
    else:
        raise ScenarioError(
            sc.source,
            ("vehicles", "initial", "box_m"),
            f"{MAX_DRAWS} draws of {n} vehicles in this box never gave a connected graph at "
            f"link.range_m {sc.link.range_m:g}; shrink the box or raise the range",
            value=[lo.tolist(), hi.tolist()],
            has_value=True,
        )
    att = np.radians(ini.attitude_deg) * rng.uniform(-1, 1, size=(n, 3))
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    vel = ini.speed_mps * direction
    rate = np.radians(ini.rate_dps) * rng.uniform(-1, 1, size=(n, 3))
    return np.column_stack([pos, att]), np.column_stack([vel, rate])

"""A swarm for timing: ``lattice_scenario(n)``, n vehicles on a jittered cubic lattice near their formation
(``bench sim``, ``bench mcap`` and the simulator's large-N tests use it)."""

from __future__ import annotations

import math

import numpy as np

from swarm_emu.scenario import Scenario, parse_scenario

__all__ = ["lattice_scenario"]


def lattice_scenario(
    n: int,
    *,
    spacing_m: float = 25.0,
    range_m: float = 30.0,
    jitter_m: float = 2.0,
    seed: int = 1,
    duration_s: float = 2.0,
) -> Scenario:
    """n vehicles on a jittered cubic lattice (about 6 neighbours each at these defaults),
    already near their formation (H = the lattice), so the degree stays put while timing."""
    side = math.ceil(n ** (1 / 3))
    k = np.arange(n)
    grid = np.column_stack([k % side, (k // side) % side, k // (side * side)]) * spacing_m
    rng = np.random.default_rng(seed)
    pos = grid + rng.uniform(-jitter_m, jitter_m, size=grid.shape)
    vel = rng.normal(scale=0.3, size=(n, 3))
    return parse_scenario(
        {
            "name": f"lattice{n}",
            "duration_s": duration_s,
            "rate_hz": 50.0,
            "seed": seed,
            "vehicles": {
                "count": n,
                "initial": [{"position_m": p, "velocity_mps": v} for p, v in zip(pos.tolist(), vel.tolist())],
            },
            "formation": {"offsets_m": grid.astype(float).tolist()},
            "link": {"range_m": range_m},
        }
    )

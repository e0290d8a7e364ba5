"""The in-process simulator: every vehicle of a scenario in this process.

    engine   simulate(sc): the vectorised path over an ideal link, the node path (real MAVLink frames
             over the in-memory bus, the vehicles' own link model) otherwise
    runner   run_sim(sc): a simulation from start to a complete run folder
    commands the command line of `swarm-emu sim`

Imports nothing of ``swarm_emu.up``: what both need is in ``scenario`` and ``results``.
"""

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from swarm_emu.sim.engine import SimResult, simulate

__all__ = ["simulate", "SimResult"]


def __getattr__(name: str) -> Any:
    """``simulate`` and ``SimResult`` on first use: the engine imports the compiled kernels (numba, about
    0.3 s), which the command line does not need to show its help or register `sim`."""
    if name in __all__:
        from swarm_emu.sim import engine

        return getattr(engine, name)
    raise AttributeError(f"module 'swarm_emu.sim' has no attribute {name!r}")

"""The in-process simulator: every vehicle of a scenario in this process.

    engine   simulate(sc): the vectorised path over an ideal link, the node path (real MAVLink frames
             over the in-memory bus, the vehicles' own link model) otherwise
    runner   run_sim(sc): a simulation from start to a complete run folder
    commands the command line of `swarm-emu sim`

Imports nothing of ``swarm_emu.up``: what both need is in ``scenario`` and ``results``.
"""

from swarm_emu.sim.engine import SimResult, simulate

__all__ = ["simulate", "SimResult"]

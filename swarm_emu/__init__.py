"""swarm-emu: a MAVLink-speaking emulator of a swarm of AUVs.

The composition root: scenarios, the in-process simulator, the orchestrator
(``up``: ``orchestrator``, its fork server ``zygote`` / ``spawner`` and CPU
``placement``), clocks, recording, metrics, plots and the CLI.  The only
package that reads YAML or argv or spawns processes.
"""

__version__ = "0.1.0"

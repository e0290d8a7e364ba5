"""swarm-emu: a MAVLink-speaking emulator of a swarm of AUVs.

The composition root: scenarios, the in-process simulator, the orchestrator
(``up``: ``orchestrator``, its fork server ``zygote`` / ``spawner`` and CPU
``placement``), clocks, recording, metrics, plots and the CLI.  The only
package that reads YAML or argv or spawns processes.

    cli        the command line (``__main__`` runs it: `up` starts its fork server first); campaign's commands mount under it
    errors     the exception tree and exit codes
    files      bounded reads of every file a user hands a command
    scenario   the one declaration of a scenario, YAML in and out
    sim        the in-process simulator and run_sim
    up         one OS process per vehicle (see its package)
    campaign   sweeps of a scenario on Dask (docs/campaigns.md)
    stack      a comms stack in the loop, its measurement, swarm-emu channel, fit-link
    results    the run folder, metrics, link statistics, figures, JUnit
    bench      the benchmarks

The design: docs/architecture.md.
"""

__version__ = "0.1.0"


def code_version() -> str:
    """swarm-emu's version and a hash of its code (swarm_emu, vehicle, link) as it is on disk: a campaign's
    rows of two codes differ, and a host whose worker runs other code is refused."""
    import hashlib
    from pathlib import Path

    h = hashlib.sha256()
    root = Path(__file__).resolve().parents[1]
    for pkg in ("swarm_emu", "vehicle", "link"):
        for f in sorted((root / pkg).rglob("*.py")):
            h.update(f.relative_to(root).as_posix().encode())
            h.update(f.read_bytes())
    return f"{__version__}+{h.hexdigest()[:10]}"

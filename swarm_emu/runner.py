"""``run_sim``: a scenario run in this process, from start to a complete run folder."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from swarm_emu.junit import write_junit
from swarm_emu.progress import Progress
from swarm_emu.report import finish_run, format_summary
from swarm_emu.runfolder import RunFolder, default_run_dir
from swarm_emu.scenario import Scenario, scenario_to_dict
from swarm_emu.sim import simulate

__all__ = ["run_sim"]


def run_sim(sc: Scenario, *, out: str | Path | None = None, quiet: bool = False, plots: bool = True,
            junit: str | Path | None = None) -> dict[str, Any]:
    """Simulate ``sc``, write its run folder, return the summary."""
    path = Path(out) if out else default_run_dir(sc.name)
    prog = Progress(f"sim {sc.name}", quiet=quiet)
    with RunFolder(path) as folder:
        folder.write_scenario(scenario_to_dict(sc))
        folder.event("run_start", mode="sim", scenario=sc.name, vehicles=sc.count, seed=sc.seed)
        t0 = time.perf_counter()
        res = simulate(sc, progress=prog)
        wall = time.perf_counter() - t0
        ids = list(range(1, sc.count + 1))
        summary = finish_run(folder, sc, res.t, ids, res.eta, res.eta_dot, res.connectivity(),
                             extra={"mode": "sim", "wall_time_s": wall, "seed": sc.seed}, figures=plots)
    if junit:
        write_junit(junit, summary, sc.name)
    if not quiet:
        print(format_summary(summary, str(path)))
    return summary

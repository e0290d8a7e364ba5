"""``run_sim``: a scenario run in this process, from start to a complete run folder."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from swarm_emu.errors import InputError
from swarm_emu.results.close import close_run
from swarm_emu.results.interrupt import Interrupt
from swarm_emu.results.linkstats import DecisionLog
from swarm_emu.results.metrics import summarize
from swarm_emu.results.progress import Progress
from swarm_emu.results.runfolder import FOLDER_MODE, RunFolder, default_run_dir, scenario_folders
from swarm_emu.scenario import Scenario, with_overrides
from swarm_emu.sim.engine import simulate, simulate_batch

__all__ = ["run_sim", "sim_summary", "sim_summaries", "perfect_link_baseline"]


def perfect_link_baseline(sc: Scenario) -> dict[str, Any]:
    """The same scenario over an ideal link with the same per-pair ranges, for comparison: how much later
    it converged."""
    link = sc.link
    perfect = {
        "range_m": link.range_m,
        "pairs": [{"src": p.src, "dst": p.dst, "range_m": p.range_m} for p in link.pairs if p.range_m is not None],
    }
    ideal = with_overrides(sc, "the perfect-link baseline", link=perfect)
    r = simulate(ideal)
    s = summarize(ideal, r.t, r.eta, r.eta_dot)
    return {"convergence_time_s": s["convergence_time_s"], "final_formation_error_m": s["final_formation_error_m"]}


def _extra(sc: Scenario, res: Any, wall: float) -> dict[str, Any]:
    """What a sim run adds to the summary beyond the trajectory's metrics."""
    extra = {"mode": "sim", "wall_time_s": wall, "seed": sc.seed, "link": res.link, "interrupted": res.interrupted}
    if res.aoi is not None:
        extra["age_of_information"] = res.aoi
    if res.state_age is not None:
        extra.update(res.state_age)
    if res.accounting is not None:
        extra["link_accounting"] = res.accounting
    if (not sc.link_spec.ideal or sc.tx_every != 1) and not res.interrupted:
        extra["perfect_link"] = perfect_link_baseline(sc)
    return extra


def _summary(sc: Scenario, res: Any, wall: float) -> dict[str, Any]:
    """The summary.json of a simulated run ``res`` of ``sc``, without a run folder."""
    from swarm_emu.results.close import compose_summary

    summary, _ = compose_summary(
        sc,
        res.t,
        sc.ids,
        res.eta,
        res.eta_dot,
        connectivity=res.connectivity(),
        extra=_extra(sc, res, wall),
        unfinished=["interrupted"] if res.interrupted else [],
        link_stats=res.link_stats,
    )
    return summary


def sim_summary(sc: Scenario, stop: Any = None) -> dict[str, Any]:
    """The summary.json that ``run_sim`` would write for ``sc``, without a run folder (a campaign's point:
    the same numbers, none of the files)."""
    from swarm_emu.scenario.faultspec import check_runnable

    check_runnable(sc, "sim")
    t0 = time.perf_counter()
    res = simulate(sc, stop=stop)
    return _summary(sc, res, time.perf_counter() - t0)


def sim_summaries(scs: list[Scenario]) -> list[dict[str, Any]]:
    """``sim_summary`` of each of several seeds of one swarm, simulated as one batch
    (engine.simulate_batch: the same numbers; each summary's wall_time_s is its share of the batch's)."""
    t0 = time.perf_counter()
    results = simulate_batch(scs)
    wall = (time.perf_counter() - t0) / len(scs)
    return [_summary(sc, res, wall) for sc, res in zip(scs, results)]


MAX_TRAJECTORY_BYTES = 2 * 1024**3  # a trajectory.csv past this is written only with --force
ROW_BYTES = 240  # a trajectory row, about (14 repr floats)


def run_sim(
    sc: Scenario,
    *,
    out: str | Path | None = None,
    quiet: bool = False,
    plots: bool = True,
    junit: str | Path | None = None,
    force: bool = False,
    out_mode: int = FOLDER_MODE,
    mcap: bool = True,
) -> dict[str, Any]:
    """Simulate ``sc``, write its run folder, return the summary.  ``force``: replace an existing ``out``
    whole, and write a trajectory past MAX_TRAJECTORY_BYTES."""
    from swarm_emu.scenario.faultspec import check_runnable

    check_runnable(sc, "sim")
    rows = (sc.steps // sc.record_every + 1) * sc.count
    if rows * ROW_BYTES > MAX_TRAJECTORY_BYTES and not force:
        raise InputError(
            f"{sc.source}: this run would write about {rows * ROW_BYTES / 1e9:.1f} GB of trajectory.csv "
            f"({rows:,} rows); lower duration_s or record.rate_hz, or pass --force"
        )
    path = Path(out) if out else default_run_dir(sc.name)
    prog = Progress(f"sim {sc.name}", quiet=quiet)
    with RunFolder(path, force=force, protect=scenario_folders(sc), mode=out_mode) as folder, Interrupt() as intr:
        folder.write_scenario(sc)
        folder.event("run_start", mode="sim", scenario=sc.name, vehicles=sc.count, seed=sc.seed)
        t0 = time.perf_counter()
        log = DecisionLog(folder.path)  # link_decisions.npy (none on the ideal path: it decides in bulk)
        res = simulate(sc, progress=prog, on_decisions=log.add, stop=intr)
        wall = time.perf_counter() - t0
        log.close()
        extra = _extra(sc, res, wall)
        if res.interrupted:
            folder.event("interrupted", at_s=float(res.t[-1]))
            prog.line("interrupted: writing the run folder")
        summary = close_run(
            folder,
            sc,
            res.t,
            sc.ids,
            res.eta,
            res.eta_dot,
            connectivity=res.connectivity(),
            extra=extra,
            unfinished=["interrupted"] if res.interrupted else [],
            figures=plots,
            mcap=mcap,
            link_stats=res.link_stats,
            junit=junit,
            quiet=quiet,
        )
    return summary

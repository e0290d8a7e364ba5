"""Closing a run into its folder, written once for ``sim`` and ``up``.

    close_run(...)  trajectory.csv (unless the run already wrote it), summary.json with the
                    expectations and the verdict, the run_end event, JUnit, run.mcap, the summary for
                    people; the figures last, once everything else is in the folder

A run that did not finish (interrupted, a vehicle died, a stall) is never ``passed``, whatever its
expectations say: ``unfinished`` names why.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from swarm_emu.results.junit import write_junit
from swarm_emu.results.metrics import summarize
from swarm_emu.results.report import format_summary
from swarm_emu.results.runfolder import RunFolder
from swarm_emu.scenario import Scenario

__all__ = ["close_run", "compose_summary"]


def compose_summary(
    sc: Scenario,
    t: np.ndarray,
    ids: list[int],
    eta: np.ndarray,
    eta_dot: np.ndarray,
    *,
    connectivity: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
    unfinished: Sequence[str] = (),
    link_stats: Any = None,
) -> tuple[dict[str, Any], list[dict]]:
    """(summary.json's content, the faults' rows) of a run: metrics, each fault judged, the verdict."""
    H = sc.offsets[[i - 1 for i in ids]]
    rows: list[dict] = []
    if len(t) == 0:
        summary: dict[str, Any] = {
            "scenario": sc.name,
            "samples": 0,
            "converged": False,
            "passed": False,
            "expectations": [],
            **(extra or {}),
        }
    else:
        summary = summarize(sc, t, eta, eta_dot, connectivity, extra, H=H)
    if sc.faults and len(t):
        from swarm_emu.results.faults import judge

        # (none on the ideal fast path, whose frames are decided in bulk: the per-pair books have them)
        link_windows = (
            [link_stats.window_fates(i) for i in range(len(link_stats.windows))]
            if link_stats is not None and not link_stats.empty and link_stats.windows
            else None
        )
        summary["faults"], cases = judge(sc, t, list(ids), eta, H, link_windows)
        rows = summary["faults"]
        summary["expectations"] = summary.get("expectations", []) + cases
        summary["passed"] = all(e["passed"] for e in summary["expectations"])
    if unfinished:
        summary["passed"] = False
        summary["unfinished"] = list(unfinished)
    return summary, rows


def close_run(
    folder: RunFolder,
    sc: Scenario,
    t: np.ndarray,
    ids: list[int],
    eta: np.ndarray,
    eta_dot: np.ndarray,
    *,
    connectivity: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
    unfinished: Sequence[str] = (),
    write_trajectory: bool = True,
    figures: bool = True,
    mcap: bool = True,
    link_stats: Any = None,
    junit: str | Path | None = None,
    quiet: bool = False,
    before_summary: str | None = None,
) -> dict[str, Any]:
    """Write what a run leaves behind and return its summary.

    t (K,), eta / eta_dot (K, N, 6) of vehicles ``ids``; ``extra`` joins the summary; ``link_stats``
    (results.linkstats.LinkStats) draws the link figures; ``mcap`` writes run.mcap (results.mcapfile); ``before_summary`` is printed before the
    summary (up's per-vehicle table)."""
    if write_trajectory:
        folder.write_trajectory(t, ids, eta, eta_dot)
    summary, fault_rows = compose_summary(
        sc, t, ids, eta, eta_dot, connectivity=connectivity, extra=extra, unfinished=unfinished, link_stats=link_stats
    )
    for row in fault_rows:
        folder.event("fault_start", name=row["name"], type=row["type"], t=row["t0_s"], targets=row["targets"])
        folder.event("fault_end", name=row["name"], type=row["type"], t=row["t1_s"], recovery_s=row["recovery_s"])
    folder.write_json("summary.json", summary)
    folder.event("run_end", passed=summary["passed"], converged=summary.get("converged"), unfinished=list(unfinished))
    if junit:
        write_junit(junit, summary, sc.name)
    if mcap and len(t):  # run.mcap, for Foxglove (before the figures: the folder is complete without them)
        from swarm_emu.results.mcapfile import write_mcap

        try:
            write_mcap(folder.path, sc, t, list(ids), eta, eta_dot)
        except Exception as e:  # (a view of the run, never the run: its folder is whole without it)
            folder.event("mcap_failed", error=f"{type(e).__name__}: {e}")
            print(
                f"warning: run.mcap not written ({type(e).__name__}: {e}); `swarm-emu export {folder.path}` "
                "tries again",
                file=sys.stderr,
            )
    if not quiet:
        if before_summary:
            print(before_summary)
        print(format_summary(summary, str(folder.path)), flush=True)
    if figures:  # last: the folder is complete without them, and they take longest
        from swarm_emu.results import plots  # matplotlib: only when drawing
        from swarm_emu.results.linkstats import link_figures

        H = sc.offsets[[i - 1 for i in ids]]
        if len(t) > 1:
            plots.all_figures(folder.path, t, ids, eta, eta_dot, H, title=f"{sc.name}: {sc.count} AUVs")
        if link_stats is not None and not link_stats.empty:
            link_figures(folder.path, link_stats, ids)
        if sc.faults and len(t) > 1:
            from swarm_emu.results.faults import faults_figure

            faults_figure(folder.path, sc, t, list(ids), eta, H)
    return summary

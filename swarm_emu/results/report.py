"""Closing a run, the same for ``sim`` and ``up``: trajectory, summary, figures,
and the final table for people."""

from __future__ import annotations

from typing import Any

import numpy as np

from swarm_emu.results import plots
from swarm_emu.results.metrics import summarize
from swarm_emu.results.runfolder import RunFolder
from swarm_emu.scenario import Scenario

__all__ = ["finish_run", "format_summary"]


def finish_run(folder: RunFolder, sc: Scenario, t: np.ndarray, ids: list[int], eta: np.ndarray, eta_dot: np.ndarray,
               connectivity: dict[str, Any] | None = None, extra: dict[str, Any] | None = None,
               write_trajectory: bool = True, figures: bool = True) -> dict[str, Any]:
    """Write trajectory.csv (unless already written), summary.json and the figures; return the summary."""
    if write_trajectory:
        folder.write_trajectory(t, ids, eta, eta_dot)
    if len(t) == 0:
        summary: dict[str, Any] = {"scenario": sc.name, "samples": 0, "converged": False, "passed": False,
                                   "expectations": [], **(extra or {})}
    else:
        summary = summarize(sc, t, eta, eta_dot, connectivity, extra, H=sc.offsets[[i - 1 for i in ids]])
    folder.write_json("summary.json", summary)
    if figures and len(t) > 1:
        H = sc.offsets[[i - 1 for i in ids]]
        plots.all_figures(folder.path, t, ids, eta, eta_dot, H, title=f"{sc.name}: {sc.count} AUVs")
    folder.event("run_end", passed=summary["passed"], converged=summary.get("converged"))
    return summary


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def format_summary(summary: dict[str, Any], folder: str) -> str:
    lines = [f"run folder: {folder}"]
    if summary.get("samples"):
        cf = summary["chatter_floor"]
        lines += [
            f"converged: {summary['converged']}  at t = {_fmt(summary['convergence_time_s'])} s",
            f"final formation error {_fmt(summary['final_formation_error_m'])} m, velocity spread "
            f"{_fmt(summary['final_velocity_spread_mps'])} m/s, attitude spread {_fmt(summary['final_attitude_spread_deg'])} deg",
            f"chatter floor (last 20%): {_fmt(cf['position_m'])} m, {_fmt(cf['velocity_mps'])} m/s at h = {cf['step_s']:g} s",
            f"min separation {_fmt(summary['min_separation_m'])} m, connected "
            f"{_fmt(summary['connectivity'].get('connected_fraction'))} of the time",
        ]
    link = summary.get("link")
    if link and link.get("frames"):
        drops = ", ".join(f"{k} {v}" for k, v in link.get("dropped", {}).items()) or "none"
        lines.append(f"link: {link['delivered']}/{link['frames']} frames delivered ({drops}); delay p50 "
                     f"{_fmt(link.get('delay_p50_ms'))} ms, p99 {_fmt(link.get('delay_p99_ms'))} ms")
    pl = summary.get("perfect_link")
    if pl:
        ct, pct = summary.get("convergence_time_s"), pl.get("convergence_time_s")
        later = f"{ct - pct:+.2f} s" if ct is not None and pct is not None else "-"
        lines.append(f"over a perfect link it converges at t = {_fmt(pct)} s ({later} here)")
    if summary.get("expectations"):
        lines.append(f"{'expectation':<22}{'expected':>12}{'actual':>14}  result")
        for e in summary["expectations"]:
            lines.append(f"{e['name']:<22}{_fmt(e['expected']):>12}{_fmt(e['actual']):>14}  {'PASS' if e['passed'] else 'FAIL'}")
    lines.append("PASSED" if summary.get("passed") else "FAILED")
    return "\n".join(lines)

"""A run's summary as people read it: the final table printed at the end of ``sim`` and ``up``."""

from __future__ import annotations

from typing import Any

__all__ = ["format_summary"]


def fmt_value(v: Any) -> str:
    """A value as a summary shows it: 4 significant digits, "-" for none."""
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
            f"converged: {summary['converged']}  at t = {fmt_value(summary['convergence_time_s'])} s",
            f"final formation error {fmt_value(summary['final_formation_error_m'])} m, velocity spread "
            f"{fmt_value(summary['final_velocity_spread_mps'])} m/s, attitude spread {fmt_value(summary['final_attitude_spread_deg'])} deg",
            f"chatter floor (last 20%): {fmt_value(cf['position_m'])} m, {fmt_value(cf['velocity_mps'])} m/s at h = {cf['step_s']:g} s",
            f"min separation {fmt_value(summary['min_separation_m'])} m, connected "
            f"{fmt_value(summary['connectivity'].get('connected_fraction'))} of the time",
        ]
    link = summary.get("link")
    if link and link.get("frames"):
        drops = ", ".join(f"{k} {v}" for k, v in link.get("dropped", {}).items()) or "none"
        lines.append(
            f"link: {link['delivered']}/{link['frames']} frames delivered ({drops}); delay p50 "
            f"{fmt_value(link.get('delay_p50_ms'))} ms, p99 {fmt_value(link.get('delay_p99_ms'))} ms"
        )
    pl = summary.get("perfect_link")
    if pl:
        ct, pct = summary.get("convergence_time_s"), pl.get("convergence_time_s")
        later = f"{ct - pct:+.2f} s" if ct is not None and pct is not None else "-"
        lines.append(f"over a perfect link it converges at t = {fmt_value(pct)} s ({later} here)")
    if summary.get("expectations"):
        lines.append(f"{'expectation':<22}{'expected':>12}{'actual':>14}  result")
        for e in summary["expectations"]:
            if isinstance(e["expected"], dict):  # a fault's case: one line per expectation it states
                for k, x in e["expected"].items():
                    lines.append(
                        f"{e['name']:<22}{fmt_value(x):>12}{fmt_value(e['actual'].get(k)):>14}  "
                        f"{'PASS' if e['passed'] else 'FAIL'}  ({k})"
                    )
                continue
            lines.append(
                f"{e['name']:<22}{fmt_value(e['expected']):>12}{fmt_value(e['actual']):>14}  {'PASS' if e['passed'] else 'FAIL'}"
            )
    for why in summary.get("unfinished", []):
        lines.append(f"unfinished: {why}")
    access = summary.get("access")
    if access and access.get("mode") == "insecure":
        lines.append("access: INSECURE (--insecure): anyone who reached the router could put anything")
    lines.append("PASSED" if summary.get("passed") else "FAILED")
    return "\n".join(lines)

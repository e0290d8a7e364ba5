"""A campaign's figures and report, drawn from its results table alone (``swarm-emu report DIR`` redraws them).

figures/<metric>__<axis>.png   each numeric metric against each numeric axis: the median across seeds
                               and a 95 % interval (2.5-97.5 percentiles), one line per value of a
                               second axis when there are two
figures/pass_rate.png          the share of points that passed, over the first two axes (a heatmap),
                               or over the one axis
figures/recovery.png           the distribution of each fault's recovery time
report.md                      the campaign, its counts, its expectations, the figures, the failures
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from swarm_emu.results.report import fmt_value

__all__ = ["draw_report", "FIGURES"]

FIGURES = "figures"
_MAX_LINES = 8  # lines of a second axis drawn on one figure; more are pooled


def _numeric(vals: list[Any]) -> bool:
    xs = [v for v in vals if v is not None]
    return bool(xs) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in xs)


def _order(v: Any) -> tuple:
    """Numbers by value, then everything else by its text (None last)."""
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return (0, float(v), "")
    return (1 if v is not None else 2, 0.0, str(v))


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)


def _band(xs: list[Any], ys: list[Any]) -> tuple[list, list, list, list]:
    """(x, median, low, high) over the points of each x value."""
    by: dict[Any, list[float]] = {}
    for x, y in zip(xs, ys):
        if x is not None and y is not None and not (isinstance(y, float) and math.isnan(y)):
            by.setdefault(x, []).append(float(y))
    keys = sorted(by)
    med = [float(np.median(by[k])) for k in keys]
    lo = [float(np.percentile(by[k], 2.5)) for k in keys]
    hi = [float(np.percentile(by[k], 97.5)) for k in keys]
    return keys, med, lo, hi


def _metric_figures(plt, folder: Path, cols: dict[str, list], axes: list[str], metrics: list[str]) -> list[Path]:
    out = []
    num_axes = [a for a in axes if _numeric(cols.get(a, []))]
    for m in metrics:
        if m == "passed" or not _numeric(cols.get(m, [])):
            continue
        for a in num_axes:
            others = [b for b in axes if b != a]
            fig, ax = plt.subplots(figsize=(6.4, 4.2))
            groups: dict[Any, list[int]] = {}
            if len(others) == 1 and len(set(cols[others[0]])) <= _MAX_LINES:
                for i, v in enumerate(cols[others[0]]):
                    groups.setdefault(v, []).append(i)
            else:
                groups[None] = list(range(len(cols[a])))
            for g, idx in sorted(groups.items(), key=lambda kv: _order(kv[0])):
                x, med, lo, hi = _band([cols[a][i] for i in idx], [cols[m][i] for i in idx])
                if not x:
                    continue
                label = None if g is None else f"{others[0]} = {g}"
                (line,) = ax.plot(x, med, marker="o", ms=3, label=label)
                ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.2, lw=0)
            ax.set_xlabel(a)
            ax.set_ylabel(m)
            ax.set_title(f"{m} against {a}: median, 95% interval across seeds", fontsize=9)
            if len(groups) > 1:
                ax.legend(fontsize=7)
            ax.grid(alpha=0.3)
            p = folder / f"{_safe(m)}__{_safe(a)}.png"
            fig.tight_layout()
            fig.savefig(p, dpi=100)
            plt.close(fig)
            out.append(p)
    return out


def _pass_figure(plt, folder: Path, cols: dict[str, list], axes: list[str]) -> Path | None:
    if not axes or "passed" not in cols:
        return None
    passed = [bool(v) for v in cols["passed"]]
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    if len(axes) >= 2:
        a, b = axes[0], axes[1]
        xa, xb = sorted(set(cols[a]), key=_order), sorted(set(cols[b]), key=_order)
        grid = np.full((len(xb), len(xa)), np.nan)
        for i, va in enumerate(xa):
            for j, vb in enumerate(xb):
                sel = [p for p, u, w in zip(passed, cols[a], cols[b]) if u == va and w == vb]
                if sel:
                    grid[j, i] = np.mean(sel)
        im = ax.imshow(grid, origin="lower", aspect="auto", vmin=0, vmax=1, cmap="RdYlGn")
        ax.set_xticks(
            range(len(xa)),
            [f"{v:g}" if isinstance(v, float) else str(v) for v in xa],
            fontsize=7,
            rotation=45 if len(xa) > 6 else 0,
        )
        ax.set_yticks(range(len(xb)), [f"{v:g}" if isinstance(v, float) else str(v) for v in xb], fontsize=7)
        for i in range(len(xa)):
            for j in range(len(xb)):
                if not np.isnan(grid[j, i]) and len(xa) * len(xb) <= 120:
                    ax.text(i, j, f"{grid[j, i]:.2f}", ha="center", va="center", fontsize=7)
        fig.colorbar(im, ax=ax, label="share of points that passed")
        ax.set_xlabel(a)
        ax.set_ylabel(b)
    else:
        a = axes[0]
        by: dict[Any, list[bool]] = {}
        for v, ok in zip(cols[a], passed):
            by.setdefault(v, []).append(ok)
        keys = sorted(by, key=_order)
        ax.bar(range(len(keys)), [np.mean(by[k]) for k in keys], color="tab:green")
        ax.set_xticks(range(len(keys)), [f"{k:g}" if isinstance(k, float) else str(k) for k in keys], fontsize=7)
        ax.set_ylim(0, 1.05)
        ax.set_xlabel(a)
        ax.set_ylabel("share of points that passed")
    ax.set_title("pass rate", fontsize=9)
    p = folder / "pass_rate.png"
    fig.tight_layout()
    fig.savefig(p, dpi=100)
    plt.close(fig)
    return p


def _recovery_figure(plt, folder: Path, cols: dict[str, list], faults: list[str]) -> Path | None:
    series = [(f, [v for v in cols.get(f"faults.{f}.recovery_s", []) if v is not None]) for f in faults]
    counts = {f: len(cols.get(f"faults.{f}.recovery_s", [])) for f in faults}
    series = [(f, v) for f, v in series if counts[f]]
    if not series:
        return None
    fig, ax = plt.subplots(figsize=(6.4, 1.2 + 0.6 * len(series)))
    data = [v if v else [np.nan] for _, v in series]
    ax.boxplot(data, vert=False, showfliers=True)
    ax.set_yticks(range(1, len(series) + 1), [f"{f} ({len(v)}/{counts[f]} recovered)" for f, v in series], fontsize=8)
    ax.set_xlabel("recovery time (s)")
    ax.set_title("recovery of each fault across the campaign", fontsize=9)
    ax.grid(alpha=0.3, axis="x")
    p = folder / "recovery.png"
    fig.tight_layout()
    fig.savefig(p, dpi=100)
    plt.close(fig)
    return p


def draw_report(folder: str | Path, cols: dict[str, list], meta: dict[str, Any], *, figures: bool = True) -> Path:
    """Figures and report.md into campaign folder ``folder`` from the table's columns and metadata."""
    folder = Path(folder)
    axes, metrics, faults = meta.get("axes", []), meta.get("metrics", []), meta.get("faults", [])
    drawn: list[Path] = []
    if figures and cols.get("point"):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig_dir = folder / FIGURES
        fig_dir.mkdir(exist_ok=True)
        for old in fig_dir.glob("*.png"):
            old.unlink()
        p = _pass_figure(plt, fig_dir, cols, axes)
        drawn += [p] if p else []
        p = _recovery_figure(plt, fig_dir, cols, faults)
        drawn += [p] if p else []
        drawn += _metric_figures(plt, fig_dir, cols, axes, metrics)
    n = len(cols.get("point", []))
    status = cols.get("status", [])
    ok = sum(s == "ok" for s in status)
    passed = sum(bool(p) for p in cols.get("passed", []))
    lines = [f"# Campaign {meta.get('name', '')}", ""]
    if meta.get("description"):
        lines += [meta["description"].strip(), ""]
    lines += [
        f"- scenario: `{meta.get('scenario', '')}`, mode `{meta.get('mode', '')}`",
        f"- axes: {', '.join(f'`{a}`' for a in axes) or 'none'}; seeds: {meta.get('seeds', '')}",
        f"- points: {n} ({ok} ran, {n - ok} could not), {passed} passed their scenario's expectations",
        f"- swarm-emu {meta.get('version', '')}",
        "",
    ]
    cases = meta.get("expectations", [])
    if cases:
        lines += ["## Expectations", "", "| case | expected | actual | |", "|---|---|---|---|"]
        for c in cases:
            act = c["actual"]
            act = ", ".join(f"{k}: {fmt_value(v)}" for k, v in act.items()) if isinstance(act, dict) else fmt_value(act)
            lines.append(
                f"| {c['name']} | {_expected(c['expected'])} | {act} | {'pass' if c['passed'] else '**FAIL**'} |"
            )
        lines.append("")
    if drawn:
        lines += ["## Figures", ""] + [f"![{p.stem}]({FIGURES}/{p.name})" for p in drawn] + [""]
    errs = [(cols["point"][i], cols.get("error", [None] * n)[i]) for i in range(n) if status and status[i] != "ok"]
    if errs:
        lines += ["## Points that could not run", ""] + [f"- point {i}: {e}" for i, e in errs[:50]]
        if len(errs) > 50:
            lines.append(f"- ... and {len(errs) - 50} more (the table's error column)")
        lines.append("")
    p = folder / "report.md"
    p.write_text("\n".join(lines), encoding="utf-8")
    return p


def _expected(e: dict[str, Any]) -> str:
    b = " and ".join(
        x
        for x in (f">= {e['at_least']:g}" if "at_least" in e else "", f"<= {e['at_most']:g}" if "at_most" in e else "")
        if x
    )
    w = f" where {json.dumps(e['where'])}" if e.get("where") else ""
    return f"{e['stat']} of `{e['metric']}` {b} (per {e['per']}){w}"

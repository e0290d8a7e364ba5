"""A campaign's expectations, judged on its rows: each one a JUnit case.

    judge(plan, rows) -> [case]   case: name, expected, actual, passed (and the cells that failed)

``stat`` of ``metric`` over the rows that match ``where``: over the whole campaign, or over each cell of
the grid (the rows of one combination of axis values, across seeds), every cell then held to the bound.
A row without the metric (a fault that never recovered has no recovery time) fails the case unless
``allow_missing``; a point that could not run (status error) has passed = false.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

__all__ = ["judge", "stat_of", "cells"]


def stat_of(stat: str, values: list[Any]) -> float | None:
    """``share`` (of true values), ``mean``, ``median``, ``min``, ``max``, ``p05``, ``p95`` of ``values``."""
    if not values:
        return None
    if stat == "share":
        return float(np.mean([bool(v) for v in values]))
    x = np.asarray([float(v) for v in values])
    stats: dict[str, Callable[[np.ndarray], Any]] = {
        "mean": np.mean,
        "median": np.median,
        "min": np.min,
        "max": np.max,
        "p05": lambda a: np.percentile(a, 5),
        "p95": lambda a: np.percentile(a, 95),
    }
    return float(stats[stat](x))


def cells(rows: list[dict[str, Any]], axes: list[str]) -> dict[tuple, list[dict[str, Any]]]:
    """The rows grouped by their axes' values (in first-seen order)."""
    out: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        out.setdefault(tuple(r.get(a) for a in axes), []).append(r)
    return out


def _matches(row: dict[str, Any], where: dict[str, Any]) -> bool:
    for k, want in where.items():
        v = row.get(k)
        if isinstance(want, list) and not any(_same(v, w) for w in want):
            return False
        if not isinstance(want, list) and not _same(v, want):
            return False
    return True


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
    return a == b


def _within(x: float | None, lo: float | None, hi: float | None) -> bool:
    return x is not None and (lo is None or x >= lo) and (hi is None or x <= hi)


def judge(plan: Any, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Every campaign expectation judged on ``rows`` (one row per point)."""
    out = []
    axes = list(plan.axes)
    for e in plan.campaign.expect:
        sel = [r for r in rows if _matches(r, e.where)]
        expected = {
            k: v
            for k, v in (
                ("metric", e.metric),
                ("stat", e.stat),
                ("at_least", e.at_least),
                ("at_most", e.at_most),
                ("per", e.per),
            )
            if v is not None
        }
        if e.where:
            expected["where"] = e.where
        groups = cells(sel, axes) if e.per == "cell" else {(): sel}
        bad, actual = [], {}
        for cell, rs in groups.items():
            vals = [r.get(e.metric) for r in rs]
            missing = sum(v is None for v in vals)
            x = stat_of(e.stat, [v for v in vals if v is not None])
            label = ", ".join(f"{a}={v}" for a, v in zip(axes, cell)) if cell else "campaign"
            actual[label] = x
            if (missing and not e.allow_missing) or not _within(x, e.at_least, e.at_most):
                bad.append({"cell": label, "value": x, "rows": len(rs), "missing": missing})
        passed = bool(sel) and not bad
        case = {
            "name": e.name,
            "expected": expected,
            "actual": actual if e.per == "cell" else actual.get("campaign"),
            "passed": passed,
        }
        if bad:
            case["failed_cells"] = bad
        if not sel:
            case["why"] = "no row matches where"
        out.append(case)
    return out

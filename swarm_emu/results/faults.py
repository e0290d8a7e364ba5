"""Faults judged: per fault, the formation error during it and its peak, the time to recover after it,
whether the vehicles it did not target kept their formation, and the link's fates inside its window.

    windows(sc)          each fault's [t0, t1) on the step grid (as the link model and the vehicles apply it)
    judge(sc, ...)       summary.json's ``faults`` and one expectation per fault with expectations
    faults_figure(...)   faults.png: the formation error over time, the fault windows shaded and
                         labelled, and each target's own error

"Recovered" is the formation error (max distance of a vehicle's virtual-leader estimate p_i - H_i from
their mean, as ``converged``) back at or below ``convergence.position_tol_m`` from some time after the
fault ends to the end of the run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from swarm_emu.results.metrics import convergence_time, spreads
from swarm_emu.scenario.linkspec import fault_steps

__all__ = ["windows", "targets", "judge", "faults_figure", "fault_name"]


def fault_name(f, i: int) -> str:
    return f.name or f"{f.__struct_config__.tag}-{i}"


def windows(sc) -> list[tuple[float, float]]:
    """[t0, t1) of each fault (s): from the step it starts on to the step it ends on."""
    out = []
    for f in sc.faults:
        k0, k1 = fault_steps(f, sc.h_s, sc.duration_s)
        out.append((k0 * sc.h_s, min(k1, sc.steps) * sc.h_s))
    return out


def targets(f, ids: list[int]) -> list[int]:
    """The vehicles a fault is aimed at (a partition: every vehicle of its groups)."""
    kind = f.__struct_config__.tag
    if kind == "partition":
        return sorted({v for g in f.groups for v in g})
    if kind == "one_way":
        return sorted(set(f.src) | set(f.dst))
    if getattr(f, "to", None):  # an adversary: the vehicles it reaches
        return sorted(f.to)
    vs = getattr(f, "vehicles", None)
    return sorted(vs) if vs else list(ids)


def _error_of(eta: np.ndarray, H: np.ndarray, cols: list[int]) -> np.ndarray:
    if len(cols) < 2:
        return np.zeros(eta.shape[0])
    fe, _, _ = spreads(eta[:, cols], np.zeros_like(eta[:, cols]), H[cols])
    return fe


def _drift(eta: np.ndarray, during: np.ndarray) -> float | None:
    """How far the swarm's centroid moved from where it was when the fault began, at most, during it (m): a
    spoofer that the swarm believes steers all of it, together, where the formation error does not see."""
    if not during.any():
        return None
    c = eta[during, :, :3].mean(axis=1)
    return float(np.linalg.norm(c - c[0], axis=1).max())


def _min_separation(eta: np.ndarray, during: np.ndarray) -> float | None:
    """The closest two vehicles came during the fault (m)."""
    if not during.any() or eta.shape[1] < 2:
        return None
    p = eta[during, :, :3]
    iu = np.triu_indices(p.shape[1], 1)
    best = np.inf
    for a in range(0, len(p), 256):  # (in blocks: 40 vehicles over a long window are a lot of pairs)
        q = p[a : a + 256]
        best = min(best, float(np.linalg.norm(q[:, iu[0]] - q[:, iu[1]], axis=-1).min()))
    return best


def judge(
    sc, t: np.ndarray, ids: list[int], eta: np.ndarray, H: np.ndarray, link_windows: list[dict] | None = None
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(summary.json ``faults``, expectation results: one per fault that states any)."""
    if not sc.faults or len(t) == 0:
        return [], []
    fe, _, _ = spreads(eta, np.zeros_like(eta), H)
    tol = sc.convergence.position_tol_m
    out, cases = [], []
    col = {v: i for i, v in enumerate(ids)}
    for i, (f, (t0, t1)) in enumerate(zip(sc.faults, windows(sc))):
        during = (t >= t0) & (t < t1)
        after = t >= t1
        tg = targets(f, ids)
        others = [col[v] for v in ids if v not in tg]
        other_fe = _error_of(eta, H, others) if len(others) >= 2 else None
        rec_at = convergence_time(t[after], fe[after] <= tol) if after.any() else None
        rec = None if rec_at is None else max(0.0, rec_at - t1)
        row = {
            "name": fault_name(f, i),
            "type": f.__struct_config__.tag,
            "t0_s": t0,
            "t1_s": t1,
            "targets": tg,
            "formation_error_m_mean_during": float(fe[during].mean()) if during.any() else None,
            "formation_error_m_peak_during": float(fe[during].max()) if during.any() else None,
            "recovery_s": rec,
            "recovered": rec is not None,
            "others_formation_error_m_peak_during": (
                float(other_fe[during].max()) if other_fe is not None and during.any() else None
            ),
            "drift_m_peak_during": _drift(eta, during),
            "min_separation_m_during": _min_separation(eta, during),
            "link": (link_windows[i] if link_windows and i < len(link_windows) else None),
        }
        out.append(row)
        e = f.expect
        checks = []
        if e.recovers_within_s is not None:
            checks.append(
                ("recovers_within_s", e.recovers_within_s, rec, rec is not None and rec <= e.recovers_within_s)
            )
        if e.max_formation_error_m_during is not None:
            peak = row["formation_error_m_peak_during"]
            checks.append(
                (
                    "max_formation_error_m_during",
                    e.max_formation_error_m_during,
                    peak,
                    peak is not None and peak <= e.max_formation_error_m_during,
                )
            )
        if e.others_max_formation_error_m is not None:
            peak = row["others_formation_error_m_peak_during"]
            checks.append(
                (
                    "others_max_formation_error_m",
                    e.others_max_formation_error_m,
                    peak,
                    peak is None or peak <= e.others_max_formation_error_m,
                )
            )
        if e.max_drift_m_during is not None:
            d = row["drift_m_peak_during"]
            checks.append(("max_drift_m_during", e.max_drift_m_during, d, d is not None and d <= e.max_drift_m_during))
        if e.min_separation_m is not None:
            d = row["min_separation_m_during"]
            checks.append(("min_separation_m", e.min_separation_m, d, d is None or d >= e.min_separation_m))
        if checks:
            row["expectations"] = [{"name": n, "expected": x, "actual": a, "passed": bool(p)} for n, x, a, p in checks]
            cases.append(
                {
                    "name": f"fault {row['name']}",
                    "expected": {n: x for n, x, _, _ in checks},
                    "actual": {n: a for n, _, a, _ in checks},
                    "passed": all(p for *_, p in checks),
                }
            )
    return out, cases


def faults_figure(path: Path, sc, t: np.ndarray, ids: list[int], eta: np.ndarray, H: np.ndarray) -> Path:
    """faults.png: the swarm's formation error with each fault's window shaded and named, and below it
    each target's own distance from the swarm's mean virtual leader."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fe, _, _ = spreads(eta, np.zeros_like(eta), H)
    vl = eta[..., :3] - H
    own = np.linalg.norm(vl - vl.mean(axis=-2, keepdims=True), axis=-1)  # (K, N)
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    ax.semilogy(t, np.maximum(fe, 1e-6), color="k", lw=1.2, label="formation error")
    ax.axhline(sc.convergence.position_tol_m, color="g", ls="--", lw=0.8, label="tolerance")
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    col = {v: i for i, v in enumerate(ids)}
    for i, (f, (t0, t1)) in enumerate(zip(sc.faults, windows(sc))):
        c = colors[i % len(colors)]
        for a in (ax, ax2):
            a.axvspan(t0, t1, color=c, alpha=0.15)
        ax.text(t0, ax.get_ylim()[1], f" {fault_name(f, i)}", va="top", fontsize=8, color=c)
        for v in targets(f, ids)[:8]:
            if v in col:
                ax2.plot(t, own[:, col[v]], color=c, lw=0.8, label=f"{fault_name(f, i)}: vehicle {v}")
    ax.set_ylabel("formation error (m)")
    ax.legend(loc="upper right", fontsize=8)
    ax2.set_ylabel("target's error (m)")
    ax2.set_xlabel("t (s)")
    ax2.legend(loc="upper right", fontsize=7, ncol=2)
    ax.set_title(f"{sc.name}: faults")
    fig.tight_layout()
    out = path / "faults.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out

"""What a run achieved, from its recorded trajectory: formation error,
convergence time, chatter floor, separation, connectivity, expectations.

Inputs are arrays: ``t`` (K,), ``eta`` and ``eta_dot`` (K, N, 6), ``H`` (N, 3).
Definitions (all maxima over vehicles at one instant):

    formation error   max_i || (p_i - H_i) - mean_j (p_j - H_j) ||        (m)
    velocity spread   max_i || eta_dot_i[0:3] - mean_j eta_dot_j[0:3] ||   (m/s)
    attitude spread   max_i,k | wrap(Theta_ik - circular mean_k) |        (rad)

Converged at t_c when all three stay below the scenario's tolerances from t_c
to the end.  A fixed-step finite-time law chatters: the floor it settles on is
measured over the last fifth of the run and reported with the h-scaling the
theory predicts (velocity ~ h^{1/(1-chi_v)}, position ~ h^{(2-chi_v)/(1-chi_v)}).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from swarm_emu.scenario.topology import range_edges_series, weak_components_series
from vehicle.kinematics import wrap_angle

_BRUTE_N = 64  # up to this many vehicles, separations by brute force

__all__ = ["spreads", "convergence_time", "min_separation", "evaluate", "summarize"]


def spreads(eta: np.ndarray, eta_dot: np.ndarray, H: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(formation error (K,), velocity spread (K,), attitude spread (K,)) over samples."""
    vl = eta[..., :3] - H
    fe = np.linalg.norm(vl - vl.mean(axis=-2, keepdims=True), axis=-1).max(axis=-1)
    v = eta_dot[..., :3]
    vs = np.linalg.norm(v - v.mean(axis=-2, keepdims=True), axis=-1).max(axis=-1)
    ang = eta[..., 3:]
    mean = np.arctan2(np.sin(ang).mean(axis=-2, keepdims=True), np.cos(ang).mean(axis=-2, keepdims=True))
    at = np.abs(wrap_angle(ang - mean)).max(axis=(-1, -2))
    return fe, vs, at


def convergence_time(t: np.ndarray, ok: np.ndarray) -> float | None:
    """First time from which ``ok`` holds to the end, or None."""
    if len(ok) == 0 or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return float(t[0] if len(bad) == 0 else t[bad[-1] + 1])


def min_separation(eta: np.ndarray) -> float:
    """Smallest distance between two vehicles over all samples (m); inf for one vehicle."""
    n = eta.shape[1]
    if n < 2:
        return math.inf
    if n <= _BRUTE_N:  # every pair at every sample, in one array operation
        i, j = np.triu_indices(n, 1)
        d = eta[:, i, :3] - eta[:, j, :3]
        return float(np.sqrt((d * d).sum(axis=-1).min()))
    from scipy.spatial import cKDTree  # 0.1 s to import: only for swarms that need it

    best = math.inf
    for k in range(eta.shape[0]):
        d, _ = cKDTree(eta[k, :, :3]).query(eta[k, :, :3], k=2)
        best = min(best, float(d[:, 1].min()))
    return best


def connectivity_from_positions(t: np.ndarray, eta: np.ndarray, link: Any, ids) -> dict[str, Any]:
    """Range-graph connectivity at each sample, from recorded positions of vehicles ``ids`` (for runs
    without an edge log), over ``link``'s per-pair ranges (a ``link.model.LinkSpec``)."""
    k, n = eta.shape[0], eta.shape[1]
    graphs = range_edges_series(eta[:, :, :3], link, ids)
    edges = np.array([len(r) for r, _ in graphs], dtype=int)
    comps = weak_components_series(n, graphs)
    idx = np.unique(np.linspace(0, max(k - 1, 0), min(k, 200)).astype(int)) if k else np.array([], int)
    return {
        "connected_fraction": float(np.mean(comps == 1)) if k else None,
        "max_components": int(comps.max()) if k else None,
        "mean_degree": float(np.mean(edges) / n) if k else None,
        "series": [[float(t[i]), int(edges[i]), int(comps[i])] for i in idx],
    }


def evaluate(expect: Any, values: dict[str, Any]) -> list[dict[str, Any]]:
    """One result per expectation set in the scenario: name, expected, actual, passed."""
    out = []

    def add(name, expected, actual, passed):
        out.append({"name": name, "expected": expected, "actual": actual, "passed": bool(passed)})

    if expect.converged_within_s is not None:
        ct = values["convergence_time_s"]
        add("converged_within_s", expect.converged_within_s, ct, ct is not None and ct <= expect.converged_within_s)
    if expect.formation_error_m is not None:
        fe = values["final_formation_error_m"]
        add("formation_error_m", expect.formation_error_m, fe, fe <= expect.formation_error_m)
    if expect.min_separation_m is not None:
        ms = values["min_separation_m"]
        add("min_separation_m", expect.min_separation_m, ms, ms >= expect.min_separation_m)
    if expect.connected_fraction is not None:
        cf = values["connectivity"]["connected_fraction"]
        add("connected_fraction", expect.connected_fraction, cf, cf is not None and cf >= expect.connected_fraction)
    return out


def summarize(
    sc: Any,
    t: np.ndarray,
    eta: np.ndarray,
    eta_dot: np.ndarray,
    connectivity: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
    H: np.ndarray | None = None,
) -> dict[str, Any]:
    """The summary.json content of a run of scenario ``sc``; H (N, 3) of the recorded vehicles (default: all)."""
    H = sc.offsets if H is None else H
    fe, vs, at = spreads(eta, eta_dot, H)
    tol = sc.convergence
    ok = (fe <= tol.position_tol_m) & (vs <= tol.velocity_tol_mps) & (at <= math.radians(tol.attitude_tol_deg))
    ct = convergence_time(t, ok)
    tail = slice(int(0.8 * len(t)), None)
    h = sc.h_s
    chi_v = sc.gains.chi_v
    values: dict[str, Any] = {
        "scenario": sc.name,
        "vehicles": int(eta.shape[1]),
        "duration_s": float(t[-1]) if len(t) else 0.0,
        "samples": int(len(t)),
        "converged": ct is not None,
        "convergence_time_s": ct,
        "final_formation_error_m": float(fe[-1]),
        "final_velocity_spread_mps": float(vs[-1]),
        "final_attitude_spread_deg": float(np.degrees(at[-1])),
        "chatter_floor": {
            "position_m": float(fe[tail].max()),
            "velocity_mps": float(vs[tail].max()),
            "attitude_deg": float(np.degrees(at[tail].max())),
            "step_s": h,
            "predicted_scale_position": h ** ((2 - chi_v) / (1 - chi_v)),
            "predicted_scale_velocity": h ** (1 / (1 - chi_v)),
        },
        "tolerances": {
            "position_m": tol.position_tol_m,
            "velocity_mps": tol.velocity_tol_mps,
            "attitude_deg": tol.attitude_tol_deg,
        },
        "min_separation_m": min_separation(eta),
        "connectivity": connectivity or {"connected_fraction": None},
    }
    if extra:
        values.update(extra)
    pl = values.get("perfect_link")
    if pl and pl.get("convergence_time_s") is not None and ct is not None:
        values["convergence_delay_vs_perfect_link_s"] = ct - pl["convergence_time_s"]
    values["expectations"] = evaluate(sc.expect, values)
    values["passed"] = all(e["passed"] for e in values["expectations"])
    return values

"""``swarm-emu fit-link RUN``: a link model fitted to what a comms stack under test did, in the scenario's
own vocabulary, so that ``sim`` reproduces the stack for fast sweeps.

From ``RUN/stack_frames.npz`` (swarm_emu.stack.measure: every state frame and receiver, delivered or not,
its delay and the distance at its send time), pooled over the pairs:

    range       where deliveries end, if under 1% of the frames beyond the 99.9th percentile of their
                distances arrive (else unlimited): the edge R and its blur sigma by maximum likelihood
                (``_edge``); loss is counted only clearly inside it, nearer than R - 3 sigma
    delay       a distance term (acoustic, sound speed = 1 / slope) if the delays grow with distance
                clearly (slope at least 5 standard errors, and 1 ms over the median distance); then the
                rest's shape by its quantiles (robust to the frames a loaded machine holds up): symmetric
                is normal (base the median, jitter IQR / 1.349) or, flat-topped, uniform (jitter its
                half-width); right-skewed is pareto or paretonormal (base the mean, jitter the spread)
    loss        over the frames within range, per pair in send order: Bernoulli p = the share lost, or,
                if losses come in runs longer than Bernoulli's 1 / (1 - p) (by 30%, over 20 runs or more),
                Gilbert's two-state chain (loss_bad 1, loss_good 0): r = 1 / mean loss run, p = 1 / mean
                run of deliveries

Goodness of fit: delay quantiles and loss-run lengths, observed against fitted.  Too few frames for a
fit (under MIN_DELIVERED delivered, or under MIN_SENT sent) is a clear refusal, never a guess.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from swarm_emu.errors import InputError

__all__ = ["fit_link", "main_fit", "MIN_DELIVERED", "MIN_SENT"]

MIN_DELIVERED = 200
MIN_SENT = 500


def _runs(flags: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lengths of the runs of losses and of deliveries in a 0/1 sequence (1 = delivered)."""
    if flags.size == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    edges = np.flatnonzero(np.diff(flags.astype(np.int8))) + 1
    starts = np.concatenate([[0], edges])
    lens = np.diff(np.concatenate([starts, [flags.size]]))
    vals = flags[starts]
    return lens[vals == 0], lens[vals == 1]


FRAME_KEYS = ("t", "src", "dst", "delivered", "delay_s", "distance_m")  # what a fit reads of stack_frames.npz
MAX_FRAMES_BYTES = 4 * 1024**3  # of stack_frames.npz, unpacked: a day of 40 vehicles at 50 Hz is under this


def _edge(dist: np.ndarray, ok: np.ndarray, far: float) -> tuple[float, float]:
    """Where the range cuts, and how blurred the cut is, in metres: the maximum-likelihood (R, sigma) of
    P(delivered | d) = q * ((1 - eps) * Phi((R - d) / sigma) + eps).

    A stack cuts at its own view of the distance, which the recorded trajectory only samples (its positions
    a frame old, the machine's load): a formation with pairs at the edge then has frames the cut dropped
    at recorded distances just inside it, which a hard edge would count as losses (the radio test's 5%
    came out 6.8% on a loaded machine).  Distances are pooled in 1 cm bins."""
    from scipy.optimize import minimize
    from scipy.special import expit, ndtr

    cm, inv = np.unique(np.round(dist * 100.0).astype(np.int64), return_inverse=True)
    d = cm / 100.0
    n_ok = np.bincount(inv, weights=ok, minlength=len(d))
    n_all = np.bincount(inv, minlength=len(d)).astype(float)
    q0 = max(1e-3, min(1 - 1e-3, float(ok[dist <= far].mean())))

    def nll(th: np.ndarray) -> float:
        q, r_m, s_m, eps = expit(th[0]), th[1], math.exp(th[2]), expit(th[3])
        p = np.clip(q * ((1.0 - eps) * ndtr((r_m - d) / s_m) + eps), 1e-12, 1.0 - 1e-12)
        return -float(n_ok @ np.log(p) + (n_all - n_ok) @ np.log1p(-p))

    th0 = np.array([math.log(q0 / (1 - q0)), far, math.log(0.1), math.log(1e-3 / (1 - 1e-3))])
    bounds = [(-12.0, 12.0), (float(d[0]), float(d[-1])), (math.log(0.005), math.log(max(0.01, far / 4))), (-14, -4.6)]
    th = minimize(nll, th0, method="L-BFGS-B", bounds=bounds).x
    return float(th[1]), math.exp(float(th[2]))


def fit_link(frames: dict[str, np.ndarray]) -> dict[str, Any]:
    """The fitted ``link`` section and its goodness of fit."""
    sent = len(frames["t"])
    ok = frames["delivered"].astype(bool)
    if sent < MIN_SENT or ok.sum() < MIN_DELIVERED:
        raise InputError(
            f"too few frames to fit a link: {int(ok.sum())} delivered of {sent} sent; a fit needs at "
            f"least {MIN_DELIVERED} delivered of {MIN_SENT} sent (run longer, or with more vehicles)"
        )
    dist = np.nan_to_num(frames["distance_m"], nan=0.0)
    d_ms = frames["delay_s"][ok] * 1e3
    x = dist[ok]
    link: dict[str, Any] = {}
    # range: where deliveries end (past the 99.9th percentile of their distances, under 1% of the frames
    # arrive), its edge fitted with the blur of distances taken from the recorded trajectory
    far = float(np.percentile(x, 99.9))
    beyond = dist > far
    if beyond.sum() >= 20 and ok[beyond].mean() < 0.01:
        edge_m, blur_m = _edge(dist, ok, far)
        link["range_m"] = round(edge_m, 1)
        # the loss is the stack's own only clearly inside: near the edge, a frame the range cut looks lost
        within = dist < edge_m - 3.0 * blur_m
    else:
        within = np.ones(sent, dtype=bool)
    # delay: distance term, then base and jitter
    slope = 0.0
    if x.std() > 1e-6:
        A = np.column_stack([np.ones_like(x), x])
        coef, res, *_ = np.linalg.lstsq(A, d_ms, rcond=None)
        resid = d_ms - A @ coef
        se = math.sqrt(float(resid @ resid) / max(1, len(x) - 2) / float(((x - x.mean()) ** 2).sum()))
        if coef[1] > 0 and coef[1] > 5 * se and coef[1] * float(np.median(x)) > 1.0:
            slope = float(coef[1])
    r = d_ms - slope * x
    # the shape by quantiles (robust to the few frames a loaded machine holds up: a moment's skew is not):
    # the upper tail against the lower (normal, uniform 1.0; paretonormal 1.6; pareto 6), the tails' spread
    # against the IQR (uniform 1.8, normal 2.4)
    q5, q25, q50, q75, q95 = np.percentile(r, [5, 25, 50, 75, 95])
    iqr = float(q75 - q25)
    tails = float((q95 - q50) / (q50 - q5)) if q50 > q5 else 1.0
    if iqr < 0.05:
        dist_name, base, jitter_ms = None, float(q50), 0.0
    elif tails < 1.3:  # symmetric
        if (q95 - q5) / iqr < 2.1:
            dist_name, base, jitter_ms = "uniform", float(q50), iqr  # (uniform's IQR is its half-width)
        else:
            dist_name, base, jitter_ms = "normal", float(q50), iqr / 1.349
    else:  # right-skewed: netem's pareto or its mix with a normal; those have mean 0, so base is the mean
        dist_name = "pareto" if tails > 3.0 else "paretonormal"
        base, jitter_ms = float(r.mean()), float(r.std())
    delay: dict[str, Any] = {"base_ms": round(max(0.0, base), 3), "jitter_ms": round(jitter_ms, 3)}
    if dist_name:
        delay["distribution"] = dist_name
    if slope > 0:
        delay.update(acoustic=True, sound_speed_mps=round(1000.0 / slope, 1))
    link["delay"] = delay
    # loss, per pair in send order, within range
    losses, goods = [], []
    for s in np.unique(frames["src"]):
        for d in np.unique(frames["dst"]):
            m = (frames["src"] == s) & (frames["dst"] == d) & within
            if m.any():
                order = np.argsort(frames["t"][m], kind="stable")
                lb, lg = _runs(ok[m][order])
                losses.append(lb)
                goods.append(lg)
    lb, lg = np.concatenate(losses), np.concatenate(goods)
    n_in = int(within.sum())
    p_loss = 1.0 - float(ok[within].sum()) / n_in if n_in else 0.0
    mean_lb = float(lb.mean()) if lb.size else 0.0
    if p_loss == 0:
        link["loss"] = {"model": "none"}
        fitted_runs = None
    elif lb.size >= 20 and mean_lb > 1.3 / (1.0 - p_loss):
        r_ge, p_ge = 1.0 / mean_lb, 1.0 / float(lg.mean())
        link["loss"] = {
            "model": "gilbert-elliott",
            "p": round(p_ge, 5),
            "r": round(r_ge, 5),
            "loss_bad": 1.0,
            "loss_good": 0.0,
        }
        fitted_runs = r_ge
    else:
        link["loss"] = {"model": "bernoulli", "p": round(p_loss, 5)}
        fitted_runs = 1.0 - p_loss
    # goodness of fit
    qs = (10, 50, 90, 99)
    rng = np.random.default_rng(0)
    from link.model import jitter

    u = rng.random((20000, 3))
    sim = np.array([jitter(a, b, c, jitter_ms, dist_name) for a, b, c in u]) + max(0.0, base)
    sim = np.maximum(sim, 0.0) + slope * rng.choice(x, size=len(sim))
    good: dict[str, Any] = {
        "delay_ms": {
            f"p{q}": {
                "observed": round(float(np.percentile(d_ms, q)), 3),
                "fitted": round(float(np.percentile(sim, q)), 3),
            }
            for q in qs
        },
        "loss_rate": {"observed": round(p_loss, 5)},
        "loss_runs": {"n": int(lb.size), "mean_observed": round(mean_lb, 3) if lb.size else None},
    }
    if fitted_runs is not None and lb.size:
        good["loss_runs"]["mean_fitted"] = round(1.0 / fitted_runs, 3)
        good["loss_runs"]["share_by_length"] = {
            str(k): {
                "observed": round(float(np.mean(lb == k) if k < 5 else np.mean(lb >= 5)), 4),
                "fitted": round(
                    float((1 - fitted_runs) ** (k - 1) * fitted_runs if k < 5 else (1 - fitted_runs) ** 4), 4
                ),
            }
            for k in range(1, 6)
        }
    return {"link": link, "goodness": good, "frames": {"sent": sent, "delivered": int(ok.sum())}}


def main_fit(run: str | Path) -> int:
    import json

    import yaml

    from swarm_emu.scenario import load_scenario, parse_scenario, scenario_yaml
    from swarm_emu.scenario.load import scenario_to_dict
    from swarm_emu.stack.measure import FRAMES_FILE

    run = Path(run)
    f = run / FRAMES_FILE
    if not f.exists():
        raise InputError(
            f"{run}: no {FRAMES_FILE}: not the run folder of an `up` with link.external (a comms "
            "stack in the loop), or the run did not close"
        )
    from swarm_emu.files import FileRefused, read_npz

    try:
        frames = read_npz(f, MAX_FRAMES_BYTES, FRAME_KEYS, "stack frames file")
    except FileRefused as e:
        raise InputError(str(e)) from None
    out = fit_link(frames)
    sc = load_scenario(run / "scenario.yaml")
    data = scenario_to_dict(sc)
    data["link"] = out["link"]
    data["name"] = f"{sc.name}-fitted"[:64]
    data["description"] = f"{sc.name} with the link fitted to what its comms stack did (swarm-emu fit-link {run})"
    for key in ("transport", "mavlink", "signing"):
        data.pop(key, None)
    fitted = parse_scenario(data)
    (run / "fitted-link.yaml").write_text(
        "# `swarm-emu sim` this file: the run with the stack's fitted link\n" + scenario_yaml(fitted), encoding="utf-8"
    )
    print(yaml.safe_dump({"link": out["link"]}, sort_keys=False).rstrip())
    print(
        json.dumps(
            {"goodness": out["goodness"], "frames": out["frames"], "written": str(run / "fitted-link.yaml")}, indent=1
        )
    )
    return 0

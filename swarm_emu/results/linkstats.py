"""Link decisions as events, their statistics for summary.json, and the link figures.

Every decision is one ``events.jsonl`` line:

    {"event": "link", "t": t_send_s, "src", "dst", "seq", "bytes", "decision": "deliver"|"drop",
     "reason", "delay_s", "distance_m"}

and a frame the model delivered but the receiver had left range of by then
adds a line with reason ``out_of_range_at_arrival`` at its delivery time.
``LinkStats`` counts final fates per ordered pair, with delay p50/p99;
``link_figures`` draws ``link_matrix.png`` (delivery ratio per pair) and
``delay_distance.png`` (modelled delay against distance).
"""

from __future__ import annotations

import json
import math
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any, Iterable

import numpy as np

__all__ = ["link_accounting", "decision_lines", "decision_record", "LinkStats", "link_figures", "aoi_summary"]


def decision_record(d: Any, arrival: bool = False) -> dict[str, Any]:
    if arrival:
        return {"event": "link", "t": d.t_send_s + d.delay_s, "t_send": d.t_send_s, "src": d.src, "dst": d.dst,
                "seq": d.seq, "bytes": d.nbytes, "decision": "drop", "reason": "out_of_range_at_arrival",
                "delay_s": d.delay_s, "distance_m": d.distance_m}
    return {"event": "link", "t": d.t_send_s, "src": d.src, "dst": d.dst, "seq": d.seq, "bytes": d.nbytes,
            "decision": "deliver" if d.delivered else "drop", "reason": d.reason,
            "delay_s": None if math.isnan(d.delay_s) else d.delay_s, "distance_m": d.distance_m}


def decision_lines(decided: Iterable[Any], arrival_drops: Iterable[Any]) -> str:
    """JSONL of decisions, formatted directly (json.dumps per record costs 4x more at 2000 a second)."""
    out = []
    for d in decided:
        delay = "null" if d.delay_s != d.delay_s else repr(d.delay_s)
        out.append(f'{{"event": "link", "t": {d.t_send_s!r}, "src": {d.src}, "dst": {d.dst}, "seq": {d.seq}, '
                   f'"bytes": {d.nbytes}, "decision": "{"deliver" if d.delivered else "drop"}", "reason": "{d.reason}", '
                   f'"delay_s": {delay}, "distance_m": {d.distance_m!r}}}\n')
    out.extend(json.dumps(decision_record(d, arrival=True)) + "\n" for d in arrival_drops)
    return "".join(out)


class LinkStats:
    """Final fate of every frame per ordered pair (src -> dst), from decision records."""

    def __init__(self, windows: list[tuple[float, float]] = ()) -> None:
        self.fates: dict[tuple[int, int], Counter] = defaultdict(Counter)
        # fates of the frames sent inside each window [t0, t1) (the faults'), counted as they are added
        self.windows = [(t0, t1, Counter()) for t0, t1 in windows]
        self.delays: dict[tuple[int, int], list[float]] = defaultdict(list)
        self.scatter: list[tuple[float, float]] = []  # (distance_m, delay_s) of delivered frames (subsampled)

    def add(self, rec: dict[str, Any]) -> None:
        key = (int(rec["src"]), int(rec["dst"]))
        for t0, t1, c in self.windows:
            if t0 - 1e-9 <= rec["t"] < t1 - 1e-9:
                c[rec["reason"]] += 1
        if rec["reason"] == "out_of_range_at_arrival":
            self.fates[key]["delivered"] -= 1
            self.fates[key]["out_of_range_at_arrival"] += 1
            return
        self.fates[key][rec["reason"]] += 1
        if rec["decision"] == "deliver":
            self.delays[key].append(rec["delay_s"])
            if len(self.scatter) < 50000:
                self.scatter.append((rec["distance_m"], rec["delay_s"]))

    def summary(self) -> dict[str, Any]:
        pairs = {}
        total: Counter = Counter()
        for (s, d), c in sorted(self.fates.items()):
            n = sum(c.values())
            dl = self.delays[(s, d)]
            pairs[f"{s}->{d}"] = {
                "frames": n, "delivered": c["delivered"],
                "dropped": {k: v for k, v in sorted(c.items()) if k != "delivered" and v},
                "delivery_ratio": c["delivered"] / n if n else None,
                "delay_p50_ms": 1e3 * float(np.percentile(dl, 50)) if dl else None,
                "delay_p99_ms": 1e3 * float(np.percentile(dl, 99)) if dl else None,
            }
            total.update(c)
        n = sum(total.values())
        all_delays = [x for v in self.delays.values() for x in v]
        return {"frames": n, "delivered": total["delivered"],
                "dropped": {k: v for k, v in sorted(total.items()) if k != "delivered" and v},
                "delivery_ratio": total["delivered"] / n if n else None,
                "delay_p50_ms": 1e3 * float(np.percentile(all_delays, 50)) if all_delays else None,
                "delay_p99_ms": 1e3 * float(np.percentile(all_delays, 99)) if all_delays else None,
                "pairs": pairs}


def aoi_summary(aoi_by_receiver: dict[int, dict[int, Any]]) -> dict[str, Any]:
    """Age of information (s) of each neighbour's state at the steps it was used, per receiver.

    Values are lists of ages (in-process runs) or per-pair summaries {n, mean_s, p99_s, max_s} (vehicle
    processes); the overall p99 of summaries is the largest pair p99.
    """
    pairs: dict[str, Any] = {}
    for r, per in sorted(aoi_by_receiver.items()):
        for s, v in sorted(per.items()):
            if isinstance(v, dict):
                pairs[f"{s}->{r}"] = v
            elif len(v):
                a = np.asarray(v)
                pairs[f"{s}->{r}"] = {"n": int(a.size), "mean_s": float(a.mean()), "p99_s": float(np.percentile(a, 99)),
                                      "max_s": float(a.max())}
    if not pairs:
        return {"mean_s": None, "p99_s": None, "max_s": None, "pairs": pairs}
    n = sum(p["n"] for p in pairs.values())
    return {"mean_s": sum(p["mean_s"] * p["n"] for p in pairs.values()) / n,
            "p99_s": max((p["p99_s"] for p in pairs.values() if p["p99_s"] is not None), default=None),
            "max_s": max(p["max_s"] for p in pairs.values()),
            "pairs": pairs}


def link_figures(folder: Path, stats: LinkStats, ids: list[int]) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    n = len(ids)
    index = {v: i for i, v in enumerate(ids)}
    m = np.full((n, n), np.nan)
    for (s, d), c in stats.fates.items():
        if s in index and d in index:
            tot = sum(c.values())
            m[index[s], index[d]] = c["delivered"] / tot if tot else np.nan
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    im = ax.imshow(m, vmin=0, vmax=1, cmap="viridis")
    ax.set_xticks(range(n), [str(v) for v in ids]) if n <= 20 else None
    ax.set_yticks(range(n), [str(v) for v in ids]) if n <= 20 else None
    ax.set_xlabel("receiver")
    ax.set_ylabel("sender")
    ax.set_title("Delivery ratio per pair")
    fig.colorbar(im, ax=ax, label="delivered / sent")
    fig.tight_layout()
    p = Path(folder) / "link_matrix.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    fig, ax = plt.subplots(figsize=(6, 4))
    if stats.scatter:
        a = np.array(stats.scatter)
        ax.scatter(a[:, 0], 1e3 * a[:, 1], s=4, alpha=0.4)
    ax.set_xlabel("distance at transmit (m)")
    ax.set_ylabel("modelled delay (ms)")
    ax.set_title("Delay vs distance")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    p = Path(folder) / "delay_distance.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


def link_accounting(sent: dict[int, int], heard: dict[int, dict[int, dict[str, int]]]) -> dict[str, Any]:
    """Every directed link's books: ``sent[j]`` state frames made by j; ``heard[i][j]`` receiver i's
    account of j (Node.accounting: admitted, then delivered, dropped by reason, in flight).

    Per pair (key "j->i"): the account, and not_heard = sent - admitted (lost before the link model: in
    transport, a queue, a flood budget; or the receiver stopped first).  ``balanced``: every pair's
    admitted equals delivered + dropped + in flight (copies a duplicate fault made are ``duplicate``,
    on top); the pairs that do not are listed.  ``admitted_over_sent``: the pairs whose receiver admitted
    more frames as j's than j made, and by how many: frames someone else sent in j's name (a spoofer on an
    unsigned link), or copies a comms stack under test made; the books of such a pair balance, and are wrong."""
    pairs: dict[str, dict[str, int]] = {}
    unbalanced = []
    over: dict[str, int] = {}
    totals: dict[str, int] = {}
    for i, by_sender in sorted(heard.items()):
        for j, row in sorted(by_sender.items()):
            row = dict(row)
            fates = sum(v for k, v in row.items() if k not in ("admitted", "duplicate"))  # (a copy is extra)
            if fates != row["admitted"]:
                unbalanced.append(f"{j}->{i}")
            row["not_heard"] = max(0, sent.get(j, row["admitted"]) - row["admitted"])
            if j in sent and row["admitted"] > sent[j]:
                over[f"{j}->{i}"] = row["admitted"] - sent[j]
            pairs[f"{j}->{i}"] = row
            for k, v in row.items():
                totals[k] = totals.get(k, 0) + v
    return {"balanced": not unbalanced, "unbalanced": unbalanced, "admitted_over_sent": over, "sent": {str(k): v for k, v in sorted(sent.items())},
            "totals": totals, "pairs": pairs}

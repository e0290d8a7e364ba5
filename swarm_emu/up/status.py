"""What the orchestrator knows of each vehicle, from their status messages, and how it shows it.

The board reads the status messages from a polled subscription, on the
reader's thread, before answering (``on_status`` takes one message; it may
also be a transport callback: every reader takes the lock).  ``line`` is the
live status line, ``final_table`` the per-vehicle table printed at the end.
"""

from __future__ import annotations

import json
import threading
from typing import Any

import numpy as np

from swarm_emu.results.metrics import spreads
from swarm_emu.scenario.topology import range_edges

__all__ = ["StatusBoard"]


def _num(x: Any) -> float:
    """A status message's count or figure, NaN where it has none."""
    return float(x) if isinstance(x, (int, float)) else float("nan")


class StatusBoard:
    """The orchestrator's view of the vehicles: their latest and final status messages, read from a
    polled subscription, and the progress line and final table made from them."""

    def __init__(self, sc: Any, ids: list[int], source: Any = None):
        self.sc = sc
        self.ids = ids
        self.source = source  # a link.transport.Polled of the status key, or None
        self._latest: dict[int, dict] = {}
        self._ready: set[int] = set()
        self._final: dict[int, dict] = {}
        self._life: dict[int, int] = {}  # vehicle -> the process (life) its status now comes from
        self._lock = threading.Lock()
        # the swarm's health over the run: per time bucket (s), each vehicle's latest (RSS MB, steps,
        # misses, state-age p99 ms, queue drops) from its running status
        self._bucket_s = max(1.0, float(getattr(sc, "duration_s", 100.0)) / 100)
        self._health: dict[int, dict[int, tuple]] = {}

    def on_status(self, key: str, data: bytes) -> None:
        try:
            msg = json.loads(data)
            vid = int(msg["id"])
        except (ValueError, KeyError, TypeError):
            return
        with self._lock:
            if msg.get("life", 0) < self._life.get(vid, 0):  # a killed process's last word, come late
                return
            self._latest[vid] = msg
            self._ready.add(vid)
            rss, t = msg.get("rss_now_mb"), msg.get("t")
            if (
                isinstance(rss, (int, float))
                and isinstance(t, (int, float))
                and msg.get("state") == "running"
                and len(self._health) < 1000
            ):
                self._health.setdefault(int(t // self._bucket_s), {})[vid] = (
                    float(rss),
                    _num(msg.get("steps")),
                    _num(msg.get("misses")),
                    _num(msg.get("age_p99_ms")),
                    _num(msg.get("queue_dropped")),
                )
            if msg.get("final"):
                self._final[vid] = msg

    def memory_series(self) -> dict:
        """The swarm's resident memory over the run: [t (s), mean, max (MB)] per time bucket, and how much
        the mean grew from the first bucket to the last (%): what a soak watches."""
        self.pump()
        with self._lock:
            rows = [
                [k * self._bucket_s, float(np.mean([h[0] for h in v.values()])), max(h[0] for h in v.values())]
                for k, v in sorted(self._health.items())
                if v
            ]
        grew = 100.0 * (rows[-1][1] - rows[0][1]) / rows[0][1] if len(rows) > 1 and rows[0][1] else None
        return {"rss_series_mb": rows, "rss_growth_pct": grew}

    def health_series(self) -> dict:
        """The swarm over the run, per time bucket, from the vehicles' running status: what a soak reads
        to see when, and in whom, a run falls behind.  Each row is [t (s), deadline misses over the
        bucket (% of the steps run in it, all vehicles), the vehicle with the most of them, the worst
        state-age p99 (ms), queue drops in the bucket (all vehicles)]."""
        self.pump()
        with self._lock:
            buckets = [(k, v) for k, v in sorted(self._health.items()) if v]
        rows: list[list] = []
        last: dict[int, tuple[float, float, float]] = {}
        for k, v in buckets:
            steps = misses = drops = 0.0
            worst, worst_vid = 0.0, None  # (none, in a bucket without a miss)
            for vid, (_, st, mi, _, qd) in v.items():
                st0, mi0, qd0 = last.get(vid, (0.0, 0.0, 0.0))
                if st < st0:  # a new process of it (a kill or restart fault) counts from zero
                    st0, mi0, qd0 = 0.0, 0.0, 0.0
                steps, misses, drops = steps + st - st0, misses + mi - mi0, drops + qd - qd0
                share = (mi - mi0) / (st - st0) if st > st0 else 0.0
                if share > worst:
                    worst, worst_vid = share, vid
                last[vid] = (st, mi, qd)
            ages = [h[3] for h in v.values() if h[3] == h[3]]
            rows.append(
                [
                    k * self._bucket_s,
                    round(100.0 * misses / steps, 3) if steps > 0 else None,
                    worst_vid,
                    max(ages) if ages else None,
                    int(drops),
                ]
            )
        return {"columns": ["t_s", "misses_pct", "worst_vehicle", "age_p99_max_ms", "queue_dropped"], "rows": rows}

    def pump(self) -> None:
        """Take in the status messages waiting in ``source``."""
        if self.source is not None:
            for key, data in self.source.poll():
                self.on_status(key, data)

    def detach(self) -> None:
        """Take in what is waiting, then stop reading ``source`` (it is about to close)."""
        self.pump()
        self.source = None

    def forget(self, vid: int, life: int) -> None:
        """A new process (``life``) of ``vid`` is starting: what the last one said is history."""
        self.pump()
        with self._lock:
            self._life[vid] = life
            self._latest.pop(vid, None)
            self._ready.discard(vid)
            self._final.pop(vid, None)

    def ready(self, vid: int) -> bool:
        self.pump()
        with self._lock:
            return vid in self._ready

    def final(self, vid: int) -> dict | None:
        self.pump()
        with self._lock:
            return self._final.get(vid)

    def latest(self, vid: int) -> dict | None:
        self.pump()
        with self._lock:
            return self._latest.get(vid)

    def min_k(self, live: list[int]) -> int:
        self.pump()
        with self._lock:
            ks = [self._latest[v].get("k", 0) for v in live if v in self._latest]
        return min(ks) if ks and len(ks) == len(live) else 0

    def line(self, live: list[int]) -> str:
        self.pump()
        with self._lock:
            msgs = [self._latest[v] for v in live if v in self._latest]
        if not msgs:
            return ""
        eta = np.array([m["eta"] for m in msgs])[None]
        eta_dot = np.array([m["eta_dot"] for m in msgs])[None]
        H = self.sc.offsets[[m["id"] - 1 for m in msgs]]
        fe, _, _ = spreads(eta, eta_dot, H)
        recv, _ = range_edges(eta[0, :, :3], self.sc.link_spec, [m["id"] for m in msgs])
        pairs = len(recv)
        t = min(m["t"] for m in msgs)
        rate = sum(m.get("rx", 0) for m in msgs) / max(t, 1e-9) / len(msgs)
        ages = [m["age_p99_ms"] for m in msgs if m.get("age_p99_ms") is not None]
        misses = sum(m.get("misses", 0) for m in msgs)
        return (
            f"t {t:6.2f} s | {len(msgs)}/{len(self.ids)} vehicles | {pairs} links in range | formation error "
            f"{fe[0]:.3g} m | rx {rate:.0f} frames/s/vehicle | age p99 {max(ages) if ages else 0:.1f} ms | "
            f"misses {misses}"
        )

    def final_table(self, stats: list[dict[str, Any]]) -> str:
        head = f"{'id':>4} {'pid':>8} {'exit':>6} {'steps':>7} {'rx':>8} {'rejected':>9} {'misses':>7} {'age p50 ms':>11} {'age p99 ms':>11}"
        lines = [head]
        for s in stats:
            rej = sum((s.get("rejected") or {}).values())

            def f(x):
                return "-" if x is None else (f"{x:.2f}" if isinstance(x, float) else str(x))

            lines.append(
                f"{s['id']:>4} {s['pid']:>8} {f(s['exit']):>6} {f(s['steps']):>7} {f(s['rx']):>8} {rej:>9} "
                f"{f(s['misses']):>7} {f(s['age_p50_ms']):>11} {f(s['age_p99_ms']):>11}"
            )
        return "\n".join(lines)

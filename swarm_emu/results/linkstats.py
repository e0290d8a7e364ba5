"""Link decisions: their statistics for summary.json, and the link figures.

Every decision is a fixed-size record, ``link.model.DECISION_DTYPE`` (33 bytes): the frame's sample
time, its modelled delay (NaN when dropped), the distance at transmit, src, dst, seq, length, and its
fate as an index into ``link.model.REASONS``.  A frame the model delivered but whose receiver had left
range by its arrival has a second record, reason ``out_of_range_at_arrival``.  A run folder keeps them
all in ``link_decisions.npy`` (``np.load`` opens it; ``read_decisions`` too).  ``LinkStats`` counts
final fates per ordered pair, with delay p50/p99; ``link_figures`` draws ``link_matrix.png`` (delivery
ratio per pair) and ``delay_distance.png`` (modelled delay against distance).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from link.model import DECISION_DTYPE, REASONS

__all__ = [
    "link_accounting",
    "LinkStats",
    "link_figures",
    "aoi_summary",
    "state_age_ms",
    "DECISIONS_FILE",
    "read_decisions",
    "DecisionLog",
]

DECISIONS_FILE = "link_decisions.npy"
_DELIVERED, _ARRIVAL = REASONS.index("delivered"), REASONS.index("out_of_range_at_arrival")
_SCATTER = 50_000  # (distance, delay) points kept for delay_distance.png


def read_decisions(path: Path) -> np.ndarray:
    """A run's link decisions (DECISION_DTYPE rows), mapped from its file, not read into memory."""
    path = Path(path)
    if path.suffix == ".npy":
        return np.load(path, mmap_mode="r") if path.stat().st_size > 128 else np.zeros(0, dtype=DECISION_DTYPE)
    n = path.stat().st_size // DECISION_DTYPE.itemsize  # a vehicle's raw records (a torn tail left out)
    return np.memmap(path, dtype=DECISION_DTYPE, mode="r", shape=(n,)) if n else np.zeros(0, dtype=DECISION_DTYPE)


class DecisionLog:
    """``link_decisions.npy`` written as blocks of records come (nothing held in memory): the records go to
    a raw file (opened at the first) as they come, and ``close`` puts the .npy header in front once their
    count is known.  No records, no file."""

    def __init__(self, folder: Path):
        self.path = Path(folder) / DECISIONS_FILE
        self._raw_path = self.path.with_suffix(".bin")
        self._raw = None
        self.n = 0

    def _open(self):
        if self._raw is None:
            self._raw = open(self._raw_path, "wb")  # noqa: SIM115 - closed in close()
        return self._raw

    def add(self, records: np.ndarray) -> None:
        self._open().write(records.tobytes())
        self.n += len(records)

    def add_file(self, path: Path, each=None) -> None:
        """A vehicle's raw records, copied in blocks of whole records (a torn last record left out), each
        block also handed to ``each`` (LinkStats.add_records) as it goes: the file is read once."""
        size = DECISION_DTYPE.itemsize
        left = path.stat().st_size // size * size
        raw = self._open()
        with open(path, "rb") as f:
            while left:
                block = f.read(min(left, size << 19))
                if len(block) < size:
                    break
                block = block[: len(block) // size * size]
                raw.write(block)
                left -= len(block)
                self.n += len(block) // size
                if each is not None:
                    each(np.frombuffer(block, dtype=DECISION_DTYPE))

    def close(self) -> Path | None:
        if self._raw is None:
            return None
        self._raw.close()
        with open(self.path, "wb") as out:
            np.lib.format.write_array_header_1_0(
                out, {"descr": np.lib.format.dtype_to_descr(DECISION_DTYPE), "fortran_order": False, "shape": (self.n,)}
            )
            with open(self._raw_path, "rb") as raw:
                while block := raw.read(1 << 24):
                    out.write(block)
        self._raw_path.unlink()
        return self.path


class LinkStats:
    """Final fate of every frame per ordered pair (src -> dst), from decision records, a block at a time."""

    def __init__(self, windows: Sequence[tuple[float, float]] = ()) -> None:
        self.fates = np.zeros((256, 256, len(REASONS)), dtype=np.int64)
        # fates of the frames sent inside each window [t0, t1) (the faults'), counted as they are added
        self.windows = [(t0, t1, np.zeros(len(REASONS), dtype=np.int64)) for t0, t1 in windows]
        self._delays: list[tuple[np.ndarray, np.ndarray]] = []  # (pair src * 256 + dst, delay s) of delivered
        self._scatter: list[np.ndarray] = []  # (distance_m, delay_s) of delivered frames, the first _SCATTER
        self._n_scatter = 0

    def add_records(self, rec: np.ndarray) -> None:
        if not len(rec):
            return
        src, dst, reason = rec["src"].astype(np.int64), rec["dst"].astype(np.int64), rec["reason"].astype(np.int64)
        arrival = reason == _ARRIVAL
        t = np.where(arrival, rec["t_send_s"] + rec["delay_s"], rec["t_send_s"])
        for t0, t1, c in self.windows:
            inside = (t0 - 1e-9 <= t) & (t < t1 - 1e-9)
            c += np.bincount(reason[inside], minlength=len(REASONS))
        np.add.at(self.fates, (src, dst, reason), 1)
        if arrival.any():  # delivered by the model, then out of range: no longer delivered
            np.add.at(self.fates, (src[arrival], dst[arrival], _DELIVERED), -1)
        ok = reason == _DELIVERED
        if ok.any():
            self._delays.append(((src[ok] * 256 + dst[ok]).astype(np.int32), rec["delay_s"][ok].astype(np.float64)))
            if self._n_scatter < _SCATTER:
                pts = np.stack([rec["distance_m"][ok], rec["delay_s"][ok]], axis=1)[: _SCATTER - self._n_scatter]
                self._scatter.append(pts)
                self._n_scatter += len(pts)

    @property
    def empty(self) -> bool:
        return not self.fates.any()

    @property
    def scatter(self) -> np.ndarray:
        return np.concatenate(self._scatter) if self._scatter else np.zeros((0, 2))

    def window_fates(self, i: int) -> dict[str, int]:
        """The fates of the frames sent inside window i, by reason."""
        return {REASONS[r]: int(n) for r, n in enumerate(self.windows[i][2]) if n}

    def pair_fates(self) -> dict[tuple[int, int], dict[str, int]]:
        out = {}
        for s, d in zip(*np.nonzero(self.fates.sum(axis=2) != 0)):
            out[(int(s), int(d))] = {REASONS[r]: int(n) for r, n in enumerate(self.fates[s, d]) if n}
        return out

    def summary(self) -> dict[str, Any]:
        if self._delays:
            keys = np.concatenate([k for k, _ in self._delays])
            delays = np.concatenate([d for _, d in self._delays])
            order = np.argsort(keys, kind="stable")
            keys, delays = keys[order], delays[order]
            bounds = np.flatnonzero(np.diff(keys)) + 1
            groups = dict(zip(keys[np.concatenate([[0], bounds])].tolist(), np.split(delays, bounds)))
        else:
            delays, groups = np.zeros(0), {}
        pairs = {}
        for (s, d), c in sorted(self.pair_fates().items()):
            n = sum(c.values())
            dl = groups.get(s * 256 + d)
            delivered = c.get("delivered", 0)
            pairs[f"{s}->{d}"] = {
                "frames": n,
                "delivered": delivered,
                "dropped": {k: v for k, v in sorted(c.items()) if k != "delivered" and v},
                "delivery_ratio": delivered / n if n else None,
                "delay_p50_ms": 1e3 * float(np.percentile(dl, 50)) if dl is not None else None,
                "delay_p99_ms": 1e3 * float(np.percentile(dl, 99)) if dl is not None else None,
            }
        total = self.fates.sum(axis=(0, 1))
        n = int(total.sum())
        dropped = {REASONS[r]: int(v) for r, v in enumerate(total) if r != _DELIVERED and v}
        return {
            "frames": n,
            "delivered": int(total[_DELIVERED]),
            "dropped": dict(sorted(dropped.items())),
            "delivery_ratio": int(total[_DELIVERED]) / n if n else None,
            "delay_p50_ms": 1e3 * float(np.percentile(delays, 50)) if len(delays) else None,
            "delay_p99_ms": 1e3 * float(np.percentile(delays, 99)) if len(delays) else None,
            "pairs": pairs,
        }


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
                pairs[f"{s}->{r}"] = {
                    "n": int(a.size),
                    "mean_s": float(a.mean()),
                    "p99_s": float(np.percentile(a, 99)),
                    "max_s": float(a.max()),
                }
    if not pairs:
        return {"mean_s": None, "p99_s": None, "max_s": None, "pairs": pairs}
    n = sum(p["n"] for p in pairs.values())
    return {
        "mean_s": sum(p["mean_s"] * p["n"] for p in pairs.values()) / n,
        "p99_s": max((p["p99_s"] for p in pairs.values() if p["p99_s"] is not None), default=None),
        "max_s": max(p["max_s"] for p in pairs.values()),
        "pairs": pairs,
    }


def state_age_ms(p50_ms: Sequence[float | None], p99_ms: Sequence[float | None]) -> dict[str, float | None]:
    """The swarm's state age (ms) from each vehicle's p50 and p99 of the ages of the states it used
    (``vehicle.records.AgeLog``: every neighbour's, at every step): the median of the p50s and the largest
    p99, as summary.json gives them for ``up`` (wall clock in real time) and ``sim`` (scenario time)."""
    p50 = [x for x in p50_ms if x is not None]
    p99 = [x for x in p99_ms if x is not None]
    return {
        "state_age_p50_ms": float(np.median(p50)) if p50 else None,
        "state_age_p99_ms": max(p99) if p99 else None,
    }


def link_figures(folder: Path, stats: LinkStats, ids: list[int]) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    n = len(ids)
    index = {v: i for i, v in enumerate(ids)}
    m = np.full((n, n), np.nan)
    for (s, d), c in stats.pair_fates().items():
        if s in index and d in index:
            tot = sum(c.values())
            m[index[s], index[d]] = c.get("delivered", 0) / tot if tot else np.nan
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
    a = stats.scatter
    if len(a):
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
    return {
        "balanced": not unbalanced,
        "unbalanced": unbalanced,
        "admitted_over_sent": over,
        "sent": {str(k): v for k, v in sorted(sent.items())},
        "totals": totals,
        "pairs": pairs,
    }

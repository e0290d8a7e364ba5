"""A comms stack under test, measured from outside: what every vehicle sent (its tlog: each frame with
its send time) against what every vehicle received from the stack (``vehicles/<id>.rx.bin``: each frame
with its kernel receive time), both on this host's wall clock.

Per directed pair j -> i, over j's state frames (ODOMETRY, told apart by their sample time):

    sent          frames j handed to the stack
    delivered     distinct frames of j that reached i intact
    lost          sent - delivered
    duplicated    intact arrivals beyond the first of a frame
    reordered     arrivals of a frame older than one of j's that had already arrived
    corrupted     arrivals claiming j that failed their CRC (a corrupted sysid is counted under the
                  sysid the bytes claim; ``unattributed`` when it claims no vehicle)
    delay         first arrival - send time (one host's clock): p50, p99, max (ms)
    beyond_range  delivered while the two were farther apart than ``link.range_m`` at the send time (the
                  range is the stack's; swarm-emu only checks against it)

``frames`` (written to ``stack_frames.npz``) holds one row per frame and receiver (src, dst, sample time,
delivered, delay, distance): what ``swarm-emu fit-link`` fits, and the link figures' records.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from swarm_emu.files import read_bounded
from swarm_emu.results.runfolder import MAX_RECORD_BYTES, tlog_index
from vehicle.records import RX_DTYPE  # (a vehicle writes these records, and this reads them)

__all__ = ["measure", "sent_frames", "RX_DTYPE", "FRAMES_FILE"]

FRAMES_FILE = "stack_frames.npz"
_OK, _BAD_CRC = 0, 2  # vehicle.framing's codes


def sent_frames(tlog: Path, sysid: int) -> tuple[np.ndarray, np.ndarray]:
    """(sample time us, send time s) of every ODOMETRY of ``sysid`` in its tlog, in send order."""
    data = read_bounded(tlog, MAX_RECORD_BYTES, "tlog") if tlog.exists() else b""
    tus, ts = [], []
    for t, i, _ in tlog_index(data):
        if data[i + 5] == sysid and data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16 == 331:
            plen = data[i + 1]
            tus.append(int.from_bytes(data[i + 10 : i + 10 + min(8, plen)].ljust(8, b"\0"), "little"))
            ts.append(t * 1e-6)
    return np.array(tus, dtype=np.int64), np.array(ts)


def _positions(traj: tuple, ids: list[int]):
    t, got, eta, _ = traj
    col = {int(v): i for i, v in enumerate(got)}
    return t, col, eta[..., :3]


def measure(path: Path, sc, traj: tuple) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(summary.json's ``stack``, the per-frame table) of the run in ``path``; ``traj`` is read_trajectory's."""
    ids = sc.ids
    rng_m = sc.link.range_m
    t_grid, col, pos = _positions(traj, ids)
    sent = {j: sent_frames(path / f"vehicle-{j}.tlog", j) for j in ids}
    pairs: dict[str, dict[str, Any]] = {}
    rows: dict[str, list[Any]] = {k: [] for k in ("src", "dst", "t", "delivered", "delay_s", "distance_m")}
    unattributed = 0
    all_delays = []
    for i in ids:
        f = path / "vehicles" / f"{i}.rx.bin"
        raw = read_bounded(f, MAX_RECORD_BYTES, "receive record") if f.exists() else b""
        rx = np.frombuffer(
            raw[: len(raw) - len(raw) % RX_DTYPE.itemsize], dtype=RX_DTYPE
        )  # (a record cut short: dropped)
        rx = rx[np.argsort(rx["ns"], kind="stable")]
        unattributed += int(((rx["code"] == _BAD_CRC) & ~np.isin(rx["sysid"], ids)).sum())
        for j in ids:
            if j == i:
                continue
            s_tus, s_t = sent[j]
            o = np.argsort(s_tus, kind="stable")
            s_tus, s_t = s_tus[o], s_t[o]
            mine = rx[rx["sysid"] == j]
            good = mine[mine["code"] == _OK]
            corrupted = int((mine["code"] == _BAD_CRC).sum())
            tus, ns = good["tus"], good["ns"]
            first_tus, first_idx = np.unique(tus, return_index=True)  # (each frame's first arrival)
            known = np.isin(first_tus, s_tus)
            first_tus, first_idx = first_tus[known], first_idx[known]
            running = np.maximum.accumulate(tus) if len(tus) else tus
            reordered = int((tus[1:] < running[:-1]).sum()) if len(tus) > 1 else 0
            k = np.searchsorted(s_tus, first_tus)
            delay = ns[first_idx] * 1e-9 - s_t[k]
            delivered_mask = np.zeros(len(s_tus), dtype=bool)
            delivered_mask[k] = True
            d_of = np.full(len(s_tus), np.nan)
            d_of[k] = delay
            # distance at each frame's sample time, from the trajectory (nearest recorded sample)
            ts = s_tus * 1e-6
            dist = np.full(len(s_tus), np.nan)
            if len(t_grid) and j in col and i in col:
                g = np.clip(np.searchsorted(t_grid, ts), 0, len(t_grid) - 1)
                dist = np.linalg.norm(pos[g, col[j]] - pos[g, col[i]], axis=-1)
            n_sent, n_del = len(s_tus), int(len(first_tus))
            beyond = int(np.sum(delivered_mask & (dist > rng_m))) if np.isfinite(rng_m) else 0
            pairs[f"{j}->{i}"] = {
                "sent": n_sent,
                "delivered": n_del,
                "lost": n_sent - n_del,
                "duplicated": int(len(tus) - len(np.unique(tus))),
                "reordered": reordered,
                "corrupted": corrupted,
                "delay_p50_ms": 1e3 * float(np.percentile(delay, 50)) if len(delay) else None,
                "delay_p99_ms": 1e3 * float(np.percentile(delay, 99)) if len(delay) else None,
                "delay_max_ms": 1e3 * float(delay.max()) if len(delay) else None,
                "beyond_range": beyond,
            }
            all_delays.append(delay)
            rows["src"].append(np.full(n_sent, j))
            rows["dst"].append(np.full(n_sent, i))
            rows["t"].append(ts)
            rows["delivered"].append(delivered_mask)
            rows["delay_s"].append(d_of)
            rows["distance_m"].append(dist)
    frames = {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in rows.items()}
    d = np.concatenate(all_delays) if all_delays else np.zeros(0)
    tot = {
        k: sum(p[k] for p in pairs.values())
        for k in ("sent", "delivered", "lost", "duplicated", "reordered", "corrupted", "beyond_range")
    }
    summary = {
        **tot,
        "unattributed_corrupted": unattributed,
        "delivery_ratio": tot["delivered"] / tot["sent"] if tot["sent"] else None,
        "delay_p50_ms": 1e3 * float(np.percentile(d, 50)) if len(d) else None,
        "delay_p99_ms": 1e3 * float(np.percentile(d, 99)) if len(d) else None,
        "delay_max_ms": 1e3 * float(d.max()) if len(d) else None,
        "range_m_checked": rng_m if np.isfinite(rng_m) else None,
        "pairs": pairs,
    }
    return summary, frames


def link_records(frames: dict[str, np.ndarray]) -> np.ndarray:
    """The per-frame table as link decision records (link.model.DECISION_DTYPE, which
    results.linkstats.LinkStats takes): the same link_matrix.png and delay_distance.png as a modelled link's."""
    from link.model import DECISION_DTYPE, REASONS

    ok = frames["delivered"].astype(bool)
    rec = np.zeros(len(ok), dtype=DECISION_DTYPE)
    rec["t_send_s"], rec["src"], rec["dst"] = frames["t"], frames["src"], frames["dst"]
    rec["reason"] = np.where(ok, REASONS.index("delivered"), REASONS.index("lost"))
    rec["delay_s"] = np.where(ok, frames["delay_s"], np.nan)
    dist = np.asarray(frames["distance_m"], dtype=float)
    rec["distance_m"] = np.where(dist == dist, dist, 0.0)
    return rec

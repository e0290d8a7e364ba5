"""Link decisions as binary records: DecisionLog writes link_decisions.npy (numpy opens it as it is), a
vehicle's raw file with a torn tail loses only that, and LinkStats counts fates, windows and delays from
records as the reference (one decision at a time) does."""

from __future__ import annotations

import math

import numpy as np

from link.model import DECISION_DTYPE, REASONS, Decision, decision_rows
from swarm_emu.results.linkstats import DecisionLog, LinkStats, read_decisions


def records(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r = np.zeros(n, dtype=DECISION_DTYPE)
    r["t_send_s"] = np.sort(rng.uniform(0, 10, n))
    r["src"], r["dst"] = rng.integers(1, 8, n), rng.integers(1, 8, n)
    r["seq"], r["nbytes"] = rng.integers(0, 256, n), 245
    r["reason"] = rng.choice([REASONS.index(x) for x in ("delivered", "lost", "out_of_range")], n, p=[0.7, 0.2, 0.1])
    r["delay_s"] = np.where(r["reason"] == 0, rng.uniform(0.01, 0.03, n), np.nan)
    r["distance_m"] = rng.uniform(0, 40, n)
    return r


def test_the_log_is_an_npy_file_numpy_opens_and_nothing_is_lost_but_a_torn_record(tmp_path):
    a, b = records(1000, 1), records(700, 2)
    raw = tmp_path / "7.link.bin"
    raw.write_bytes(b.tobytes() + b.tobytes()[:20])  # a vehicle killed mid-write: a torn last record
    log = DecisionLog(tmp_path)
    log.add(a)
    blocks = []
    log.add_file(raw, blocks.append)  # (read once: the blocks copied are the blocks counted)
    path = log.close()
    assert np.array_equal(np.concatenate(blocks)["seq"], b["seq"])
    got = np.load(path)
    assert got.dtype == DECISION_DTYPE and len(got) == 1700
    assert np.array_equal(got[:1000]["seq"], a["seq"]) and np.array_equal(got[1000:]["t_send_s"], b["t_send_s"])
    assert np.array_equal(read_decisions(raw)["src"], b["src"])  # (the raw file read as it is, torn tail left out)
    assert not (tmp_path / "link_decisions.bin").exists()


def test_no_decisions_no_file(tmp_path):
    assert DecisionLog(tmp_path).close() is None and not list(tmp_path.iterdir())


def test_link_stats_from_blocks_are_those_of_one_decision_at_a_time():
    ds = [
        Decision(int(s), int(d), 0, float(t), 245, r == 0, REASONS[r], float(dl), 3.0)
        for s, d, t, r, dl in zip(*(records(3000, 3)[k] for k in ("src", "dst", "t_send_s", "reason", "delay_s")))
    ]
    arrival = [d for d in ds if d.delivered][:40]  # delivered by the model, out of range on arrival
    rec = decision_rows(ds, arrival)
    whole, blocks = LinkStats([(2.0, 4.0)]), LinkStats([(2.0, 4.0)])
    whole.add_records(rec)
    for i in range(0, len(rec), 333):
        blocks.add_records(rec[i : i + 333])
    a, b = whole.summary(), blocks.summary()
    assert a == b
    n_ok = sum(d.delivered for d in ds)
    assert a["frames"] == len(ds) and a["delivered"] == n_ok - len(arrival)
    assert a["dropped"]["out_of_range_at_arrival"] == len(arrival)
    delays = [d.delay_s for d in ds if d.delivered]
    assert math.isclose(a["delay_p99_ms"], 1e3 * float(np.percentile(delays, 99)))
    inside = [d for d in ds if 2.0 <= d.t_send_s < 4.0] + [d for d in arrival if 2.0 <= d.t_send_s + d.delay_s < 4.0]
    assert sum(whole.window_fates(0).values()) == len(inside)
    pair = f"{ds[0].src}->{ds[0].dst}"
    assert a["pairs"][pair]["frames"] == sum(1 for d in ds if (d.src, d.dst) == (ds[0].src, ds[0].dst))

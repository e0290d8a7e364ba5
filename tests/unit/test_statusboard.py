"""The orchestrator's status board: what it keeps of the vehicles' running status over a run (the
memory and health series a soak reads), from messages as the vehicles send them."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from swarm_emu.up.status import StatusBoard


def _msg(vid, t, steps, misses, age_p99, dropped, rss, life=0, state="running"):
    return json.dumps(
        {
            "id": vid,
            "t": t,
            "state": state,
            "steps": steps,
            "misses": misses,
            "age_p99_ms": age_p99,
            "queue_dropped": dropped,
            "rss_now_mb": rss,
            "life": life,
        }
    ).encode()


def _board(duration_s=100.0):
    return StatusBoard(SimpleNamespace(duration_s=duration_s), [1, 2])  # a bucket a second


def test_the_health_series_counts_each_bucket_s_misses_from_the_steps_run_in_it():
    b = _board()
    b.on_status("k", _msg(1, 0.5, 50, 0, 20.0, 0, 100.0))
    b.on_status("k", _msg(2, 0.6, 50, 5, 30.0, 0, 102.0))
    b.on_status("k", _msg(1, 1.5, 100, 10, 40.0, 3, 104.0))  # vehicle 1: 10 of its 50 steps in this bucket
    b.on_status("k", _msg(2, 1.6, 100, 5, 25.0, 0, 106.0))  # vehicle 2: none of its 50
    cols, rows = b.health_series()["columns"], b.health_series()["rows"]
    assert cols == ["t_s", "misses_pct", "worst_vehicle", "age_p99_max_ms", "queue_dropped"]
    assert rows[0] == [0.0, 5.0, 2, 30.0, 0]  # 5 of 100 steps; vehicle 2 the worst
    assert rows[1] == [1.0, 10.0, 1, 40.0, 3]  # 10 of 100; vehicle 1, whose queue dropped 3
    mem = b.memory_series()
    assert mem["rss_series_mb"] == [[0.0, 101.0, 102.0], [1.0, 105.0, 106.0]]
    assert mem["rss_growth_pct"] == pytest.approx(100 * 4 / 101)


def test_a_new_process_of_a_vehicle_counts_from_zero_and_a_killed_one_s_late_word_is_ignored():
    b = _board()
    b.on_status("k", _msg(1, 0.5, 50, 2, 20.0, 0, 100.0))
    b.forget(1, life=1)  # a restart fault: its new process starts its counters at zero
    b.on_status("k", _msg(1, 0.4, 10, 1, 20.0, 0, 100.0, life=0))  # the old one's last word, come late
    b.on_status("k", _msg(1, 1.5, 40, 4, 20.0, 0, 100.0, life=1))
    rows = b.health_series()["rows"]
    assert rows[1][1] == 10.0  # 4 of its 40 steps, never a negative count against the old process's 50


def test_status_that_is_not_running_or_not_a_number_is_left_out():
    b = _board()
    b.on_status("k", _msg(1, 0.5, 0, 0, None, 0, 100.0, state="ready"))
    b.on_status("k", b"not json")
    b.on_status("k", _msg(1, 0.5, 50, 0, None, 0, 100.0))  # no age yet
    assert b.health_series()["rows"] == [[0.0, 0.0, None, None, 0]]  # no miss: no worst vehicle


def test_bench_soak_s_minutes_read_the_series_as_the_board_wrote_them():
    from swarm_emu.bench.soak import minutes

    b = StatusBoard(SimpleNamespace(duration_s=200.0), [1])  # a bucket each 2 s
    for i in range(100):  # a run whose second minute misses 10 % of its steps and holds more memory
        t = 2.0 * i + 0.5
        misses = 0 if t < 60 else 5 * (min(i, 59) - 29)
        b.on_status("k", _msg(1, t, 100 * (i + 1), misses, 30.0 + (t >= 60), 0, 100.0 + 10 * (60 <= t < 120)))
    rows = minutes({"health_series": b.health_series(), "memory": b.memory_series()})
    assert [r["t_s"] for r in rows] == [0.0, 60.0, 120.0, 180.0]
    assert rows[0]["misses_pct"] == 0.0 and rows[1]["misses_pct"] == 5.0 and rows[2]["misses_pct"] == 0.0
    assert rows[0]["rss_mb"] == 100.0 and rows[1]["rss_mb"] == 110.0 and rows[2]["rss_mb"] == 100.0
    assert rows[0]["age_p99_max_ms"] == 30.0 and rows[1]["age_p99_max_ms"] == 31.0

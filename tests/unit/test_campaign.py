"""Campaign files: the grid, zip and sample expansions, point keys, the errors a user meets, the
expectations, the table and the journal (no cluster here: tests/system/test_sweep.py runs them)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from swarm_emu.campaign.expect import judge, stat_of
from swarm_emu.campaign.load import load_campaign, parse_key_path, set_at
from swarm_emu.campaign.point import run_point
from swarm_emu.campaign.table import Journal, metric_value, read_table, write_table
from swarm_emu.errors import ScenarioError

ROOT = Path(__file__).resolve().parents[2]
SEVEN = (ROOT / "scenarios" / "seven.yaml").as_posix()
PARTITION = (ROOT / "scenarios" / "faults" / "partition-heals.yaml").as_posix()


def _campaign(tmp_path: Path, text: str, name: str = "c.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text.replace("SEVEN", SEVEN).replace("PARTITION", PARTITION), encoding="utf-8")
    return p


def _error(path: Path) -> str:
    with pytest.raises(ScenarioError) as e:
        load_campaign(path)
    return str(e.value)


def test_a_grid_is_every_combination_of_the_axes_times_the_seeds_in_file_order(tmp_path):
    plan = load_campaign(
        _campaign(
            tmp_path,
            """
name: g
scenario: SEVEN
axes:
  link.range_m: [30, 40, 50]
  control.a: {from: 0.5, to: 1.5, step: 0.5}
seeds: 2
""",
        )
    )
    assert plan.axes == {"link.range_m": [30, 40, 50], "control.a": [0.5, 1.0, 1.5]}
    assert len(plan.points) == 3 * 3 * 2
    assert [p.index for p in plan.points] == list(range(18))
    first = plan.points[:3]
    assert [(p.values["link.range_m"], p.values["control.a"], p.seed) for p in first] == [
        (30, 0.5, 7),
        (30, 0.5, 8),
        (30, 1.0, 7),
    ]  # seeds innermost, from the scenario's seed on
    p = plan.points[5]
    assert p.scenario["link"]["range_m"] == p.values["link.range_m"] and p.scenario["control"]["a"] == 1.5
    assert p.scenario["seed"] == p.seed
    assert len({q.key for q in plan.points}) == 18, "each point has a key of its own"
    again = load_campaign(tmp_path / "c.yaml")
    assert [q.key for q in again.points] == [q.key for q in plan.points], "the same file, the same keys"


def test_ranges_keep_integers_linspace_and_zip_pair_values(tmp_path):
    plan = load_campaign(
        _campaign(
            tmp_path,
            """
name: z
scenario: SEVEN
zip: true
axes:
  vehicles.initial.speed_mps: {linspace: [0.0, 2.0, 3]}
  duration_s: {from: 10, to: 30, step: 10}
seeds: [3, 11]
""",
        )
    )
    assert plan.axes["vehicles.initial.speed_mps"] == [0.0, 1.0, 2.0]
    assert plan.axes["duration_s"] == [10, 20, 30] and all(isinstance(v, int) for v in plan.axes["duration_s"])
    assert [(p.values["vehicles.initial.speed_mps"], p.values["duration_s"], p.seed) for p in plan.points] == [
        (0.0, 10, 3),
        (0.0, 10, 11),
        (1.0, 20, 3),
        (1.0, 20, 11),
        (2.0, 30, 3),
        (2.0, 30, 11),
    ]


def test_zip_with_axes_of_unequal_length_names_the_axis(tmp_path):
    msg = _error(
        _campaign(
            tmp_path,
            """
name: z
scenario: SEVEN
zip: true
axes:
  link.range_m: [30, 40]
  control.a: [1.0, 1.1, 1.2]
""",
        )
    )
    assert "axes.control.a" in msg and "as many values as link.range_m (2)" in msg


def test_a_latin_hypercube_uses_each_stratum_once_and_is_drawn_from_its_seed(tmp_path):
    text = """
name: s
scenario: SEVEN
sample: {n: 20, seed: 4}
axes:
  control.a: {linspace: [0.5, 1.5, 2]}
  link.range_m: [30, 40, 50, 60]
"""
    plan = load_campaign(_campaign(tmp_path, text))
    a = np.array([p.values["control.a"] for p in plan.points])
    assert len(a) == 20 and a.min() >= 0.5 and a.max() <= 1.5
    strata = np.floor((a - 0.5) / 1.0 * 20).astype(int)
    assert sorted(strata) == list(range(20)), "every one of the 20 strata holds exactly one point"
    r = [p.values["link.range_m"] for p in plan.points]
    assert {v: r.count(v) for v in set(r)} == {30: 5, 40: 5, 50: 5, 60: 5}
    again = load_campaign(tmp_path / "c.yaml")
    assert [p.values for p in again.points] == [p.values for p in plan.points]
    other = load_campaign(_campaign(tmp_path, text.replace("seed: 4", "seed: 5"), "d.yaml"))
    assert [p.values for p in other.points] != [p.values for p in plan.points]


def test_an_axis_the_scenario_does_not_have_names_the_campaign_file_the_axis_and_the_nearest_key(tmp_path):
    msg = _error(_campaign(tmp_path, "name: e\nscenario: SEVEN\naxes:\n  link.los.p: [0.1]\n"))
    assert msg.startswith(str(tmp_path / "c.yaml")) and "axes.link.los.p" in msg
    assert "unknown key 'los'" in msg and "did you mean 'loss'" in msg


def test_a_value_its_key_refuses_names_the_axis_the_index_and_the_value(tmp_path):
    msg = _error(_campaign(tmp_path, "name: e\nscenario: SEVEN\naxes:\n  link.range_m: [30, -5]\n"))
    assert "axes.link.range_m[1]" in msg and "-5" in msg and "link.range_m" in msg and "must be" in msg


def test_a_key_that_does_not_apply_points_at_the_axis_and_says_what_would(tmp_path):
    msg = _error(_campaign(tmp_path, "name: e\nscenario: SEVEN\naxes:\n  link.loss.p: [0.1]\n"))
    assert "axes.link.loss.p" in msg and "'none'" in msg
    ok = load_campaign(
        _campaign(
            tmp_path,
            "name: e\nscenario: SEVEN\nset: {link.loss.model: bernoulli}\naxes:\n  link.loss.p: [0.1]\n",
            "ok.yaml",
        )
    )
    assert ok.points[0].scenario["link"]["loss"] == {"model": "bernoulli", "p": 0.1}


def test_an_index_past_the_end_of_a_list_is_an_error_before_anything_runs(tmp_path):
    msg = _error(_campaign(tmp_path, "name: e\nscenario: PARTITION\naxes:\n  faults[3].at_s: [4]\n"))
    assert "axes.faults[3].at_s" in msg and "faults has 1 entries" in msg


def test_process_faults_need_an_up_mode_and_the_error_says_so(tmp_path):
    kill = (ROOT / "scenarios" / "faults" / "kill-restart.yaml").as_posix()
    msg = _error(_campaign(tmp_path, f"name: e\nscenario: {kill}\nmode: sim\n"))
    assert "mode" in msg and "'sim'" in msg and "swarm-emu up" in msg
    plan = load_campaign(_campaign(tmp_path, f"name: e\nscenario: {kill}\nmode: lockstep\n", "ok.yaml"))
    assert plan.points[0].scenario["clock"] == "lockstep" and plan.points[0].scenario["mavlink"]["gcs"] == "none"


@pytest.mark.parametrize(
    "text, where, what",
    [
        ("name: e\nscenario: SEVEN\nmode: batch\n", "mode", "sim, lockstep, realtime"),
        ("name: e\nscenario: SEVEN\naxis: {}\n", "axis", "did you mean 'axes'"),
        ("name: e\nscenario: SEVEN\naxes:\n  control.a: {from: 2, to: 1, step: 0.5}\n", "axes.control.a.to", "below"),
        ("name: e\nscenario: SEVEN\naxes:\n  control.a: {from: 1, to: 2, step: 0}\n", "step", "> 0"),
        ("name: e\nscenario: SEVEN\naxes:\n  control.a: []\n", "axes.control.a", "no values"),
        ("name: e\nscenario: SEVEN\naxes:\n  seed: [1, 2]\n", "axes.seed", "seeds:"),
        ("name: e\nscenario: missing.yaml\n", "scenario", "is not a file"),
        ("name: e\nscenario: SEVEN\nseeds: [1, 1]\n", "seeds", "twice"),
        ("name: e\nscenario: SEVEN\nexpect:\n  - {name: x, metric: passed}\n", "expect[0].at_least", "needs a bound"),
        ("name: e\nscenario: PARTITION\nmetrics: [faults.nope.recovery_s]\n", "metrics[0]", "split"),
        ("name: e\nscenario: SEVEN\naxes:\n  'link..x': [1]\n", "axes.link..x", "not a scenario key path"),
    ],
)
def test_campaign_errors_name_the_key_the_value_and_what_is_valid(tmp_path, text, where, what):
    msg = _error(_campaign(tmp_path, text))
    assert where in msg and what in msg, msg


def test_smoke_keeps_each_axis_first_and_last_value_and_one_seed(tmp_path):
    p = _campaign(
        tmp_path,
        "name: s\nscenario: SEVEN\nseeds: 4\naxes:\n  link.range_m: [20, 30, 40, 50]\n"
        "  control.a: {from: 0.5, to: 1.5, step: 0.25}\n",
    )
    full, smoke = load_campaign(p), load_campaign(p, smoke=True)
    assert len(full.points) == 4 * 5 * 4 and len(smoke.points) == 4
    assert smoke.axes == {"link.range_m": [20, 50], "control.a": [0.5, 1.5]}
    assert {q.key for q in smoke.points} <= {q.key for q in full.points}, "a smoke run's rows serve --resume"


def test_key_paths_and_writing_into_plain_data():
    assert parse_key_path("faults[0].until_s") == ("faults", 0, "until_s")
    assert parse_key_path("a..b") is None and parse_key_path("[0]") is None
    d = {"link": {}, "faults": [{"at_s": 1}]}
    assert set_at(d, ("link", "loss", "p"), 0.1) is None and d["link"]["loss"] == {"p": 0.1}
    assert set_at(d, ("faults", 0, "at_s"), 5) is None and d["faults"][0]["at_s"] == 5
    assert "1 entries" in set_at(d, ("faults", 2, "at_s"), 5)
    assert "not a mapping" in set_at(d, ("faults", 0, "at_s", "x"), 5)


def _plan_rows(tmp_path):
    plan = load_campaign(
        _campaign(
            tmp_path,
            "name: j\nscenario: SEVEN\nseeds: 3\naxes:\n  link.range_m: [30, 60]\n"
            "expect:\n"
            "  - {name: all, stat: share, at_least: 0.5}\n"
            "  - {name: cells, metric: convergence_time_s, stat: max, at_most: 10, "
            "per: cell}\n"
            "  - {name: wide, metric: convergence_time_s, stat: median, at_most: 10, "
            "where: {link.range_m: 60}}\n",
        )
    )
    rows = [
        {
            "point": p.index,
            "link.range_m": p.values["link.range_m"],
            "seed": p.seed,
            "passed": p.index != 0,
            "convergence_time_s": [12.0, 8.0, None, 5.0, 6.0, 7.0][p.index],
        }
        for p in plan.points
    ]
    return plan, rows


def test_expectations_are_judged_per_cell_and_where_they_match(tmp_path):
    plan, rows = _plan_rows(tmp_path)
    cases = {c["name"]: c for c in judge(plan, rows)}
    assert cases["all"]["passed"] and math.isclose(cases["all"]["actual"], 5 / 6)
    cells = cases["cells"]
    assert not cells["passed"]
    assert {c["cell"] for c in cells["failed_cells"]} == {"link.range_m=30"}, "12 s > 10 s, and a missing value"
    assert cells["failed_cells"][0]["missing"] == 1
    assert cases["wide"]["passed"] and cases["wide"]["actual"] == 6.0


def test_stats_of_values():
    assert stat_of("share", [True, False, True, True]) == 0.75
    assert stat_of("p95", list(range(101))) == 95.0
    assert stat_of("median", [3, 1, 2]) == 2.0 and stat_of("mean", []) is None


def test_metric_values_from_a_summary():
    s = {
        "convergence_time_s": 9.5,
        "link_accounting": {"totals": {"admitted": 200, "delivered": 150}},
        "faults": [{"name": "split", "recovery_s": 4.2}, {"name": "split.b", "recovery_s": 1.0}],
        "min_separation_m": "inf",
        "connectivity": {"series": [[0, 1, 1]]},
    }
    assert metric_value(s, "convergence_time_s") == 9.5
    assert metric_value(s, "delivered_share") == 0.75
    assert metric_value(s, "faults.split.recovery_s", ["split", "split.b"]) == 4.2
    assert metric_value(s, "faults.split.b.recovery_s", ["split", "split.b"]) == 1.0
    assert metric_value(s, "min_separation_m") == math.inf
    assert metric_value(s, "nope.x") is None and metric_value(None, "passed") is None
    assert json.loads(metric_value(s, "connectivity.series")) == [[0, 1, 1]]


def test_the_table_holds_the_rows_in_point_order_with_typed_columns(tmp_path):
    rows = [
        {"point": 1, "a": 0.5, "passed": False, "status": "error", "error": "boom", "n": None},
        {"point": 0, "a": 1, "passed": True, "status": "ok", "error": None, "n": 3},
    ]
    write_table(tmp_path / "t.parquet", rows, ["point", "a", "passed", "status", "error", "n"], {"k": "v"})
    cols, meta = read_table(tmp_path / "t.parquet")
    assert cols == {
        "point": [0, 1],
        "a": [1.0, 0.5],
        "passed": [True, False],
        "status": ["ok", "error"],
        "error": [None, "boom"],
        "n": [3, None],
    }
    assert meta["k"] == "v"
    import pyarrow.parquet as pq

    schema = pq.read_schema(tmp_path / "t.parquet")
    assert str(schema.field("a").type) == "double" and str(schema.field("error").type) == "string"


def test_the_journal_keeps_every_whole_row_and_leaves_a_torn_tail_out(tmp_path):
    with Journal(tmp_path) as j:
        j.add({"point": 0, "scenario_hash": "aa", "status": "ok"})
        j.add({"point": 1, "scenario_hash": "bb", "status": "error"})
    with open(tmp_path / "points.jsonl", "a") as f:
        f.write('{"point": 2, "scenario_ha')  # a crash mid-line
    rows = Journal(tmp_path).read()
    assert sorted(rows) == ["aa", "bb"] and rows["bb"]["status"] == "error"


def test_a_point_that_fails_is_its_row_not_an_exception():
    out = run_point(
        {
            "index": 3,
            "key": "k",
            "mode": "sim",
            "scenario": {"name": "broken"},
            "keep": "summary",
            "folder": "/nonexistent",
        }
    )
    assert out["status"] == "error" and "ScenarioError" in out["error"] and out["summary"] is None
    assert out["index"] == 3 and out["wall_time_s"] >= 0


def test_every_shipped_campaign_is_valid_and_matches_the_json_schema():
    import jsonschema

    from swarm_emu.campaign.spec import json_schema
    from swarm_emu.scenario.yamlsrc import load_yaml

    schema = json_schema()
    shipped = sorted((ROOT / "campaigns").glob("*.yaml"))
    assert len(shipped) >= 5
    for p in shipped:
        value, _ = load_yaml(p)
        jsonschema.validate(value, schema)
        plan = load_campaign(p)
        assert plan.points and plan.campaign.expect, f"{p.name} states its expectations"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"name": "x", "scenario": "s.yaml", "mode": "batch"}, schema)


def test_the_campaign_key_is_made_once_private_and_stands_in_the_axis_as_written(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    p = _campaign(
        tmp_path,
        "name: keyed\nscenario: SEVEN\nset: {transport: mavlink}\naxes:\n"
        "  signing.key_file: [null, '{campaign_key}']\n",
    )
    plan = load_campaign(p)
    key = tmp_path / "cache" / "swarm-emu" / "campaign-keys" / "keyed.key"
    assert key.is_file() and (key.stat().st_mode & 0o777) == 0o600
    first = key.read_text()
    assert [q.values["signing.key_file"] for q in plan.points] == [None, "{campaign_key}"]
    assert "key_file" not in plan.points[0].scenario["signing"]
    assert plan.points[1].scenario["signing"]["key_file"] == str(key)
    load_campaign(p)
    assert key.read_text() == first, "never replaced"


def test_the_embedded_cluster_never_holds_more_vehicles_than_the_host(tmp_path):
    from swarm_emu.campaign.runner import VEHICLES_PER_CORE, _embedded_workers

    kill = (ROOT / "scenarios" / "faults" / "kill-restart.yaml").as_posix()
    lock = load_campaign(_campaign(tmp_path, f"name: l\nscenario: {kill}\nmode: lockstep\n"))
    n, each = _embedded_workers(lock, None, 2)
    assert n == 2 and each == VEHICLES_PER_CORE and n * each <= 2 * VEHICLES_PER_CORE
    big = load_campaign(
        _campaign(
            tmp_path,
            f"name: b\nscenario: {kill}\nmode: lockstep\n"
            "set: {formation.shape: circle}\naxes:\n  vehicles.count: [7, 40]\n",
            "b.yaml",
        )
    )
    assert _embedded_workers(big, None, 2) == (1, 40), "a 40-vehicle point: one at a time on 2 cores"
    rt = load_campaign(_campaign(tmp_path, f"name: r\nscenario: {kill}\nmode: realtime\n", "r.yaml"))
    assert _embedded_workers(rt, 4, 2)[0] == 1, "a realtime point has the host to itself"
    sim = load_campaign(_campaign(tmp_path, "name: s\nscenario: SEVEN\n", "s.yaml"))
    assert _embedded_workers(sim, None, 2) == (2, 0) and _embedded_workers(sim, 3, 2) == (3, 0)


def test_a_value_that_breaks_a_rule_of_another_key_is_blamed_on_its_axis(tmp_path):
    msg = _error(_campaign(tmp_path, "name: e\nscenario: SEVEN\naxes:\n  vehicles.count: [7, 12]\n"))
    assert "axes.vehicles.count[1]" in msg and "12" in msg and "formation.shape" in msg and "yuan-v7" in msg


def test_a_point_whose_worker_died_too_often_is_a_failed_row_that_says_why():
    from distributed.scheduler import KilledWorker

    from swarm_emu.campaign.runner import ALLOWED_FAILURES, _failed

    class Point:
        key = "0123456789abcdef"

    out = _failed(Point(), KilledWorker("point-0123456789abcdef-00ff00ff", "tcp://127.0.0.1:1", ALLOWED_FAILURES + 1))
    assert out["key"] == "0123456789abcdef" and out["status"] == "failed" and out["summary"] is None
    assert f"died {ALLOWED_FAILURES + 1} times" in out["error"]

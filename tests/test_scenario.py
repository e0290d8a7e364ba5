"""Scenario loading: every class of bad input gets one clear error (file, key path, value, valid, nearest)."""

import copy

import pytest
import yaml

from swarm_emu.cli import main
from swarm_emu.errors import ScenarioError
from swarm_emu.scenario import load_scenario, parse_scenario, scenario_to_dict
from tests.conftest import SCENARIOS

ALL = sorted(SCENARIOS.glob("*.yaml"))


@pytest.mark.parametrize("path", ALL, ids=lambda p: p.name)
def test_every_shipped_scenario_validates_and_round_trips(path):
    sc = load_scenario(path)
    again = parse_scenario(yaml.safe_load(yaml.safe_dump(scenario_to_dict(sc))))
    assert again.with_(source=sc.source) == sc


def expect_error(write_yaml, data, *fragments, capsys=None):
    p = write_yaml(data)
    with pytest.raises(ScenarioError) as e:
        load_scenario(p)
    msg = str(e.value)
    assert str(p) in msg
    for f in fragments:
        assert f in msg, msg
    return msg


def test_unknown_key_names_path_and_nearest(write_yaml, base_scenario):
    base_scenario["link"]["rnage_m"] = 30
    msg = expect_error(write_yaml, base_scenario, "link.rnage_m", "unknown key", "range_m", "did you mean 'range_m'")
    assert "valid:" in msg


def test_unknown_top_level_key(write_yaml, base_scenario):
    base_scenario["duraton_s"] = 3
    expect_error(write_yaml, base_scenario, "duraton_s", "did you mean 'duration_s'")


def test_wrong_type(write_yaml, base_scenario):
    base_scenario["rate_hz"] = "fast"
    expect_error(write_yaml, base_scenario, "rate_hz", "'fast'", "must be a number")


def test_out_of_range(write_yaml, base_scenario):
    base_scenario["link"]["range_m"] = -3
    expect_error(write_yaml, base_scenario, "link.range_m", "-3", "must be > 0")
    base_scenario["link"]["range_m"] = 30
    base_scenario["control"] = {"chi_x": 1.5}
    expect_error(write_yaml, base_scenario, "control.chi_x", "1.5", "< 1")


def test_bad_choice_lists_valid(write_yaml, base_scenario):
    base_scenario["formation"]["shape"] = "circel"
    expect_error(write_yaml, base_scenario, "formation.shape", "'circel'", "valid:", "circle", "did you mean 'circle'")


def test_duplicate_key_is_an_error_with_both_lines(write_yaml):
    msg = expect_error(write_yaml, """\
        name: d
        duration_s: 5
        duration_s: 9
        vehicles: {count: 2, initial: {box_m: [[0, 0, 0], [1, 1, 1]]}}
        formation: {shape: line}
        """, "duplicate key 'duration_s'", "first on line 2")
    assert ":3:" in msg


def test_yaml11_boolean_trap(write_yaml):
    expect_error(write_yaml, """\
        name: b
        duration_s: 5
        vehicles: {count: 2, initial: {box_m: [[0, 0, 0], [1, 1, 1]]}}
        formation: {shape: line}
        link: {delay: {acoustic: no}}
        """, "link.delay.acoustic", "YAML 1.1 boolean", "write true or false")


def test_yaml11_octal_trap(write_yaml):
    expect_error(write_yaml, """\
        name: o
        seed: 014550
        duration_s: 5
        vehicles: {count: 2, initial: {box_m: [[0, 0, 0], [1, 1, 1]]}}
        formation: {shape: line}
        """, "seed", "octal", "14550")


def test_yaml12_exponent_float_is_a_number(write_yaml, base_scenario):
    text = yaml.safe_dump(base_scenario).replace("range_m: 50", "range_m: 5e1")
    assert "5e1" in text
    assert load_scenario(write_yaml(text)).link.default.range_m == 50.0


def test_missing_file_and_empty_and_bad_yaml(tmp_path, write_yaml):
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(tmp_path / "nope.yaml")
    with pytest.raises(ScenarioError, match="empty"):
        load_scenario(write_yaml("", "empty.yaml"))
    with pytest.raises(ScenarioError, match="not valid YAML"):
        load_scenario(write_yaml("name: [unclosed\n", "bad.yaml"))


def test_missing_required_key(write_yaml, base_scenario):
    del base_scenario["duration_s"]
    expect_error(write_yaml, base_scenario, "duration_s", "is required")


def test_formation_count_mismatch(write_yaml, base_scenario):
    base_scenario["formation"] = {"offsets_m": [[0, 0, 0], [1, 0, 0]]}
    expect_error(write_yaml, base_scenario, "formation.offsets_m", "vehicles.count = 4")
    base_scenario["formation"] = {"shape": "yuan-v7"}
    expect_error(write_yaml, base_scenario, "formation.shape", "exactly 7")


def test_bad_run_name(write_yaml, base_scenario):
    base_scenario["name"] = "a*b"
    expect_error(write_yaml, base_scenario, "name", "'a*b'", "A-Z a-z 0-9 _ -")


def test_unsupported_features_are_errors_not_ignored(write_yaml, base_scenario):
    b = copy.deepcopy(base_scenario)
    b["faults"] = [{"kill": 1, "at_s": 3}]
    expect_error(write_yaml, b, "faults", "not supported")


@pytest.mark.parametrize("case", ["unknown", "type", "range", "dup", "bool", "octal", "missing"])
def test_cli_validate_exits_2_with_one_line_and_no_traceback(case, tmp_path, capsys, base_scenario):
    p = tmp_path / "s.yaml"
    good = yaml.safe_dump(base_scenario, sort_keys=False)
    text = {
        "unknown": good.replace("range_m:", "rnge_m:"),
        "type": good.replace("rate_hz: 50", "rate_hz: fast"),
        "range": good.replace("range_m: 50", "range_m: -1"),
        "dup": good + "seed: 4\n",
        "bool": good + "description: x\nclock: no\n",
        "octal": good.replace("seed: 3", "seed: 0123"),
        "missing": None,
    }[case]
    if text is not None:
        p.write_text(text)
    code = main(["validate", str(p)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("error: ") and str(p) in err
    assert "Traceback" not in err and err.count("\n") == 1


def test_initial_box_that_cannot_connect_is_an_error(write_yaml, base_scenario):
    base_scenario["vehicles"]["initial"]["box_m"] = [[0, 0, 0], [1000, 1000, 1000]]
    base_scenario["link"]["range_m"] = 5
    from swarm_emu.scenario import initial_states

    sc = load_scenario(write_yaml(base_scenario))
    with pytest.raises(ScenarioError, match="connected graph"):
        initial_states(sc)

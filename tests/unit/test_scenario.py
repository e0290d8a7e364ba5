"""Scenario loading: every class of bad input gets one clear error (file, key path, value, valid, nearest)."""

import copy

import pytest
import yaml

from swarm_emu.cli import main
from swarm_emu.errors import ScenarioError
from swarm_emu.scenario import load_scenario, parse_scenario, scenario_to_dict
from tests.conftest import SCENARIOS

ALL = sorted(SCENARIOS.rglob("*.yaml"))  # every shipped scenario, those in faults/, attacks/ and stack/ too


@pytest.mark.parametrize("path", ALL, ids=lambda p: p.relative_to(SCENARIOS).as_posix())
def test_every_shipped_scenario_validates_and_round_trips(path):
    sc = load_scenario(path)
    again = parse_scenario(yaml.safe_load(yaml.safe_dump(scenario_to_dict(sc))))
    assert again == sc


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
    msg = expect_error(
        write_yaml,
        """\
        name: d
        duration_s: 5
        duration_s: 9
        vehicles: {count: 2, initial: {box_m: [[0, 0, 0], [1, 1, 1]]}}
        formation: {shape: line}
        """,
        "duplicate key 'duration_s'",
        "first on line 2",
    )
    assert ":3:" in msg


def test_yaml11_boolean_trap(write_yaml):
    expect_error(
        write_yaml,
        """\
        name: b
        duration_s: 5
        vehicles: {count: 2, initial: {box_m: [[0, 0, 0], [1, 1, 1]]}}
        formation: {shape: line}
        link: {delay: {acoustic: no}}
        """,
        "link.delay.acoustic",
        "YAML 1.1 boolean",
        "write true or false",
    )


def test_yaml11_octal_trap(write_yaml):
    expect_error(
        write_yaml,
        """\
        name: o
        seed: 014550
        duration_s: 5
        vehicles: {count: 2, initial: {box_m: [[0, 0, 0], [1, 1, 1]]}}
        formation: {shape: line}
        """,
        "seed",
        "octal",
        "14550",
    )


def test_yaml12_exponent_float_is_a_number(write_yaml, base_scenario):
    text = yaml.safe_dump(base_scenario).replace("range_m: 50", "range_m: 5e1")
    assert "5e1" in text
    assert load_scenario(write_yaml(text)).link.range_m == 50.0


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
    expect_error(write_yaml, b, "faults[0].type", "is required")
    b["faults"] = [{"type": "explode", "vehicles": [1], "at_s": 3}]
    expect_error(write_yaml, b, "faults[0].type", "blackout", "kill", "spoof")


def test_sim_refuses_process_faults_and_up_the_ones_its_clock_or_transport_cannot_run(write_yaml, base_scenario):
    from swarm_emu.scenario.faultspec import check_runnable
    from swarm_emu.sim import simulate

    b = copy.deepcopy(base_scenario)
    b["faults"] = [{"type": "blackout", "vehicles": [2], "at_s": 1}, {"type": "kill", "vehicles": [1], "at_s": 3}]
    sc = load_scenario(write_yaml(b))
    with pytest.raises(ScenarioError) as e:
        simulate(sc)
    assert "faults[1].type: 'kill'" in str(e.value) and "swarm-emu up" in str(e.value)
    check_runnable(sc, "up")  # (up runs it)
    b["faults"] = [{"type": "freeze", "vehicles": [1], "at_s": 1, "duration_s": 1}]
    b["clock"] = "lockstep"
    with pytest.raises(ScenarioError, match=r"faults\[0\]\.type: 'freeze': needs clock: realtime"):
        check_runnable(load_scenario(write_yaml(b)), "up")
    b["faults"] = [{"type": "spoof", "sysid": 3, "at_s": 1, "duration_s": 1}]
    with pytest.raises(ScenarioError, match="needs transport: mavlink"):
        check_runnable(load_scenario(write_yaml(b)), "up")
    b["faults"] = [{"type": "spoof", "sysid": 3, "at_s": 1, "to": [1, 9]}]
    expect_error(write_yaml, b, "faults[0].to[1]", "9", "is not a vehicle id")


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


# -- one declaration: keys that do not apply, the schema, the resolved form, overrides -------------

INAPPLICABLE = [
    ({"loss": {"model": "bernoulli", "p": 0.1, "r": 0.5}}, "link.loss.r", "for loss model 'bernoulli'"),
    ({"loss": {"model": "bernoulli", "p": 0.1, "loss_start_m": 3}}, "link.loss.loss_start_m", "valid: p"),
    ({"loss": {"model": "none", "p": 0.1}}, "link.loss.p", "for loss model 'none'"),
    ({"loss": {"model": "range", "loss_start_m": 3, "loss_bad": 0.5}}, "link.loss.loss_bad", "loss_at_range"),
    (
        {"loss": {"model": "gilbert-elliott", "p": 0.1, "r": 0.3, "loss_at_range": 1}},
        "link.loss.loss_at_range",
        "loss_bad",
    ),
    ({"delay": {"distribution": "normal"}}, "link.delay.distribution", "only when jitter_ms > 0"),
    ({"delay": {"sound_speed_mps": 1400}}, "link.delay.sound_speed_mps", "only when acoustic"),
    ({"queue_frames": 4}, "link.queue_frames", "only with a modem"),
    ({"pairs": [{"src": 1, "queue_frames": 4}]}, "link.pairs[0].queue_frames", "only with a modem"),
    (
        {"pairs": [{"src": 1, "delay": {"distribution": "pareto"}}]},
        "link.pairs[0].delay.distribution",
        "only when jitter_ms > 0",
    ),
]


@pytest.mark.parametrize("link,where,fragment", INAPPLICABLE, ids=lambda x: x if isinstance(x, str) else None)
def test_keys_that_do_not_apply_to_the_choice_are_errors(write_yaml, base_scenario, link, where, fragment):
    base_scenario["link"].update(link)
    expect_error(write_yaml, base_scenario, where, fragment)


def test_unit_m_does_not_apply_to_explicit_offsets(write_yaml, base_scenario):
    base_scenario["formation"] = {"offsets_m": [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], "unit_m": 2}
    expect_error(write_yaml, base_scenario, "formation.unit_m", "applies only to a shape")


def test_a_key_that_applies_gets_its_default_only_then(write_yaml, base_scenario):
    base_scenario["link"].update({"delay": {"jitter_ms": 2, "acoustic": True}, "bit_rate_bps": 9600})
    link = load_scenario(write_yaml(base_scenario)).link
    assert (link.delay.distribution, link.delay.sound_speed_mps, link.queue_frames) == ("uniform", 1500.0, 16)
    plain = load_scenario(SCENARIOS / "seven.yaml")
    assert (plain.link.delay.distribution, plain.link.delay.sound_speed_mps, plain.link.queue_frames) == (None,) * 3
    assert "distribution" not in scenario_to_dict(plain)["link"]["delay"]


def test_a_pair_inherits_the_links_delay_keys_and_drops_what_no_longer_applies(write_yaml, base_scenario):
    base_scenario["link"].update(
        {
            "delay": {"base_ms": 30, "jitter_ms": 5, "distribution": "normal"},
            "pairs": [{"src": 1, "delay": {"jitter_ms": 0}}, {"src": 2, "delay": {"base_ms": 1}}],
        }
    )
    spec = load_scenario(write_yaml(base_scenario)).link_spec
    assert spec.params(1, 3).delay == type(spec.default.delay)(base_ms=30.0, jitter_ms=0.0)
    assert spec.params(2, 3).delay == type(spec.default.delay)(base_ms=1.0, jitter_ms=5.0, distribution="normal")


@pytest.fixture(scope="module")
def schema_validator():
    """The scenario's JSON Schema, checked once, and a validator of it (jsonschema.validate checks the
    schema and builds a validator on every call: most of a second each)."""
    import jsonschema  # (the test extra: never skipped)

    from swarm_emu.scenario import json_schema

    schema = json_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


@pytest.mark.parametrize("path", ALL, ids=lambda p: p.relative_to(SCENARIOS).as_posix())
def test_the_json_schema_accepts_every_shipped_scenario_and_its_resolved_form(path, schema_validator):
    from swarm_emu.scenario.yamlsrc import load_yaml

    schema_validator.validate(load_yaml(path)[0])
    schema_validator.validate(scenario_to_dict(load_scenario(path)))


def test_the_json_schema_refuses_what_the_loader_refuses(base_scenario, schema_validator):
    import jsonschema

    for bad in ({"rnage_m": 3}, {"loss": {"model": "bernoulli", "p": 0.1, "r": 0.2}}, {"range_m": -1}):
        data = copy.deepcopy(base_scenario)
        data["link"] = bad
        with pytest.raises(jsonschema.ValidationError):
            schema_validator.validate(data)
    props = schema_validator.schema["$defs"]["Link"]["properties"]
    assert "communication range" in props["range_m"]["description"] and props["range_m"]["default"] == ".inf"


def test_schema_command_prints_it_and_writes_a_file(tmp_path, capsys):
    import json

    assert main(["schema"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["title"] == "swarm-emu scenario" and "Scenario" in printed["$defs"]
    assert main(["schema", "--out", str(tmp_path / "s.json")]) == 0
    assert json.loads((tmp_path / "s.json").read_text()) == printed
    assert main(["schema", "--out", str(tmp_path / "no" / "such" / "dir.json")]) == 2


@pytest.mark.parametrize("path", ALL, ids=lambda p: p.relative_to(SCENARIOS).as_posix())
def test_the_child_gets_the_very_scenario(path):
    import json

    import numpy as np

    from swarm_emu.scenario.vehicles import child_config, from_child_config, node_config

    sc = load_scenario(path)
    cfg = json.loads(json.dumps(child_config(sc, 1, np.zeros(6), np.zeros(6), endpoint="tcp/127.0.0.1:1", folder=".")))
    child_sc, ncfg = from_child_config(cfg)
    assert child_sc == sc and ncfg == node_config(sc, 1, sc.clock)
    assert "clock" not in cfg and "run" not in cfg  # the clock and the run name travel once: in the scenario


@pytest.mark.parametrize(
    "flag,value,fragment",
    [
        ("--duration-s", "inf", "must be a finite number"),
        ("--duration-s", "-1", "must be > 0"),
        ("--duration-s", "2e6", "must be <= 1e+06"),
        ("--seed", "-3", "must be >= 0"),
    ],
)
def test_command_line_overrides_have_the_bounds_of_their_keys(flag, value, fragment, capsys, tmp_path):
    code = main(["sim", str(SCENARIOS / "seven.yaml"), flag, value, "--out", str(tmp_path / "r"), "-q"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith(f"error: {flag}: ") and fragment in err and err.count("\n") == 1
    assert not (tmp_path / "r").exists()


def test_each_fault_vocabulary_is_derived_from_the_one_declaration():
    from typing import get_args

    from link.model import FAULT_KINDS
    from swarm_emu.scenario import faultspec as fs
    from vehicle.faults import LIVE

    tags = [c.__struct_config__.tag for c in get_args(fs.Fault)]
    kinds = (fs.LINK_FAULTS, fs.VEHICLE_FAULTS, fs.PROCESS_FAULTS, fs.ADVERSARY_FAULTS)
    assert sorted(sum(kinds, ())) == sorted(tags) == sorted(fs.FAULT_TYPES)  # each kind in exactly one list
    assert fs.LINK_FAULTS == FAULT_KINDS  # the link model's own vocabulary, the same
    assert set(fs.LIVE_LINK_FAULTS) < set(fs.LINK_FAULTS) and set(fs.VEHICLE_FAULTS) < set(LIVE)

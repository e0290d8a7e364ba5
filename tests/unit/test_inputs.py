"""Every input bounded and named: YAML bombs and huge files, --out, endpoints, numbers, offsets.

Each is the CLI as a user runs it (in-process main()): one line on stderr naming what is wrong, exit 2,
and nothing of a previous run lost.
"""

import copy

import pytest

from swarm_emu.cli import main
from swarm_emu.scenario.yamlsrc import MAX_BYTES, MAX_NODES
from tests.conftest import SCENARIOS, exit_of

SEVEN = str(SCENARIOS / "seven.yaml")


def one_line_error(capsys, *fragments):
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    for f in fragments:
        assert f in err, err
    return err


def test_a_billion_laughs_fails_fast_naming_the_file(tmp_path, capsys):
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for k in range(1, 9):
        prev, cur = chr(ord("a") + k - 1), chr(ord("a") + k)
        lines.append(f"{cur}: &{cur} [{','.join(['*' + prev] * 9)}]")
    p = tmp_path / "laughs.yaml"
    p.write_text("\n".join(lines) + "\n")
    assert p.stat().st_size < 400  # the 354-byte file: 9^9 values expanded
    assert main(["validate", str(p)]) == 2
    one_line_error(capsys, str(p), f"more than {MAX_NODES:,} values")


def test_a_huge_file_is_refused_before_it_is_parsed(tmp_path, capsys):
    p = tmp_path / "huge.yaml"
    p.write_text("name: big\nvalues: [" + "1," * (MAX_BYTES // 2) + "1]\n")
    assert main(["validate", str(p)]) == 2
    one_line_error(capsys, str(p), "bytes; a scenario file may be at most")


def test_out_at_a_previous_run_never_loses_it_and_force_replaces_it_whole(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["sim", SEVEN, "--out", str(out), "-q", "--no-plots", "--duration-s", "1"]) == exit_of(out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert main(["sim", SEVEN, "--out", str(out), "-q", "--no-plots", "--duration-s", "2"]) == 2
    one_line_error(capsys, "already holds a run", "--force")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # untouched, events.jsonl included
    (out / "stray.txt").write_text("from before")
    assert main(["sim", SEVEN, "--out", str(out), "-q", "--no-plots", "--duration-s", "2", "--force"]) == exit_of(out)
    assert not (out / "stray.txt").exists()  # replaced whole, not merged
    events = (out / "events.jsonl").read_text().splitlines()
    assert sum('"run_start"' in e for e in events) == 1  # never appended to


@pytest.mark.parametrize("where,fragment", [("file", "is a file"), ("unwritable", "cannot be written")])
def test_out_at_a_file_or_an_unwritable_place_is_one_line(tmp_path, capsys, where, fragment):
    if where == "file":
        target = tmp_path / "f"
        target.write_text("x")
    else:
        target = tmp_path / "ro" / "run"
        (tmp_path / "ro").write_text("a file where a folder would have to be")
    assert main(["sim", SEVEN, "--out", str(target), "-q"]) == 2
    one_line_error(capsys, str(target), fragment)


@pytest.mark.parametrize(
    "flag,value",
    [
        ("--connect", "garbage"),
        ("--listen", "tcp/127.0.0.1:70000"),
        ("--connect", "tcp/:7447"),
        ("--listen", "http://127.0.0.1:7447"),
    ],
)
def test_endpoints_are_checked_before_anything_starts(tmp_path, capsys, flag, value):
    assert main(["up", SEVEN, flag, value, "--out", str(tmp_path / "r"), "-q"]) == 2
    one_line_error(capsys, flag, repr(value), "PROTOCOL/HOST:PORT")
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    "args,fragment",
    [
        (["--duration-s", "inf"], "finite"),
        (["--duration-s", "nan"], "finite"),
        (["--duration-s", "1e9"], "<= 1e+06"),
        (["--seed", "-1"], ">= 0"),
    ],
)
def test_numbers_on_the_command_line_have_the_bounds_of_the_file(tmp_path, capsys, args, fragment):
    assert main(["sim", SEVEN, *args, "--out", str(tmp_path / "r"), "-q"]) == 2
    one_line_error(capsys, args[0], fragment)


def test_a_trajectory_past_the_bound_asks_for_force(tmp_path, capsys):
    assert main(["sim", SEVEN, "--duration-s", "1e6", "--out", str(tmp_path / "r"), "-q"]) == 2
    one_line_error(capsys, "GB of trajectory.csv", "--force")
    assert not (tmp_path / "r").exists()


def test_two_vehicles_on_one_offset_is_an_error_unless_wanted(write_yaml, base_scenario, capsys):
    b = copy.deepcopy(base_scenario)
    b["formation"] = {"offsets_m": [[0, 0, 0], [5, 0, 0], [10, 0, 0], [5, 0, 0]]}
    assert main(["validate", str(write_yaml(b))]) == 2
    one_line_error(capsys, "formation.offsets_m[3]", "vehicles 2 and 4 have the same offset", "allow_shared_offsets")
    b["formation"]["allow_shared_offsets"] = True
    assert main(["validate", str(write_yaml(b, "ok.yaml"))]) == 0


@pytest.mark.parametrize(
    "section,where,fragment",
    [
        ({"mavlink": {"gcs": "localhost:14550"}}, "mavlink.gcs", "udpout:HOST:PORT with an IPv4 HOST"),
        ({"mavlink": {"host": "300.1.1.1"}}, "mavlink.host", "is not an IPv4 address"),
        ({"mavlink": {"base_port": 65500}}, "mavlink.base_port", "must be <= 65000"),
        ({"mavlink": {"base_port": 65000}, "vehicles": {"count": 700}}, "mavlink.base_port", "leaves no room"),
        ({"mavlink": {"via": "127.0.0.1:9"}}, "mavlink.via", "applies only with transport: mavlink"),
        ({"mavlink": {"fanout": "broadcast"}}, "mavlink.fanout", "valid: unicast, multicast"),
        ({"signing": {"key_file": "no-such.key"}}, "signing.key_file", "no such file"),
        (
            {"parameters": [{"at_s": 1, "vehicle": 9, "name": "FORM_A", "value": 1}]},
            "parameters[0].vehicle",
            "is not a vehicle id",
        ),
        (
            {"parameters": [{"at_s": 1, "vehicle": 2, "name": "FORM_Q", "value": 1}]},
            "parameters[0].name",
            "no parameter 'FORM_Q'",
        ),
        (
            {"parameters": [{"at_s": 1, "vehicle": 2, "name": "LINK_RANGE_M", "value": -3}]},
            "parameters[0].value",
            "or 0 (unlimited)",
        ),
    ],
)
def test_the_mavlink_signing_and_parameter_keys_are_checked_like_the_rest(
    tmp_path, write_yaml, capsys, section, where, fragment
):
    import yaml

    data = yaml.safe_load((SCENARIOS / "seven.yaml").read_text())
    for key, value in section.items():
        data[key] = {**data.get(key, {}), **value} if isinstance(value, dict) and key == "vehicles" else value
    if "vehicles" in section:
        data["vehicles"]["initial"] = {"box_m": [[-500, -500, 0], [500, 500, 500]]}
        data["formation"] = {"shape": "grid", "unit_m": 5}
    p = write_yaml(data)
    assert main(["validate", str(p)]) == 2
    one_line_error(capsys, str(p), where, fragment)


@pytest.mark.parametrize(
    "content,mode,fragment",
    [
        (b"\x01" * 32, 0o644, "the group or others may use it; chmod 600"),
        (b"\x01" * 32, 0o640, "mode 0640: the group or others may use it"),
        (b"\x01" * 31, 0o600, "32 raw bytes or 64 hex digits"),
        (b"zz" * 32 + b"\n", 0o600, "32 raw bytes or 64 hex digits"),
    ],
)
def test_a_bad_signing_key_file_is_refused_without_showing_the_key(tmp_path, capsys, content, mode, fragment):
    key = tmp_path / "swarm.key"
    key.write_bytes(content)
    key.chmod(mode)
    assert main(["up", SEVEN, "--signing-key", str(key), "--out", str(tmp_path / "run")]) == 2
    err = one_line_error(capsys, "--signing-key", "signing.key_file", fragment)
    assert content.decode("latin-1").strip() not in err
    assert not (tmp_path / "run").exists()


def test_keygen_writes_a_private_key_and_never_overwrites_one(tmp_path, capsys):
    key = tmp_path / "k"
    assert main(["keygen", str(key)]) == 0
    assert key.stat().st_mode & 0o777 == 0o600 and len(bytes.fromhex(key.read_text().strip())) == 32
    first = key.read_bytes()
    capsys.readouterr()
    assert main(["keygen", str(key)]) == 2
    one_line_error(capsys, str(key), "never overwritten")
    assert key.read_bytes() == first


@pytest.mark.parametrize(
    "key,value", [("send_to", "127.0.0.1:99999"), ("send_to", "256.1.1.1:9000"), ("truth_to", "127.0.0.1:0")]
)
def test_a_comms_stacks_addresses_are_checked_as_every_address_is(tmp_path, capsys, key, value):
    """One address type (scenario/_base.py): `send_to: 127.0.0.1:99999` once loaded, then failed in every vehicle."""
    import yaml

    data = yaml.safe_load((SCENARIOS / "stack" / "seven-external.yaml").read_text())
    data["link"]["external"][key] = value
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(data))
    assert main(["validate", str(p)]) == 2
    one_line_error(capsys, f"link.external.{key}", "port 1-65535")


def test_the_command_line_offers_every_benchmark_and_no_other():
    """cli.BENCHES is spelled out so that the command line does not import the benchmarks (and the compiled
    kernels with them) to show its help: it must name what bench.TARGETS runs, in its order."""
    from swarm_emu import bench, cli

    assert cli.BENCHES == tuple(bench.TARGETS)

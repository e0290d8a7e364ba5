"""A swarm across hosts, the parts that need no cluster: the plan, what is refused, the host's own checks."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest
import yaml

from swarm_emu.errors import InputError, RunError, ScenarioError
from swarm_emu.scenario import load_scenario
from swarm_emu.up.hostagent import _apply_signal, _files
from swarm_emu.up.hosts import check_across_hosts, check_scheduler, plan_hosts
from tests.conftest import SCENARIOS

WORKERS = {
    "tcp://10.0.0.3:4001": {"name": "c"},
    "tcp://10.0.0.1:4001": {"name": "a"},
    "tcp://10.0.0.2:4001": {"name": "b"},
}


def test_the_vehicles_are_dealt_to_the_hosts_in_id_order_by_name_evenly_or_per_host():
    plans = plan_hosts(WORKERS, list(range(1, 8)), None)
    assert [(p.name, p.worker, p.vehicles) for p in plans] == [
        ("a", "tcp://10.0.0.1:4001", [1, 2, 3]),
        ("b", "tcp://10.0.0.2:4001", [4, 5, 6]),
        ("c", "tcp://10.0.0.3:4001", [7]),
    ]
    assert [p.vehicles for p in plan_hosts(WORKERS, list(range(1, 8)), 4)] == [[1, 2, 3, 4], [5, 6, 7]]
    assert [p.vehicles for p in plan_hosts(WORKERS, [1, 2], None)] == [[1], [2]]  # a host with none runs nothing


def test_placement_puts_vehicles_where_it_says_and_the_rest_fill_the_room_workers_declare():
    workers = {
        "tcp://10.0.0.1:1": {"name": "pi", "resources": {"vehicles": 1}},
        "tcp://10.0.0.2:1": {"name": "pc", "resources": {"vehicles": 5}},
        "tcp://10.0.0.3:1": {"name": "qq"},
    }
    plans = plan_hosts(workers, list(range(1, 8)), None)
    assert [(p.name, p.vehicles) for p in plans] == [("pc", [1, 2, 3, 4, 5]), ("pi", [6]), ("qq", [7])]
    plans = plan_hosts(workers, list(range(1, 8)), None, {"pi": [7], "qq": [1, 2]})
    assert [(p.name, p.vehicles) for p in plans] == [("pc", [3, 4, 5, 6]), ("pi", [7]), ("qq", [1, 2])]


def test_hosts_are_named_by_worker_name_else_address_as_key_safe_unique_words():
    workers = {
        "tcp://10.0.0.1:4001": {"name": "tcp://10.0.0.1:4001"},
        "tcp://10.0.0.2:4001": {"name": "pi/1"},
        "tcp://10.0.0.3:4001": {"name": "pi 1"},
    }
    names = [p.name for p in plan_hosts(workers, list(range(1, 7)), None)]
    assert names == ["pi-1", "pi-1-2", "10-0-0-1-4001"]


def test_a_plan_that_cannot_be_made_says_what_would_do():
    with pytest.raises(
        RunError,
        match=r"7 vehicles do not fit the cluster's 3 workers at --per-host 2: vehicles "
        r"\[7\] are left over",
    ):
        plan_hosts(WORKERS, list(range(1, 8)), 2)
    with pytest.raises(RunError, match=r"placement.d: no worker of the cluster is named d; its workers: a, b, c"):
        plan_hosts(WORKERS, list(range(1, 8)), None, {"d": [1]})
    with pytest.raises(RunError, match="no worker: start one on each host with `dask worker ADDRESS`"):
        plan_hosts({}, [1], None)
    with pytest.raises(InputError, match="--per-host 0: must be >= 1"):
        plan_hosts(WORKERS, [1], 0)


@pytest.mark.parametrize("bad", ["localhost:8786", "tcp://host", "http://h:1", "tcp://h:1/x", ""])
def test_a_scheduler_address_is_checked(bad):
    with pytest.raises(InputError, match="is not a Dask scheduler address; valid: tcp://HOST:PORT"):
        check_scheduler(bad)
    assert check_scheduler("tcp://10.0.0.1:8786") == "tcp://10.0.0.1:8786"
    assert check_scheduler("tls://[::1]:8786") == "tls://[::1]:8786"


def _scenario(write_yaml, **changes):
    data = yaml.safe_load((SCENARIOS / "seven.yaml").read_text())
    data.update(changes)
    return load_scenario(write_yaml(data))


def test_what_does_not_run_across_hosts_is_refused_naming_the_key(write_yaml):
    check_across_hosts(_scenario(write_yaml))  # the default swarm runs
    check_across_hosts(
        _scenario(
            write_yaml, faults=[{"type": "partition", "at_s": 2, "duration_s": 2, "groups": [[1, 2, 3], [4, 5, 6, 7]]}]
        )
    )
    with pytest.raises(ScenarioError, match=r"transport: 'mavlink': its frames go over UDP ports of one machine"):
        check_across_hosts(_scenario(write_yaml, transport="mavlink"))
    with pytest.raises(ScenarioError, match=r"faults\[0\]\.type: 'kill': is carried out on the processes of one host"):
        check_across_hosts(_scenario(write_yaml, faults=[{"type": "kill", "at_s": 2, "vehicles": [3]}]))


def test_up_refuses_a_bad_scheduler_in_one_line():
    r = subprocess.run(
        [sys.executable, "-m", "swarm_emu", "up", str(SCENARIOS / "seven.yaml"), "--scheduler", "localhost"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "--scheduler localhost: is not a Dask scheduler address" in r.stderr


def test_a_host_takes_only_sigterm_or_sigkill_for_one_of_its_own_running_vehicles():
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        procs, exits = {3: p}, {3: None}
        for bad in (
            b"{",
            b"[]",
            b'{"vid": 3}',
            b'{"vid": 4, "signal": 15}',
            b'{"vid": 3, "signal": %d}' % signal.SIGSTOP,
        ):
            _apply_signal(bad, procs, exits)
        assert p.poll() is None
        _apply_signal(b'{"vid": 3, "signal": %d}' % signal.SIGTERM, procs, exits)
        assert p.wait(timeout=10) == -signal.SIGTERM
    finally:
        p.kill()
        p.wait()


def test_a_host_returns_its_files_by_relative_path_and_no_link(tmp_path):
    (tmp_path / "vehicles").mkdir()
    (tmp_path / "vehicles" / "1.csv").write_text("t\n")
    (tmp_path / "vehicle-1.tlog").write_bytes(b"\x00\x01")
    (tmp_path / "vehicles" / "secret").symlink_to("/etc/hostname")
    assert _files(tmp_path) == {"vehicle-1.tlog": b"\x00\x01", "vehicles/1.csv": b"t\n"}


def test_a_host_whose_worker_runs_other_code_refuses_before_it_starts_anything(tmp_path):
    from swarm_emu.up.hostagent import loaded_version, run_host

    with pytest.raises(
        RuntimeError,
        match=r"host h1 runs swarm-emu .*, the orchestrator 0\.0\.0\+other: install the "
        "same on every host and restart its worker",
    ):
        run_host(
            {
                "run": "r",
                "host": "h1",
                "version": "0.0.0+other",
                "core": "tcp/127.0.0.1:1",
                "vehicles": {},
                "deadline_s": 1,
            }
        )
    assert loaded_version().startswith("0.")


def test_a_host_s_records_land_only_as_its_own_vehicles_files():
    from pathlib import Path

    from swarm_emu.up.hostagent import chunk, unchunk
    from swarm_emu.up.hosts import _inside

    assert unchunk(chunk("vehicles/4.csv", 1 << 40, b"x\0y")) == ("vehicles/4.csv", 1 << 40, b"x\0y")
    with pytest.raises(ValueError):
        unchunk(b"no separator")
    run = Path("/run")
    assert _inside(run, "vehicles/4.csv", [4, 5]) == run / "vehicles" / "4.csv"
    assert _inside(run, "vehicle-5.tlog", [4, 5]) == run / "vehicle-5.tlog"
    assert _inside(run, "vehicles/zygote.log", [4, 5]) == run / "vehicles" / "zygote.4-5.log"
    for bad in (
        "vehicles/1.csv",
        "vehicle-1.tlog",
        "../x",
        "/etc/passwd",
        "vehicles/../../x.csv",
        "summary.json",
        "vehicles/4.csv/../../../x",
        "",
    ):
        assert _inside(run, bad, [4, 5]) is None, bad


def test_the_run_s_tls_authority_issued_the_core_s_certificate_for_its_address_only():
    import base64

    from cryptography import x509

    from swarm_emu.up.tls import RunTls

    t = RunTls.make("169.254.77.1")
    ca = x509.load_pem_x509_certificate(base64.b64decode(t.ca_b64))
    cert = x509.load_pem_x509_certificate(base64.b64decode(t.cert_b64))
    cert.verify_directly_issued_by(ca)  # raises if not
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(ip) for ip in san.get_values_for_type(x509.IPAddress)] == ["169.254.77.1"]
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    assert b"PRIVATE KEY" in base64.b64decode(t.key_b64) and b"PRIVATE" not in base64.b64decode(t.ca_b64)
    other = RunTls.make("169.254.77.1")
    assert other.ca_b64 != t.ca_b64  # an authority of each run's own
    assert set(t.listen_config()) == {
        "transport/link/tls/listen_certificate_base64",
        "transport/link/tls/listen_private_key_base64",
    }

"""Files a command is handed that are not what they claim: devices, FIFOs, bombs, garbage, keys others
may read.  Each is one line naming the file and exit 2, never a traceback, a hang or a MemoryError."""

from __future__ import annotations

import json
import os
import zipfile

import numpy as np
import pytest

from swarm_emu.cli import main
from swarm_emu.files import FileRefused, read_bounded, read_npz
from swarm_emu.scenario.yamlsrc import MAX_DEPTH
from tests.conftest import SCENARIOS
from tests.unit.test_inputs import one_line_error

SEVEN = str(SCENARIOS / "seven.yaml")


@pytest.mark.parametrize("device", ["/dev/zero", "/dev/urandom", "/dev/null"])
def test_a_device_is_refused_before_a_byte_is_read(device, capsys):
    with pytest.raises(FileRefused, match="is a device, not a regular file"):
        read_bounded(device, 1024)
    assert main(["validate", device]) == 2
    one_line_error(capsys, device, "is a device")


def test_a_fifo_is_refused_at_once_rather_than_waited_on(tmp_path, capsys):
    fifo = tmp_path / "s.yaml"
    os.mkfifo(fifo)
    assert main(["validate", str(fifo)]) == 2  # (a blocking open would wait here for a writer forever)
    one_line_error(capsys, str(fifo), "is a FIFO")


def test_a_file_over_the_limit_is_refused_and_one_at_it_read(tmp_path):
    f = tmp_path / "f"
    f.write_bytes(b"x" * 1000)
    assert read_bounded(f, 1000) == b"x" * 1000
    with pytest.raises(FileRefused, match="at most 999"):
        read_bounded(f, 999)


def test_yaml_nested_a_thousand_deep_is_one_line(tmp_path, capsys):
    p = tmp_path / "deep.yaml"
    p.write_text("a: " + "[" * 1000 + "]" * 1000 + "\n")  # (2 KB: a RecursionError traceback once)
    assert main(["validate", str(p)]) == 2
    one_line_error(capsys, str(p), "depth")
    p.write_text("a: " + "{b: " * 300 + "1" + "}" * 300 + "\n")
    assert main(["validate", str(p)]) == 2
    one_line_error(capsys, str(p), f"more than {MAX_DEPTH} deep")
    ok = tmp_path / "ok.yaml"
    ok.write_text("x: " + "[" * (MAX_DEPTH - 1) + "]" * (MAX_DEPTH - 1) + "\n")
    assert main(["validate", str(ok)]) == 2  # refused as a scenario, not for its depth
    assert "deep" not in capsys.readouterr().err


@pytest.mark.parametrize(
    "mode,ok", [(0o600, True), (0o400, True), (0o640, False), (0o604, False), (0o660, False), (0o610, False)]
)
def test_a_key_file_any_other_user_may_touch_is_refused(tmp_path, capsys, mode, ok):
    key = tmp_path / "k.key"
    assert main(["keygen", str(key)]) == 0
    os.chmod(key, mode)
    data = (SCENARIOS / "seven.yaml").read_text() + f"signing: {{key_file: {key}}}\n"
    s = tmp_path / "s.yaml"
    s.write_text(data)
    capsys.readouterr()
    code = main(["validate", str(s)])
    if ok:
        assert code == 0, capsys.readouterr().err
    else:
        assert code == 2
        one_line_error(capsys, str(key), f"mode {mode:04o}", "chmod 600")


def test_a_key_file_that_is_a_device_is_refused(tmp_path, capsys):
    s = tmp_path / "s.yaml"
    s.write_text((SCENARIOS / "seven.yaml").read_text() + "signing: {key_file: /dev/zero}\n")
    assert main(["validate", str(s)]) == 2
    one_line_error(capsys, "/dev/zero", "is a device")


def _run_folder(tmp_path, endpoints: str | None) -> str:
    run = tmp_path / "run"
    run.mkdir()
    if endpoints is not None:
        (run / "endpoints.json").write_text(endpoints)
    return str(run)


@pytest.mark.parametrize(
    "endpoints,fragment",
    [
        ("{not json", "not JSON"),
        ("[1, 2, 3]", "a JSON list, not the object"),
        ('{"run": "../x", "router": "tcp/127.0.0.1:7447"}', "is not a run name"),
        ('{"run": "r", "router": "garbage"}', "is not a Zenoh endpoint"),
        ('{"run": "r", "router": 7}', "is not a Zenoh endpoint"),
        (None, "no endpoints.json"),
    ],
)
@pytest.mark.parametrize("command", [["status"], ["inject", "{run}", "stuck", "--vehicles", "1"]])
def test_inject_and_status_on_a_bad_endpoints_file_are_one_line(tmp_path, capsys, endpoints, fragment, command):
    run = _run_folder(tmp_path, endpoints)
    args = [a.replace("{run}", run) for a in command] if len(command) > 1 else [*command, run]
    assert main(args) == 2
    one_line_error(capsys, fragment)


def test_garbage_credentials_are_one_line(tmp_path, capsys):
    run = _run_folder(tmp_path, json.dumps({"run": "r", "router": "tcp/127.0.0.1:9"}))
    creds = tmp_path / "run" / "private" / "zenoh-external.json5"
    creds.parent.mkdir()
    creds.write_text("{ this is : not json5 ]")
    os.chmod(creds, 0o600)
    assert main(["status", run]) == 2
    one_line_error(capsys, str(creds), "not the run's Zenoh credentials")
    os.chmod(creds, 0o644)
    assert main(["status", run]) == 2
    one_line_error(capsys, str(creds), "mode 0644")


KEYS = ("t", "src", "dst", "delivered", "delay_s", "distance_m")


def _npz(path, arrays: dict, compressed: bool = True):
    (np.savez_compressed if compressed else np.savez)(path, **arrays)


def test_read_npz_takes_what_savez_wrote(tmp_path):
    f = tmp_path / "a.npz"
    arrays = {k: np.arange(10, dtype=float) for k in KEYS}
    _npz(f, arrays)
    got = read_npz(f, 1 << 20, KEYS)
    assert all(np.array_equal(got[k], arrays[k]) for k in KEYS)


def test_read_npz_refuses_lies_bombs_and_garbage_before_allocating(tmp_path):
    f = tmp_path / "a.npz"
    f.write_bytes(os.urandom(4000))
    with pytest.raises(FileRefused, match="not a numpy .npz"):
        read_npz(f, 1 << 20, KEYS)
    _npz(f, {"t": np.zeros(5)})
    with pytest.raises(FileRefused, match="has no src, dst"):
        read_npz(f, 1 << 20, KEYS)
    # a header that claims 10^10 floats (74.5 GiB) in a member of a few bytes
    from numpy.lib import format as npformat

    with zipfile.ZipFile(f, "w") as z:
        for k in KEYS:
            with z.open(k + ".npy", "w") as m:
                npformat.write_array_header_1_0(m, {"descr": "<f8", "fortran_order": False, "shape": (10**10,)})
                m.write(b"\0" * 64)
    with pytest.raises(FileRefused, match="claims 10,000,000,000 values"):
        read_npz(f, 1 << 20, KEYS)
    # a zip bomb: 200 MB of zeros packed small, over the limit unpacked
    _npz(f, {k: np.zeros(25_000_000 if k == "t" else 1) for k in KEYS})
    assert f.stat().st_size < 1 << 20
    with pytest.raises(FileRefused, match="unpacks to more than"):
        read_npz(f, 1 << 20, KEYS)
    _npz(f, {k: np.zeros(5, dtype=object) for k in KEYS}, compressed=False)
    with pytest.raises(FileRefused):
        read_npz(f, 1 << 20, KEYS)


def test_fit_link_on_a_garbage_frames_file_is_one_line(tmp_path, capsys):
    from swarm_emu.stack.measure import FRAMES_FILE

    run = tmp_path / "run"
    run.mkdir()
    (run / FRAMES_FILE).write_bytes(b"PK\x03\x04 not really a zip")
    assert main(["fit-link", str(run)]) == 2
    one_line_error(capsys, FRAMES_FILE, "not a numpy .npz")
    _npz(run / FRAMES_FILE, {"t": np.zeros(3)})
    assert main(["fit-link", str(run)]) == 2
    one_line_error(capsys, "has no src")


def _sim(out, *extra) -> int:
    return main(["sim", SEVEN, "--out", str(out), "-q", "--no-plots", "--duration-s", "0.5", *extra])


def test_force_replaces_a_run_folder_and_nothing_else(tmp_path, capsys, monkeypatch):
    run = tmp_path / "run"
    assert _sim(run) == 1
    assert (run / ".swarm-emu-run").is_file()
    assert _sim(run, "--force") == 1 and (run / "summary.json").exists()  # a run's folder: replaced
    precious = tmp_path / "somewhere"
    (precious / ".ssh").mkdir(parents=True)
    (precious / ".ssh" / "id_rsa").write_text("secret")
    (precious / "Documents").mkdir()
    assert _sim(precious, "--force") == 2
    one_line_error(capsys, str(precious), "no run made", "--force replaces only a run folder")
    assert (precious / ".ssh" / "id_rsa").read_text() == "secret"
    work = tmp_path / "work"
    work.mkdir()
    (work / "mine.txt").write_text("keep")
    (work / ".swarm-emu-run").write_text("{}")  # even a folder that looks like a run's
    monkeypatch.chdir(work)
    for out, why in (
        (".", "is the current folder"),
        ("..", "is the current folder or holds it"),
        (str(tmp_path), "holds it"),
    ):
        assert _sim(out, "--force") == 2
        one_line_error(capsys, why)
    monkeypatch.setenv("HOME", str(precious))
    assert _sim(precious, "--force") == 2
    one_line_error(capsys, "is the home folder")
    assert (work / "mine.txt").read_text() == "keep"


def test_force_never_replaces_the_scenarios_folder_or_follows_a_link(tmp_path, capsys):
    folder = tmp_path / "mine"
    folder.mkdir()
    scenario = folder / "s.yaml"
    scenario.write_text((SCENARIOS / "seven.yaml").read_text())
    (folder / ".swarm-emu-run").write_text("{}")
    assert main(["sim", str(scenario), "--out", str(folder), "-q", "--no-plots", "--duration-s", "0.5", "--force"]) == 2
    one_line_error(capsys, "the scenario's folder")
    assert scenario.exists()
    target = tmp_path / "target"
    target.mkdir()
    link = tmp_path / "link"
    link.symlink_to(target)
    assert _sim(link) == 2
    one_line_error(capsys, "is a symbolic link")
    assert _sim(link, "--force") == 2
    one_line_error(capsys, "is a symbolic link")


def test_a_run_folder_is_the_users_alone_unless_asked(tmp_path):
    import stat

    assert _sim(tmp_path / "a") == 1
    assert stat.S_IMODE((tmp_path / "a").stat().st_mode) == 0o700
    assert _sim(tmp_path / "b", "--out-mode", "750") == 1
    assert stat.S_IMODE((tmp_path / "b").stat().st_mode) == 0o750


@pytest.mark.parametrize(
    "grant,ok",
    [
        ("3/mavlink", True),
        ("*/mavlink", True),
        ("*/rx", True),
        ("*", False),
        ("**", False),
        ("clock", False),
        ("control", False),
        ("*/status", False),
        ("3/**", False),
        ("request", False),
    ],
)
def test_only_the_vehicles_frame_keys_may_be_granted_to_outsiders(tmp_path, capsys, grant, ok):
    s = tmp_path / "s.yaml"
    s.write_text((SCENARIOS / "seven.yaml").read_text() + f"access: {{external_publish: ['{grant}']}}\n")
    assert main(["validate", str(s)]) == (0 if ok else 2)
    if not ok:
        one_line_error(capsys, "access.external_publish[0]", "*/mavlink", "never granted")

"""The close reads the vehicles' rows from their binary records (vehicles/<id>.traj.bin) instead of parsing
their CSVs back: the arrays are those read_trajectory gives of the trajectory.csv written, bit for bit,
and where the two files disagree (a kill between their writes, a file missing) the CSV is what counts."""

from __future__ import annotations

import numpy as np
import pytest

from swarm_emu.results import runfolder
from swarm_emu.results.runfolder import merge_vehicle_files, merge_vehicle_records, read_trajectory
from swarm_emu.up.vehicle_main import FileRecorder


def _rows(rng: np.random.Generator, k0: int, k1: int) -> np.ndarray:
    """Rows (t, eta, eta_dot) of steps k0..k1-1, numbers of every size and sign, -0.0 among them."""
    r = rng.standard_normal((k1 - k0, 13)) * 10.0 ** rng.integers(-12, 12, (k1 - k0, 13))
    r[:, 0] = np.arange(k0, k1) * 0.02
    r[::7, 5] = -0.0
    return r


def _record(tmp_path, vid: int, blocks: list[np.ndarray], append: bool = False) -> FileRecorder:
    rec = FileRecorder(tmp_path, vid, append=append)
    for b in blocks:
        rec.samples(b)
        rec.flush()
    return rec


def _same(a, b) -> None:
    for x, y in zip(a, b, strict=True):
        assert x.shape == y.shape
        assert np.array_equal(x, y) and np.array_equal(np.signbit(x), np.signbit(y))


def _files(tmp_path, ids):
    return [tmp_path / "vehicles" / f"{v}.csv" for v in ids]


@pytest.mark.parametrize("seed", range(4))
def test_the_records_give_what_reading_the_merged_csv_gives_without_parsing_it(tmp_path, seed, monkeypatch):
    rng = np.random.default_rng(seed)
    ids = [1, 2, 3, 5]
    for v in ids:  # (vehicle 5 stopped early: only the instants all have are kept)
        _record(tmp_path, v, [_rows(rng, 0, 40), _rows(rng, 40, 90 if v != 5 else 60)]).close()
    want_csv = tmp_path / "want.csv"
    merge_vehicle_files(_files(tmp_path, ids), want_csv)
    want, want_23 = read_trajectory(want_csv), read_trajectory(want_csv, ids=[2, 3])
    monkeypatch.setattr(runfolder.np, "loadtxt", lambda *a, **k: pytest.fail("parsed the text back"))
    got = merge_vehicle_records(_files(tmp_path, ids), tmp_path / "trajectory.csv")
    _same(got, want)
    assert (tmp_path / "trajectory.csv").read_bytes() == want_csv.read_bytes()
    assert len(got[0]) == 60
    sel = merge_vehicle_records(_files(tmp_path, ids), tmp_path / "trajectory.csv", ids=[2, 3])
    _same(sel, want_23)
    assert len(sel[0]) == 90


def test_a_kill_between_the_two_writes_leaves_the_csv_in_charge(tmp_path):
    rng = np.random.default_rng(7)
    for v in (1, 2):
        _record(tmp_path, v, [_rows(rng, 0, 30)]).close()
    extra = _rows(rng, 30, 31)  # vehicle 2's binary got a row its CSV did not
    with open(tmp_path / "vehicles" / "2.traj.bin", "ab") as f:
        f.write(extra.tobytes())
    with open(tmp_path / "vehicles" / "1.csv", "a") as f:  # and vehicle 1's CSV a torn line
        f.write("0.6,1,3.0,4")
    got = merge_vehicle_records(_files(tmp_path, [1, 2]), tmp_path / "trajectory.csv")
    _same(got, read_trajectory(tmp_path / "trajectory.csv"))
    assert len(got[0]) == 30
    (tmp_path / "vehicles" / "1.traj.bin").unlink()  # a file missing: the same
    _same(merge_vehicle_records(_files(tmp_path, [1, 2]), tmp_path / "t2.csv"), got)


def test_a_new_process_carries_on_after_a_torn_record_and_the_gap_is_held(tmp_path):
    rng = np.random.default_rng(3)
    _record(tmp_path, 1, [_rows(rng, 0, 50)]).close()
    first = _record(tmp_path, 2, [_rows(rng, 0, 20)])
    first.close()
    with open(tmp_path / "vehicles" / "2.traj.bin", "ab") as f:  # killed mid-write of its next block,
        f.write(_rows(rng, 20, 21).tobytes()[:60])  # the CSV's block not begun
    # a new process, steps 25 to 50: vehicle 2 was down for 20-24
    _record(tmp_path, 2, [_rows(rng, 25, 35), _rows(rng, 35, 50)], append=True).close()
    assert (tmp_path / "vehicles" / "2.traj.bin").stat().st_size == (20 + 25) * 13 * 8
    want_csv = tmp_path / "want.csv"
    merge_vehicle_files(_files(tmp_path, [1, 2]), want_csv)
    for hold in (False, True):
        got = merge_vehicle_records(_files(tmp_path, [1, 2]), tmp_path / "trajectory.csv", hold_gaps=hold)
        _same(got, read_trajectory(want_csv, hold_gaps=hold))
        assert len(got[0]) == (50 if hold else 45)


@pytest.mark.parametrize("seed", range(4))
def test_trajectory_lines_read_back_exactly_and_sim_and_a_vehicle_write_the_same_bytes(tmp_path, seed):
    rng = np.random.default_rng(seed)
    rows = _rows(rng, 0, 200)
    rows[3, 4], rows[4, 6], rows[5, 2] = 5e-324, 1.7976931348623157e308, 1e16  # (the extremes; JSON's 1e16)
    lines = runfolder.trajectory_lines(rows[:, 0].tolist(), [4] * len(rows), rows[:, 1:])
    back = np.array([[float(x) for x in line.split(",")] for line in lines.splitlines()])
    assert np.array_equal(back[:, 0], rows[:, 0]) and set(back[:, 1]) == {4.0}
    assert np.array_equal(back[:, 2:], rows[:, 1:]) and np.array_equal(np.signbit(back[:, 2:]), np.signbit(rows[:, 1:]))
    assert lines.count("\n") == len(rows) and all(line.count(",") == 13 for line in lines.splitlines())
    # the instants as sim writes them (RunFolder.write_trajectory, a block of them a call) and as the
    # vehicles write their own rows (FileRecorder), merged: the same bytes
    k, ids = 7_000, (1, 2, 3)  # (more instants than write_trajectory takes a block)
    many = _rows(rng, 0, k * 3)
    eta, eta_dot = many[:, 1:7].reshape(k, 3, 6), many[:, 7:].reshape(k, 3, 6)
    t = np.arange(k) * 0.02
    for j, vid in enumerate(ids):
        rec = FileRecorder(tmp_path, vid)
        rec.samples(np.column_stack([t, eta[:, j], eta_dot[:, j]]))
        rec.close()
    merge_vehicle_files(_files(tmp_path, list(ids)), tmp_path / "trajectory.csv")
    folder = runfolder.RunFolder(tmp_path / "sim")
    folder.write_trajectory(t, list(ids), eta, eta_dot)
    folder.close()
    assert (tmp_path / "sim" / "trajectory.csv").read_bytes() == (tmp_path / "trajectory.csv").read_bytes()


def test_numbers_json_cannot_hold_are_written_as_python_reads_them():
    v = np.array([[np.nan, np.inf, -np.inf] + [1.5] * 9, [0.1] * 12])
    lines = runfolder.trajectory_lines([0.0, 0.02], [1, 1], v).splitlines()
    assert lines[0].split(",")[2:5] == ["nan", "inf", "-inf"] and lines[1] == "0.02,1," + ",".join(["0.1"] * 12)
    got = np.loadtxt(lines, delimiter=",")
    assert np.isnan(got[0, 2]) and got[0, 3] == np.inf and got[0, 4] == -np.inf


def test_a_fifo_in_place_of_a_record_is_not_read_and_the_csv_counts(tmp_path):
    import os

    rng = np.random.default_rng(5)
    for v in (1, 2):
        _record(tmp_path, v, [_rows(rng, 0, 10)]).close()
    (tmp_path / "vehicles" / "2.traj.bin").unlink()
    os.mkfifo(tmp_path / "vehicles" / "2.traj.bin")  # (a read of it would wait for a writer forever)
    got = merge_vehicle_records(_files(tmp_path, [1, 2]), tmp_path / "trajectory.csv")
    _same(got, read_trajectory(tmp_path / "trajectory.csv"))

"""Range-limited delivery (link.cells) in `up`, real vehicle processes on 127.0.0.1: per-cell Zenoh keys and
per-cell multicast groups.  It never changes a run: lockstep `up` equals `sim` bit for bit on both
transports; and in real time, where the transport really cuts, every frame sent from within range of a
receiver was heard and decided by it (from the trajectories and link_decisions.npy)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from swarm_emu.cli import main
from swarm_emu.results.runfolder import read_trajectory
from swarm_emu.scenario import load_scenario
from swarm_emu.sim import simulate
from tests.conftest import SCENARIOS, exit_of

pytestmark = [pytest.mark.network, pytest.mark.slow]


def _scenario(write_yaml, duration_s: float) -> Path:
    data = yaml.safe_load((SCENARIOS / "field-cells.yaml").read_text())
    data["duration_s"] = duration_s
    return write_yaml(data)


def _up(path: Path, out: Path, transport: str, clock: str) -> dict:
    args = ["up", str(path), "--transport", transport, "--clock", clock, "--out", str(out), "-q", "--no-plots"]
    code = main(args + (["--gcs", "none"] if transport == "mavlink" else []))
    assert code == exit_of(out)
    return json.loads((out / "summary.json").read_text())


@pytest.mark.parametrize("transport", ["zenoh", "mavlink"])
def test_lockstep_with_cells_equals_sim_bit_for_bit(tmp_path, write_yaml, transport):
    path = _scenario(write_yaml, 6.0)
    s = _up(path, tmp_path / "up", transport, "lockstep")
    sim = simulate(load_scenario(path))
    t, _, eta, eta_dot = read_trajectory(tmp_path / "up" / "trajectory.csv")
    assert np.array_equal(t, sim.t) and np.array_equal(eta, sim.eta) and np.array_equal(eta_dot, sim.eta_dot)
    assert s["link"] == sim.link and s["link_accounting"]["balanced"]


def uncovered(folder: Path, range_m: float, slack_m: float = 0.5) -> tuple[int, list[tuple[int, int, int]]]:
    """Of the frames each vehicle sent at a step while a receiver was within range (less ``slack_m``: both
    move within the step), how many, and which the receiver never decided (step, sender, receiver).  The
    last step is left out: its frames come after the receivers' last steps."""
    t, ids, eta, _ = read_trajectory(folder / "trajectory.csv")
    dec = np.load(folder / "link_decisions.npy")
    h = t[1] - t[0]
    k_dec = np.floor(dec["t_send_s"] / h + 1e-6).astype(np.int64)  # (stamped at the sender's phase in the step)
    decided = set(zip(k_dec.tolist(), dec["src"].tolist(), dec["dst"].tolist()))
    need, missed = 0, []
    for k in range(len(t) - 2):
        p = eta[k, :, :3]
        d = np.linalg.norm(p[:, None] - p[None], axis=2)
        for a, b in zip(*np.nonzero(d <= range_m - slack_m)):
            if a != b:
                need += 1
                if (k, int(ids[a]), int(ids[b])) not in decided:
                    missed.append((k, int(ids[a]), int(ids[b])))
    return need, missed


@pytest.mark.parametrize("transport", ["zenoh", "mavlink"])
def test_in_real_time_the_cells_cut_only_frames_out_of_range(tmp_path, write_yaml, transport):
    path = _scenario(write_yaml, 8.0)
    s = _up(path, tmp_path / "up", transport, "realtime")
    need, missed = uncovered(tmp_path / "up", load_scenario(path).link.range_m)
    assert need > 1000 and missed == [], f"{len(missed)} of {need} frames in range never decided: {missed[:10]}"
    assert s["link_accounting"]["balanced"]
    sc = load_scenario(path)
    n, steps = sc.count, round(sc.duration_s * sc.rate_hz)
    # the transport cut: far fewer frames heard (and decided) than every ordered pair's every frame
    detail = s["vehicles_detail"]
    assert sum(d["rx"] for d in detail) < 0.8 * n * (n - 1) * steps and s["link"]["frames"] < 0.8 * n * (n - 1) * steps
    assert all(1 <= d["cells"]["listened"] <= 9 and d["cells"]["outrun"] == 0 for d in detail)
    # forked warm: no vehicle compiled or loaded a kernel itself, the modelled link's included (each
    # loaded those two itself, 73 ms of CPU apiece at 60 vehicles, until the fork server warmed them)
    assert [d["kernel_loads"] for d in detail] == [0] * n
    events = [json.loads(x) for x in (tmp_path / "up" / "events.jsonl").read_text().splitlines()]
    assert not [e for e in events if e.get("event") == "cells_outrun"]

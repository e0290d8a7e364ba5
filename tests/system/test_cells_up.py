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


def _scenario(write_yaml, duration_s: float, **more) -> Path:
    data = yaml.safe_load((SCENARIOS / "field-cells.yaml").read_text())
    data["duration_s"] = duration_s
    return write_yaml({**data, **more})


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


def test_zenoh_cells_give_each_senders_frames_in_the_order_it_sent_them_across_cells():
    """Two senders cross between two cells a receiver listens to, one each way, and a poll takes their
    frames from both rings at once: each sender's in the order sent (ring by ring, one of the two came
    out newer first, and a receiver took the older frame for a duplicate: never decided)."""
    import time

    from link.endpoint import free_port
    from link.transport import Keys
    from link.zenoh_transport import ZenohTransport, open_router

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    a = b = rx = None
    try:
        a, b, rx = (ZenohTransport(connect=endpoint) for _ in range(3))
        keys = Keys("order")
        heard = rx.subscribe_cells(keys.all_frames)
        heard.listen(frozenset({(0, 0), (0, 1)}))
        time.sleep(0.3)  # (the subscriptions reach the router)
        for i, cell in enumerate([(0, 0), (0, 0), (0, 1), (0, 1)]):
            a.put_cell(keys.frames(1), cell, b"a%d" % i)
            b.put_cell(keys.frames(2), (0, 1 - cell[1]), b"b%d" % i)
        deadline, got = time.monotonic() + 5.0, []
        time.sleep(0.2)
        while len(got) < 8 and time.monotonic() < deadline:
            got += heard.poll()
            time.sleep(0.01)
        assert [d for k, d in got if k.startswith("swarm/order/1/")] == [b"a0", b"a1", b"a2", b"a3"], got
        assert [d for k, d in got if k.startswith("swarm/order/2/")] == [b"b0", b"b1", b"b2", b"b3"], got
    finally:
        for t in (a, b, rx):
            if t is not None:
                t.close()
        router.close()


def uncovered(
    folder: Path, range_m: float, rate_hz: float, slack_m: float = 0.5
) -> tuple[int, list[tuple[int, int, int]]]:
    """Of the frames each vehicle sent at a step while a receiver was within range (less ``slack_m``: both
    move within the step), how many, and which the receiver never decided (step, sender, receiver).

    A row of trajectory.csv at step k holds the state of the frame put at step k - 1 (stamped with t_k).
    Steps are read from the rows' times, not counted by row: a host that stops the processes for more
    than vehicle.clock.STALL_SKIP_S makes every vehicle go on from the current step (a "resumed" event),
    and the steps passed over have no rows, and their frames were never sent.  A row whose previous step
    has none is left out, and so is the last step: its frames come after the receivers' last steps."""
    t, ids, eta, _ = read_trajectory(folder / "trajectory.csv")
    dec = np.load(folder / "link_decisions.npy")
    h = 1.0 / rate_hz
    ks = np.rint(t / h).astype(np.int64)
    ran = set(ks.tolist())
    k_dec = np.floor(dec["t_send_s"] / h + 1e-6).astype(np.int64)  # (stamped at the sender's phase in the step)
    decided = set(zip(k_dec.tolist(), dec["src"].tolist(), dec["dst"].tolist()))
    need, missed = 0, []
    for row, k in enumerate(ks.tolist()):
        if k >= ks[-1] - 1 or (k > 0 and k - 1 not in ran):
            continue
        p = eta[row, :, :3]
        d = np.linalg.norm(p[:, None] - p[None], axis=2)
        for a, b in zip(*np.nonzero(d <= range_m - slack_m)):
            if a != b:
                need += 1
                if (k, int(ids[a]), int(ids[b])) not in decided:
                    missed.append((k, int(ids[a]), int(ids[b])))
    return need, missed


# the whole swarm stopped for 1 s, as a host that takes its CPUs does: every vehicle goes on from the
# current step, and the steps it passed over sent nothing and have no rows (rows counted as steps took
# every row after such a stop for the wrong step: 94% of the frames "undecided", as CI once reported)
HOST_STALL = [{"name": "host", "type": "freeze", "at_s": 2, "duration_s": 1, "vehicles": list(range(1, 13))}]


@pytest.mark.parametrize("stall", [False, True], ids=["", "host-stalled"])
@pytest.mark.parametrize("transport", ["zenoh", "mavlink"])
def test_in_real_time_the_cells_cut_only_frames_out_of_range(tmp_path, write_yaml, transport, stall):
    path = _scenario(write_yaml, 8.0, **({"faults": HOST_STALL} if stall else {}))
    s = _up(path, tmp_path / "up", transport, "realtime")
    sc = load_scenario(path)
    need, missed = uncovered(tmp_path / "up", sc.link.range_m, sc.rate_hz)
    skipped = [d["skipped"] for d in s["vehicles_detail"]]  # (steps passed over after the host stopped them)
    said = f"{len(missed)} of {need} frames in range never decided: {missed[:10]}; steps skipped {skipped}"
    assert need > 1000 and missed == [], said
    if stall:
        assert all(k >= 18 for k in skipped), skipped  # (1 s of 20 Hz steps, less the freeze's own lateness)
    assert s["link_accounting"]["balanced"]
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

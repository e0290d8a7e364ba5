"""swarm-emu view: a Foxglove WebSocket client subscribes to a running swarm and gets what it sends."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from websockets.sync.client import connect

from swarm_emu.results.runfolder import read_trajectory
from tests.conftest import SCENARIOS, exit_of

LISTEN_S = 3.0


def _advertised(ws, want: set[str], timeout_s: float = 15.0) -> tuple[dict, dict[str, dict]]:
    info, channels = None, {}
    deadline = time.monotonic() + timeout_s
    while info is None or not want <= set(channels):
        assert time.monotonic() < deadline, (info, sorted(channels))
        msg = ws.recv(timeout=timeout_s)
        if isinstance(msg, str):
            m = json.loads(msg)
            if m["op"] == "serverInfo":
                info = m
            elif m["op"] == "advertise":
                channels.update({c["topic"]: c for c in m["channels"]})
    return info, channels


@pytest.mark.realtime
def test_a_foxglove_client_gets_each_vehicle_s_pose_at_the_rate_sent_and_it_is_the_trajectory(
    tmp_path, write_yaml, spawn, running_up
):
    data = yaml.safe_load((SCENARIOS / "seven.yaml").read_text())
    data.update(duration_s=10.0)
    out = tmp_path / "up"
    up = running_up(str(write_yaml(data)), out, "-q", "--no-plots", "--no-mcap")
    viewer = spawn(
        [sys.executable, "-m", "swarm_emu", "view", str(out), "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = viewer.stdout.readline()
    assert line.startswith("serving ws://127.0.0.1:"), (line, viewer.stderr.read() if viewer.poll() else "")
    port = int(line.split()[1].rsplit(":", 1)[1])
    got: dict[int, list] = {1: [], 2: []}
    with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:
        info, channels = _advertised(ws, {"/vehicle/1/pose", "/scene", "/tf", "/swarm/metrics"})
        # read-only: nothing a client could publish, set or call
        assert not set(info.get("capabilities", [])) & {
            "clientPublish",
            "parameters",
            "parametersSubscribe",
            "services",
            "connectionGraph",
            "assets",
        }
        assert channels["/vehicle/1/pose"]["schemaName"] == "foxglove.PoseInFrame"
        assert channels["/scene"]["schemaName"] == "foxglove.SceneUpdate"
        ws.send(
            json.dumps(
                {
                    "op": "subscribe",
                    "subscriptions": [
                        {"id": 1, "channelId": channels["/vehicle/1/pose"]["id"]},
                        {"id": 2, "channelId": channels["/scene"]["id"]},
                    ],
                }
            )
        )
        t0 = time.monotonic()
        while time.monotonic() - t0 < LISTEN_S:
            msg = ws.recv(timeout=5)
            if isinstance(msg, bytes) and msg[0] == 0x01:  # message data: sub id, log time, payload
                sub_id, log_ns = struct.unpack_from("<IQ", msg, 1)
                got[sub_id].append((log_ns, json.loads(msg[13:])))
    assert up.wait(timeout=60) == exit_of(out), up.stderr.read()
    stdout, err = viewer.communicate(timeout=30)  # (it ends with the run)
    assert viewer.returncode == 0, err
    served = json.loads(stdout.strip().splitlines()[-1])
    assert served["source"] == "frames" and served["frames"] > 7 * 50 * 5
    rate_hz = len(got[1]) / LISTEN_S
    assert 35 <= rate_hz <= 65, rate_hz  # vehicle 1 sends its state at 50 Hz
    assert 0.5 * 10 * LISTEN_S <= len(got[2]) <= 1.5 * 10 * LISTEN_S  # the scene at 10 Hz
    t, ids, eta, _ = read_trajectory(out / "trajectory.csv")
    traj = eta[:, list(ids).index(1), :3]
    pos = np.array([[m["pose"]["position"][a] for a in "xyz"] for _, m in got[1]])
    # each pose is one of vehicle 1's recorded states, as its frame carries it (float32)
    nearest = np.min(np.linalg.norm(pos[:, None, :] - traj[None, :, :], axis=2), axis=1)
    assert float(nearest.max()) < 1e-3, nearest.max()
    stamps = np.array([ns for ns, _ in got[1]])
    assert np.all(np.diff(stamps) >= 0) and abs(stamps[-1] / 1e9 - time.time()) < 60


def test_view_of_a_folder_where_nothing_runs_is_one_line_and_exit_3(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "swarm_emu", "view", str(tmp_path), "--wait-s", "0.3"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 3 and "no run started there within 0.3 s" in done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.realtime
@pytest.mark.parametrize("transport", ["zenoh", "mavlink"])
def test_up_with_view_serves_the_run_beside_it_and_both_end_together(tmp_path, write_yaml, transport):
    data = yaml.safe_load((SCENARIOS / "seven.yaml").read_text())
    data.update(duration_s=4.0, transport=transport, mavlink={"gcs": "none"})
    out = tmp_path / "up"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "swarm_emu",
            "up",
            str(write_yaml(data)),
            "--out",
            str(out),
            "--no-plots",
            "--no-mcap",
            "--view",
            "0",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == exit_of(out), done.stderr
    assert "serving ws://127.0.0.1:" in done.stdout
    served = json.loads(next(ln for ln in done.stdout.splitlines() if ln.startswith('{"run"')))
    assert served["scenes"] > 10 and served["port"] > 0
    if transport == "zenoh":  # every state frame: 50 Hz
        assert served["source"] == "frames" and served["frames"] > 7 * 50 * 2

    else:  # the frames stay on UDP: each vehicle's status, 4 Hz
        assert served["source"] == "status" and 7 * 4 * 2 < served["frames"] < 7 * 4 * 6


def test_the_view_of_a_swarm_that_delivers_by_cell_takes_every_vehicle_s_frames(tmp_path, write_yaml):
    """With link.cells in real time each frame is on its sender's cell's key: the view still takes them all."""
    data = yaml.safe_load((SCENARIOS / "field-cells.yaml").read_text())
    data.update(duration_s=4.0, transport="zenoh")
    out = tmp_path / "up"
    done = subprocess.run(
        [sys.executable, "-m", "swarm_emu", "up", str(write_yaml(data)), "--out", str(out), "--no-plots"]
        + ["--no-mcap", "--view", "0"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == exit_of(out), done.stderr
    served = json.loads(next(ln for ln in done.stdout.splitlines() if ln.startswith('{"run"')))
    assert served["source"] == "frames" and served["frames"] > 12 * 20 * 2  # (20 Hz: over two seconds' worth)

"""run.mcap: written by sim, read back with the mcap reader, equal to the run folder it comes from."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader

from swarm_emu.cli import main
from swarm_emu.results.mcapfile import MCAP_FILE, SCENE_HZ, quaternion_ned
from swarm_emu.results.runfolder import read_trajectory
from tests.conftest import SCENARIOS, exit_of
from vehicle.clock import LOCKSTEP_TLOG_EPOCH_UNIX_S


def _read(path):
    """{topic: [(log_time, schema name, message)]} in file order, and the summary."""
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            data = msg.data if channel.message_encoding != "json" else json.loads(msg.data)
            out.setdefault(channel.topic, []).append((msg.log_time, schema.name if schema else None, data))
    return out, summary


@pytest.fixture(scope="module")
def seven(tmp_path_factory):
    out = tmp_path_factory.mktemp("mcap") / "sim"
    assert main(["sim", str(SCENARIOS / "seven.yaml"), "--out", str(out), "-q", "--no-plots"]) == 0
    return out


def test_sim_writes_every_topic_with_its_schema_and_one_pose_per_sample(seven):
    topics, summary = _read(seven / MCAP_FILE)
    t, ids, eta, _ = read_trajectory(seven / "trajectory.csv")
    assert list(ids) == list(range(1, 8))
    for vid in ids:
        poses = topics[f"/vehicle/{vid}/pose"]
        assert len(poses) == len(t) and {s for _, s, _ in poses} == {"foxglove.PoseInFrame"}
    assert {s for _, s, _ in topics["/tf"]} == {"foxglove.FrameTransforms"} and len(topics["/tf"]) == len(t) + 1
    assert {s for _, s, _ in topics["/scene"]} == {"foxglove.SceneUpdate"}
    every = round(1.0 / (SCENE_HZ * float(np.median(np.diff(t)))))
    assert len(topics["/scene"]) == len(range(0, len(t), every)) + ((len(t) - 1) % every != 0)
    assert len(topics["/swarm/metrics"]) == len(t)
    names = [m["name"] for _, s, m in topics["/events"]]
    assert "run_start" in names and "run_end" in names
    # a sim has no tlogs: each vehicle's frame channel is declared, with no message
    assert {c.topic for c in summary.channels.values()} >= {f"/vehicle/{v}/mavlink" for v in ids}
    assert not any(k.endswith("/mavlink") for k in topics)


def test_poses_equal_the_trajectory_at_the_same_times_on_the_scenario_clock(seven):
    topics, _ = _read(seven / MCAP_FILE)
    t, ids, eta, _ = read_trajectory(seven / "trajectory.csv")
    for j, vid in enumerate(ids):
        poses = topics[f"/vehicle/{vid}/pose"]
        times = np.array([lt for lt, _, _ in poses])
        assert np.array_equal(times, LOCKSTEP_TLOG_EPOCH_UNIX_S * 10**9 + np.round(t * 1e9).astype(np.int64))
        pos = np.array([[m["pose"]["position"][a] for a in "xyz"] for _, _, m in poses])
        assert np.array_equal(pos, eta[:, j, :3])  # (JSON keeps a double's every digit)
        q = np.array([[m["pose"]["orientation"][a] for a in "xyzw"] for _, _, m in poses])
        assert np.allclose(q, quaternion_ned(eta[:, j, 3], eta[:, j, 4], eta[:, j, 5]), atol=1e-12)
        stamp = poses[-1][2]["timestamp"]
        assert stamp["sec"] * 10**9 + stamp["nsec"] == times[-1]


def test_the_file_is_in_time_order_and_the_scene_shows_the_formation_closing(seven):
    topics, _ = _read(seven / MCAP_FILE)
    with open(seven / MCAP_FILE, "rb") as f:
        stamps = [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert stamps == sorted(stamps)
    first, last = (topics["/scene"][i][2]["entities"][0] for i in (0, -1))

    def error(entity):  # vehicles (the first 7 spheres) against their targets (the next 7)
        s = entity["spheres"]
        p = np.array([[x["pose"]["position"][a] for a in "xyz"] for x in s[:7]])
        h = np.array([[x["pose"]["position"][a] for a in "xyz"] for x in s[7:14]])
        return float(np.linalg.norm(p - h, axis=1).max())

    assert error(last) < 0.1 * error(first)
    fe = [m["formation_error_m"] for _, _, m in topics["/swarm/metrics"]]
    assert fe[-1] < 0.1 * fe[0]


def test_quaternion_is_fossens_zyx_rotation():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    rpy = rng.uniform(-1.5, 1.5, (50, 3))
    want = Rotation.from_euler("ZYX", rpy[:, ::-1]).as_quat()  # x, y, z, w
    got = quaternion_ned(rpy[:, 0], rpy[:, 1], rpy[:, 2])
    assert np.allclose(np.abs(np.sum(got * want, axis=1)), 1.0, atol=1e-12)


def test_a_lossy_link_s_shares_are_in_the_file_and_export_writes_the_same_file_again(tmp_path, write_yaml):
    import yaml

    data = yaml.safe_load((SCENARIOS / "seven.yaml").read_text())
    data.update(duration_s=6.0, link={"range_m": 1000, "loss": {"model": "bernoulli", "p": 0.2}})
    out = tmp_path / "sim"
    assert main(["sim", str(write_yaml(data)), "--out", str(out), "-q", "--no-plots"]) == exit_of(out)
    topics, _ = _read(out / MCAP_FILE)
    shares = [p["share"] for _, _, m in topics["/link/pairs"] for p in m["pairs"]]
    assert len(topics["/link/pairs"]) == 6 and len(shares) == 6 * 42
    assert abs(float(np.mean(shares)) - 0.8) < 0.03
    assert all(set(m["dropped"]) <= {"lost"} for _, _, m in topics["/link/pairs"])
    lines = topics["/scene"][-1][2]["entities"][0]["lines"][0]
    assert len(lines["points"]) == 2 * 21 and all(0.0 < c["g"] < 1.0 for c in lines["colors"])
    before = (out / MCAP_FILE).read_bytes()
    (out / MCAP_FILE).unlink()
    assert main(["export", str(out)]) == 0
    again, _ = _read(out / MCAP_FILE)
    assert again == topics and len((out / MCAP_FILE).read_bytes()) == len(before)


def test_no_mcap_writes_none_and_export_of_a_folder_that_is_not_a_run_is_one_line(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(
        ["sim", str(SCENARIOS / "seven.yaml"), "--duration-s", "1", "--out", str(out), "-q", "--no-plots", "--no-mcap"]
    ) == exit_of(out)
    assert (out / "trajectory.csv").exists() and not (out / MCAP_FILE).exists()
    assert main(["export", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path}: not a run folder (no scenario.yaml)" in err and "Traceback" not in err


def test_the_scene_s_first_and_last_frames_draw_the_v_forming(seven, tmp_path):
    from swarm_emu.results.mcapfile import draw_scene

    png = tmp_path / "scene.png"
    first, last = draw_scene(seven / MCAP_FILE, png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    assert first > 10.0 and last < 0.01  # (seven.yaml starts scattered and ends formed)


def test_the_shipped_foxglove_layout_names_only_topics_and_fields_a_run_has(seven):
    from swarm_emu.results.mcapfile import SCHEMAS

    layout = json.loads((SCENARIOS.parent / "docs" / "foxglove-layout.json").read_text())
    _, summary = _read(seven / MCAP_FILE)
    schema_of = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values() if c.schema_id}
    cfg = layout["configById"]
    named = [*cfg["3D!swarm"]["topics"], cfg["Log!events"]["topicToRender"], cfg["RawMessages!link"]["topicPath"]]
    named += [p["value"] for p in cfg["Plot!formation"]["paths"]]
    for ref in named:
        topic, _, field = ref.partition(".")
        assert topic in schema_of, ref
        assert not field or field in SCHEMAS[schema_of[topic]]["properties"], ref
    panels = set()

    def walk(node):
        if isinstance(node, str):
            panels.add(node)
        else:
            walk(node["first"])
            walk(node["second"])

    walk(layout["layout"])
    assert panels == set(cfg)


def test_events_take_their_own_time_else_their_wall_offset_on_the_run_s_clock():
    from swarm_emu.results.mcapfile import _event_t, _wall_scale

    events = [{"event": "run_start", "wall_s": 1.0}, {"event": "x", "wall_s": 2.0}, {"event": "run_end", "wall_s": 3.0}]
    scale = _wall_scale(events, 1.0, False, 30.0)  # lockstep: 30 s of the scenario in 2 s of wall time
    assert scale == 15.0 and _wall_scale(events, 1.0, True, 30.0) == 1.0
    assert _event_t(events[1], 0.02, 1.0, scale) == 15.0
    assert _event_t({"t": 4.5, "k": 10, "wall_s": 9.0}, 0.02, 1.0, scale) == 4.5  # its own t first
    assert _event_t({"k": 100, "wall_s": 9.0}, 0.02, 1.0, scale) == 2.0  # then its step
    assert _event_t({"wall_s": 0.5}, 0.02, 1.0, scale) == 0.0  # (before the start: at the start)


def test_a_failed_mcap_costs_the_run_nothing_and_says_so(tmp_path, monkeypatch, capsys):
    import swarm_emu.results.mcapfile as mcapfile

    def broken(*_a, **_k):
        raise ValueError("a bug of the writer")

    monkeypatch.setattr(mcapfile, "write_mcap", broken)
    out = tmp_path / "sim"
    assert main(
        ["sim", str(SCENARIOS / "seven.yaml"), "--duration-s", "1", "--out", str(out), "-q", "--no-plots"]
    ) == exit_of(out)
    assert (out / "summary.json").exists() and not (out / MCAP_FILE).exists()
    assert "warning: run.mcap not written (ValueError: a bug of the writer)" in capsys.readouterr().err
    failed = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines() if "mcap_failed" in x]
    assert failed and failed[0]["error"] == "ValueError: a bug of the writer"

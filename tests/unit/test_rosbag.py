"""export --rosbag2: read back with rosbags, its types and counts, its values the trajectory's."""

from __future__ import annotations

import numpy as np
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from swarm_emu.cli import main
from swarm_emu.results.rosbag import body_twist
from swarm_emu.results.runfolder import read_trajectory
from tests.conftest import SCENARIOS, exit_of
from vehicle.clock import LOCKSTEP_TLOG_EPOCH_UNIX_S


def test_a_rosbag2_of_a_run_holds_odometry_and_tf_equal_to_the_trajectory(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(
        ["sim", str(SCENARIOS / "seven.yaml"), "--duration-s", "4", "--out", str(out), "-q", "--no-plots", "--no-mcap"]
    ) == exit_of(out)
    assert main(["export", str(out), "--rosbag2"]) == 0
    assert not (out / "run.mcap").exists()  # (only the format asked for)
    t, ids, eta, eta_dot = read_trajectory(out / "trajectory.csv")
    ts = get_typestore(Stores.ROS2_HUMBLE)
    got: dict[str, list] = {}
    with Reader(out / "rosbag2") as r:
        kinds = {c.topic: (c.msgtype, c.msgcount) for c in r.connections}
        for c, stamp, raw in r.messages():
            got.setdefault(c.topic, []).append((stamp, ts.deserialize_cdr(raw, c.msgtype)))
    assert kinds["/tf"] == ("tf2_msgs/msg/TFMessage", len(t)) and kinds["/tf_static"][1] == 1
    for j, vid in enumerate(ids):
        assert kinds[f"/vehicle_{vid}/odom"] == ("nav_msgs/msg/Odometry", len(t))
        msgs = got[f"/vehicle_{vid}/odom"]
        assert [s for s, _ in msgs] == list(LOCKSTEP_TLOG_EPOCH_UNIX_S * 10**9 + np.round(t * 1e9).astype(np.int64))
        pos = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z] for _, m in msgs])
        assert np.array_equal(pos, eta[:, j, :3]) and {m.child_frame_id for _, m in msgs} == {f"vehicle_{vid}"}
        v = np.array([[m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z] for _, m in msgs])
        assert np.allclose(v, body_twist(eta[:, j], eta_dot[:, j])[0])
    tf0 = got["/tf"][0][1].transforms
    assert [x.child_frame_id for x in tf0] == [f"vehicle_{v}" for v in ids] and tf0[0].header.frame_id == "ned"
    assert got["/tf_static"][0][1].transforms[0].child_frame_id == "ned"
    assert main(["export", str(out), "--rosbag2"]) == 2 and "exists; --force replaces it" in capsys.readouterr().err


def test_body_twist_turns_ned_rates_into_the_body_frame():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(5)
    eta = np.column_stack([rng.normal(size=(40, 3)), rng.uniform(-1.2, 1.2, (40, 3))])
    eta_dot = rng.normal(size=(40, 6))
    v, w = body_twist(eta, eta_dot)
    R = Rotation.from_euler("ZYX", eta[:, [5, 4, 3]]).as_matrix()  # body to NED
    assert np.allclose(np.einsum("kij,kj->ki", R, v), eta_dot[:, :3])  # back to NED
    # the Euler rates from the body rates (Fossen 2.29): T(Theta) w
    phi, th = eta[:, 3], eta[:, 4]
    back = np.column_stack(
        [
            w[:, 0] + np.tan(th) * (np.sin(phi) * w[:, 1] + np.cos(phi) * w[:, 2]),
            np.cos(phi) * w[:, 1] - np.sin(phi) * w[:, 2],
            (np.sin(phi) * w[:, 1] + np.cos(phi) * w[:, 2]) / np.cos(th),
        ]
    )
    assert np.allclose(back, eta_dot[:, 3:])

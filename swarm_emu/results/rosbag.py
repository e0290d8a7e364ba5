"""``swarm-emu export RUN --rosbag2``: a run as a rosbag2 for ROS 2 users (``ros2 bag play`` into rviz).

Written with the ``rosbags`` library (no ROS installation needed; the ``ros`` extra), CDR-encoded,
sqlite3 storage as ROS 2 Humble records by default, into ``RUN/rosbag2/``:

    /vehicle_<id>/odom   nav_msgs/msg/Odometry    each trajectory sample: pose in frame ``ned``, child frame
                                                  ``vehicle_<id>``; twist in the child (body) frame, as
                                                  Odometry wants it: R^T eta_dot's linear part, and the
                                                  Euler rates turned into body rates (Fossen's T(Theta)^-1)
    /tf                  tf2_msgs/msg/TFMessage   ``ned`` -> ``vehicle_<id>``, each sample
    /tf_static           tf2_msgs/msg/TFMessage   ``world`` (z up) -> ``ned``, once

Topic and frame names take ``vehicle_<id>``: a ROS 2 name's token may not begin with a digit.  Time is
the run's own, as in run.mcap (results.mcapfile).
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from swarm_emu.errors import InputError
from swarm_emu.results.mcapfile import _events, _origin_ns, quaternion_ned

__all__ = ["export_rosbag2", "ROSBAG_DIR", "body_twist"]

ROSBAG_DIR = "rosbag2"


def body_twist(eta: np.ndarray, eta_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((K, 3) body linear velocity, (K, 3) body angular rates p, q, r) of NED states eta, eta_dot (K, 6)."""
    phi, theta, psi = eta[:, 3], eta[:, 4], eta[:, 5]
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    # R = R_z(psi) R_y(theta) R_x(phi), body to NED (Fossen 2.18); v_body = R^T v_ned
    R = np.stack(
        [
            np.stack([cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st], -1),
            np.stack([sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf], -1),
            np.stack([-st, ct * sf, ct * cf], -1),
        ],
        -2,
    )
    v = np.einsum("kji,kj->ki", R, eta_dot[:, :3])
    dphi, dtheta, dpsi = eta_dot[:, 3], eta_dot[:, 4], eta_dot[:, 5]
    w = np.stack([dphi - dpsi * st, dtheta * cf + dpsi * ct * sf, -dtheta * sf + dpsi * ct * cf], -1)
    return v, w


def _latched() -> Any:
    """/tf_static's QoS as tf2 publishes it (transient local: a late subscriber, rviz, still gets it)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    never = QosTime(sec=0, nsec=0)
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=1,
        reliability=QosReliability.RELIABLE,
        durability=QosDurability.TRANSIENT_LOCAL,
        deadline=never,
        lifespan=never,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=never,
        avoid_ros_namespace_conventions=False,
    )


def export_rosbag2(path: Path, *, force: bool = False) -> Path:
    """``RUN/rosbag2/`` from the run folder's scenario.yaml and trajectory.csv (and events.jsonl's clock)."""
    try:
        from rosbags.rosbag2 import Writer
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise InputError("--rosbag2 needs the rosbags library: pip install 'swarm-emu[ros]'") from None
    from swarm_emu.results.runfolder import read_trajectory

    path = Path(path)
    t, ids, eta, eta_dot = read_trajectory(path / "trajectory.csv", hold_gaps=True)
    origin, _ = _origin_ns(_events(path))
    out = path / ROSBAG_DIR
    if out.exists():
        if not force:
            raise InputError(f"{out}: exists; --force replaces it")
        shutil.rmtree(out)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Odometry, TFMessage = T["nav_msgs/msg/Odometry"], T["tf2_msgs/msg/TFMessage"]
    Pose, PoseCov = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/PoseWithCovariance"]
    Twist, TwistCov = T["geometry_msgs/msg/Twist"], T["geometry_msgs/msg/TwistWithCovariance"]
    Point, Quat, Vec3 = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Vector3"]
    Transform, Stamped = T["geometry_msgs/msg/Transform"], T["geometry_msgs/msg/TransformStamped"]
    zero_cov = np.zeros(36, dtype=np.float64)
    ns = origin + np.round(np.asarray(t, float) * 1e9).astype(np.int64)

    def stamp(n: int) -> Any:
        return Time(sec=int(n // 1_000_000_000), nanosec=int(n % 1_000_000_000))

    with Writer(out, version=8) as w:
        odom = {int(v): w.add_connection(f"/vehicle_{int(v)}/odom", Odometry.__msgtype__, typestore=ts) for v in ids}
        tf = w.add_connection("/tf", TFMessage.__msgtype__, typestore=ts)
        static = w.add_connection("/tf_static", TFMessage.__msgtype__, typestore=ts, offered_qos_profiles=[_latched()])
        if len(t):
            half = math.sqrt(0.5)  # world (z up) -> ned: half a turn about (x + y) / sqrt(2)
            root = Stamped(
                header=Header(stamp=stamp(int(ns[0])), frame_id="world"),
                child_frame_id="ned",
                transform=Transform(translation=Vec3(x=0.0, y=0.0, z=0.0), rotation=Quat(x=half, y=half, z=0.0, w=0.0)),
            )
            w.write(static, int(ns[0]), ts.serialize_cdr(TFMessage(transforms=[root]), TFMessage.__msgtype__))
        per = []
        for j, vid in enumerate(ids):
            v, om = body_twist(eta[:, j], eta_dot[:, j])
            per.append((int(vid), quaternion_ned(eta[:, j, 3], eta[:, j, 4], eta[:, j, 5]), v, om))
        for k in range(len(t)):
            n_k = int(ns[k])
            transforms = []
            for j, (vid, q, v, om) in enumerate(per):
                x, y, z = (float(a) for a in eta[k, j, :3])
                rot = Quat(x=float(q[k, 0]), y=float(q[k, 1]), z=float(q[k, 2]), w=float(q[k, 3]))
                msg = Odometry(
                    header=Header(stamp=stamp(n_k), frame_id="ned"),
                    child_frame_id=f"vehicle_{vid}",
                    pose=PoseCov(pose=Pose(position=Point(x=x, y=y, z=z), orientation=rot), covariance=zero_cov),
                    twist=TwistCov(
                        twist=Twist(
                            linear=Vec3(x=float(v[k, 0]), y=float(v[k, 1]), z=float(v[k, 2])),
                            angular=Vec3(x=float(om[k, 0]), y=float(om[k, 1]), z=float(om[k, 2])),
                        ),
                        covariance=zero_cov,
                    ),
                )
                w.write(odom[vid], n_k, ts.serialize_cdr(msg, Odometry.__msgtype__))
                transforms.append(
                    Stamped(
                        header=Header(stamp=stamp(n_k), frame_id="ned"),
                        child_frame_id=f"vehicle_{vid}",
                        transform=Transform(translation=Vec3(x=x, y=y, z=z), rotation=rot),
                    )
                )
            w.write(tf, n_k, ts.serialize_cdr(TFMessage(transforms=transforms), TFMessage.__msgtype__))
    return out

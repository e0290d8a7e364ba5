"""The command line of a finished run's folder: ``swarm-emu export`` (registered by swarm_emu.cli)."""

from __future__ import annotations

import argparse
from pathlib import Path

from swarm_emu.errors import EXIT_OK, InputError

__all__ = ["export_parsers"]


def export_parsers(sub, epilog: str) -> None:
    """`swarm-emu export`."""
    ex = sub.add_parser(
        "export",
        help="a run folder as run.mcap (Foxglove) or a rosbag2 (ROS 2)",
        description="--mcap (the default) writes RUN/run.mcap from the folder's scenario.yaml, trajectory.csv, "
        "events.jsonl, link_decisions.npy and tlogs: every vehicle's pose, the transforms, a 3D "
        "scene (vehicles, targets, links in range coloured by the share delivered), the formation "
        "metrics, the link's per-pair shares, the events as a log and the MAVLink frames, on the "
        "run's own clock (docs/run-folder.md).  `sim` and `up` write it themselves unless "
        "--no-mcap.  --rosbag2 writes RUN/rosbag2/ (sqlite3, CDR): nav_msgs/Odometry per vehicle "
        "on /vehicle_<id>/odom and tf2_msgs/TFMessage on /tf and /tf_static, for `ros2 bag play` "
        "into rviz (the rosbags library: pip install 'swarm-emu[ros]'; no ROS needed).",
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ex.add_argument("run", metavar="RUN", help="a run folder (the --out of sim or up)")
    ex.add_argument("--mcap", action="store_true", help="write RUN/run.mcap (the default when no format is given)")
    ex.add_argument("--rosbag2", action="store_true", help="write RUN/rosbag2/")
    ex.add_argument("--force", action="store_true", help="replace an existing RUN/rosbag2/")
    ex.set_defaults(func=_export)


def _export(args) -> int:
    from swarm_emu.results.mcapfile import export_mcap

    run = Path(args.run)
    missing = [f for f in ("scenario.yaml", "trajectory.csv") if not (run / f).is_file()]
    if missing:
        raise InputError(f"{run}: not a run folder (no {missing[0]}); give the --out of a `sim` or `up`")
    try:
        if args.mcap or not args.rosbag2:
            print(export_mcap(run))
        if args.rosbag2:
            from swarm_emu.results.rosbag import export_rosbag2

            print(export_rosbag2(run, force=args.force))
    except OSError as e:
        raise InputError(f"{run}: cannot write there: {e.strerror or e}") from None
    return EXIT_OK

"""The command line of a finished run's folder: ``swarm-emu export`` (registered by swarm_emu.cli)."""

from __future__ import annotations

import argparse
from pathlib import Path

from swarm_emu.errors import EXIT_OK, InputError

__all__ = ["export_parsers"]


def export_parsers(sub, epilog: str) -> None:
    """`swarm-emu export`."""
    ex = sub.add_parser("export", help="write a run folder's run.mcap again (for Foxglove), e.g. for an old folder",
                        description="Writes RUN/run.mcap from the folder's scenario.yaml, trajectory.csv, "
                        "events.jsonl, link_decisions.npy and tlogs: every vehicle's pose, the transforms, a 3D "
                        "scene (vehicles, targets, links in range coloured by the share delivered), the formation "
                        "metrics, the link's per-pair shares, the events as a log and the MAVLink frames, on the "
                        "run's own clock (docs/run-folder.md).  `sim` and `up` write it themselves unless "
                        "--no-mcap.", epilog=epilog, formatter_class=argparse.RawDescriptionHelpFormatter)
    ex.add_argument("run", metavar="RUN", help="a run folder (the --out of sim or up)")
    ex.add_argument("--mcap", action="store_true", default=True, help="write run.mcap (the default, and only, format)")
    ex.set_defaults(func=_export)


def _export(args) -> int:
    from swarm_emu.results.mcapfile import export_mcap

    run = Path(args.run)
    missing = [f for f in ("scenario.yaml", "trajectory.csv") if not (run / f).is_file()]
    if missing:
        raise InputError(f"{run}: not a run folder (no {missing[0]}); give the --out of a `sim` or `up`")
    try:
        out = export_mcap(run)
    except OSError as e:
        raise InputError(f"{run}: cannot write run.mcap: {e.strerror or e}") from None
    print(out)
    return EXIT_OK

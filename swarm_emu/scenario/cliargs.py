"""What every command that runs a scenario shares on the command line (``sim``, ``up``): its arguments,
and the scenario with its overrides applied, each held to the bounds of its key in the file."""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["run_args", "apply_overrides"]


def run_args(sp: argparse.ArgumentParser) -> None:
    """The arguments every command that runs a scenario takes (sim, up)."""
    sp.add_argument("file", metavar="FILE", help="scenario YAML")
    sp.add_argument("--out", metavar="DIR", help="run folder (default runs/<UTC timestamp>-<name>)")
    sp.add_argument("--seed", type=int, help="override the scenario's seed")
    sp.add_argument("--duration-s", type=float, metavar="S", help="override the scenario's duration_s")
    sp.add_argument("--quiet", "-q", action="store_true", help="no progress or status output (for CI)")
    sp.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    sp.add_argument("--no-mcap", action="store_true", help="skip run.mcap (the run for Foxglove: docs/run-folder.md)")
    sp.add_argument("--junit", metavar="FILE", help="also write the expectations as JUnit XML")
    sp.add_argument(
        "--force",
        action="store_true",
        help="replace an existing --out folder whole (never appended "
        "to) if a run made it (never the current, home or scenario's folder), and write a trajectory "
        "larger than the usual bound",
    )
    sp.add_argument(
        "--out-mode",
        choices=("700", "750", "755"),
        default="700",
        help="permissions of the run folder (default 700: only you; its tlogs and endpoints.json "
        "show where every vehicle is and how to reach it); 750: your group may read it",
    )


_OVERRIDES = {"seed": "--seed", "duration_s": "--duration-s", "clock": "--clock"}  # key: flag


def apply_overrides(sc, args):
    """The scenario with its command-line overrides, each held to the bounds of its key in the file."""
    from swarm_emu.scenario import with_overrides

    for key, flag in _OVERRIDES.items():
        value = getattr(args, key, None)
        if value is not None:
            sc = with_overrides(sc, flag, **{key: value})
    if getattr(args, "transport", None):
        sc = with_overrides(sc, "--transport", transport=args.transport)
    mav = {
        flag: value
        for flag, key, value in (
            ("--gcs", "gcs", getattr(args, "gcs", None)),
            ("--base-port", "base_port", getattr(args, "base_port", None)),
            ("--via", "via", getattr(args, "via", None)),
            ("--gcs-control", "gcs_control", getattr(args, "gcs_control", None)),
        )
        if value is not None
    }
    for flag, value in mav.items():
        key = flag.removeprefix("--").replace("-", "_")
        sc = with_overrides(sc, flag, mavlink={**_plain(sc.mavlink), key: value})
    if getattr(args, "signing_key", None):
        sc = with_overrides(
            sc,
            "--signing-key",
            signing={"key_file": str(Path(args.signing_key).resolve()), "require": sc.signing.require},
        )
    if getattr(args, "allow_publish", None):  # recorded in scenario.yaml: the run reproduces with it
        sc = with_overrides(
            sc, "--allow-publish", access={"external_publish": [*sc.access.external_publish, *args.allow_publish]}
        )
    return sc


def _plain(section) -> dict:
    import msgspec

    return {k: v for k, v in msgspec.to_builtins(section).items() if v is not None}

"""The campaign commands of the CLI: ``swarm-emu sweep`` and ``swarm-emu report`` (``swarm_emu.cli`` mounts
them), and what ``validate`` says of a campaign file."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from swarm_emu.errors import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, InputError, ScenarioError

__all__ = ["campaign_parsers", "is_campaign", "validate_campaign"]


def campaign_parsers(sub, epilog: str) -> None:
    """Add sweep and report to the CLI's subcommands."""
    _sweep_parser(sub, epilog)
    _report_parser(sub)


def _sweep_parser(sub, epilog: str) -> None:
    """`swarm-emu sweep`."""
    sw = sub.add_parser(
        "sweep",
        help="run a campaign: a scenario over a grid (or sample) of its keys and seeds",
        description="Run every point of CAMPAIGN (a scenario with axes over its keys, seeds, "
        "metrics and expectations) on Dask: an embedded local cluster by default (one worker per "
        "core, TLS on loopback), or --scheduler.  Writes DIR/results.parquet (a row per point), "
        "each point's summary under DIR/runs/<key>/, figures, report.md and junit.xml.  Ctrl-C "
        "writes what is done; --resume runs the rest.",
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sw.add_argument("file", metavar="CAMPAIGN", help="campaign YAML (see campaigns/)")
    sw.add_argument("--out", metavar="DIR", help="campaign folder (default runs/<UTC timestamp>-<name>)")
    sw.add_argument("--resume", action="store_true", help="continue DIR: run only the points that have no row")
    sw.add_argument("--force", action="store_true", help="replace an existing campaign folder DIR whole")
    sw.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="worker processes of the embedded cluster (default: one per core; a realtime campaign always uses one)",
    )
    sw.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a running Dask scheduler (tls://HOST:PORT with "
        "Dask's TLS configuration, or tcp://HOST:PORT on a network you trust) instead of the "
        "embedded cluster",
    )
    sw.add_argument(
        "--smoke",
        action="store_true",
        help="a reduced grid: each axis at its first and last value, one seed (try a campaign before paying for it)",
    )
    sw.add_argument("--quiet", "-q", action="store_true", help="no progress output")
    sw.add_argument("--no-plots", action="store_true", help="skip the figures")
    sw.add_argument("--junit", metavar="FILE", help="also write the campaign's expectations as JUnit XML here")
    sw.add_argument(
        "--out-mode",
        choices=("700", "750", "755"),
        default="700",
        help="permissions of the campaign folder (default 700)",
    )
    sw.set_defaults(func=_sweep)


def _report_parser(sub) -> None:
    """`swarm-emu report`."""
    rp = sub.add_parser(
        "report",
        help="redraw a campaign's figures and report.md from its results table",
        description="Redraw DIR/figures and DIR/report.md from DIR/results.parquet alone.",
    )
    rp.add_argument("dir", metavar="DIR", help="a campaign folder (the --out of `swarm-emu sweep`)")
    rp.set_defaults(func=_report)


def is_campaign(path: str) -> bool:
    """A campaign file names a scenario file; a scenario file does not (a cheap look before the real parse)."""
    from swarm_emu.scenario.yamlsrc import load_yaml

    try:
        value, _ = load_yaml(path)
    except ScenarioError:
        return False
    return isinstance(value, dict) and isinstance(value.get("scenario"), str)


def validate_campaign(path: str) -> str:
    """The line ``validate`` prints for a sound campaign file (ScenarioError otherwise)."""
    from swarm_emu.campaign.load import load_campaign

    plan = load_campaign(path)
    return (
        f"{path}: ok (campaign of {len(plan.points)} {plan.mode} points of {plan.campaign.scenario}; "
        f"axes {', '.join(plan.axes) or 'none'})"
    )


def _sweep(args) -> int:
    from swarm_emu.campaign.load import load_campaign
    from swarm_emu.campaign.runner import run_campaign

    plan = load_campaign(args.file, smoke=args.smoke)
    summary = run_campaign(
        plan,
        args.out,
        resume=args.resume,
        force=args.force,
        workers=args.workers,
        scheduler=args.scheduler,
        quiet=args.quiet,
        junit=args.junit,
        plots=not args.no_plots,
        out_mode=int(args.out_mode, 8),
    )
    if summary["interrupted"]:
        return EXIT_INTERRUPTED
    return EXIT_OK if summary["passed"] else EXIT_FAILED


def _report(args) -> int:
    from swarm_emu.campaign.report import draw_report
    from swarm_emu.campaign.table import TABLE, read_table

    table = Path(args.dir) / TABLE
    if not table.is_file():
        raise InputError(f"{args.dir}: has no {TABLE}; give the folder of a `swarm-emu sweep`")
    try:
        cols, meta = read_table(table)
        info = json.loads(meta["swarm_emu.campaign"])
    except (KeyError, ValueError, OSError) as e:
        raise InputError(f"{table}: is not a campaign's results table ({type(e).__name__}: {e})") from None
    path = draw_report(args.dir, cols, info)
    print(f"wrote {path} and {Path(args.dir) / 'figures'}")
    return EXIT_OK

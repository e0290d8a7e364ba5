"""The command line of the in-process simulator: ``swarm-emu sim`` (registered by swarm_emu.cli)."""

from __future__ import annotations

import argparse

from swarm_emu.errors import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK
from swarm_emu.scenario.cliargs import apply_overrides, run_args

__all__ = ["sim_parsers"]


def sim_parsers(sub, epilog: str) -> None:
    """`swarm-emu sim`."""
    _sim_parser(sub, epilog)


def _sim_parser(sub, epilog: str) -> None:
    """`swarm-emu sim`."""
    s = sub.add_parser(
        "sim",
        help="run a scenario in one process (vectorised, deterministic)",
        description="Run every vehicle of a scenario in this process and write a run folder.",
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    run_args(s)
    s.set_defaults(func=_sim)


def _sim(args) -> int:
    from swarm_emu.scenario import load_scenario
    from swarm_emu.sim.runner import run_sim

    sc = apply_overrides(load_scenario(args.file), args)
    summary = run_sim(
        sc,
        out=args.out,
        quiet=args.quiet,
        plots=not args.no_plots,
        junit=args.junit,
        force=args.force,
        out_mode=int(args.out_mode, 8),
        mcap=not args.no_mcap,
    )
    if summary.get("interrupted"):
        return EXIT_INTERRUPTED
    return EXIT_OK if summary["passed"] else EXIT_FAILED

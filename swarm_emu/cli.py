"""The ``swarm-emu`` command line: a thin layer over library calls.

    swarm-emu validate | schema | sim | up | sweep | report | bench | ...   (``swarm-emu --help``)

``main(argv) -> int`` never raises for bad input: it prints one clear line and
returns the exit code documented in ``swarm_emu.errors``.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path
from typing import Sequence

from swarm_emu import __version__
from swarm_emu.campaign.commands import campaign_parsers, is_campaign, validate_campaign
from swarm_emu.errors import EXIT_INTERRUPTED, EXIT_OK, EXIT_RUN, EXIT_USAGE, InputError, RunError, ScenarioError
from swarm_emu.results.commands import export_parsers
from swarm_emu.sim.commands import sim_parsers
from swarm_emu.stack.commands import stack_parsers
from swarm_emu.up.commands import attack_parsers, up_parsers, view_parsers

__all__ = ["main", "build_parser"]

BENCHES = (
    "sim",
    "up",
    "link",
    "e2e",
    "hostile",
    "mavlink",
    "faults",
    "stack",
    "scale",
    "sweep",
    "radio",
    "hosts",
    "mcap",
    "view",
    "soak",
    "cells",
)  # bench.TARGETS, held to it by tests/unit/test_inputs.py (importing bench here would load numba)
EPILOG = """exit codes: 0 all expectations passed, 1 an expectation failed, 2 bad input or usage,
3 the run could not be carried out, 130 interrupted (the run folder is still complete)"""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # usage errors exit 2 with the usage line, never a traceback
        self.print_usage(sys.stderr)
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="swarm-emu",
        description="A MAVLink-speaking emulator of a swarm of AUVs running the "
        "finite-time consensus formation law of Yuan et al.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"swarm-emu {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    # one function a command, each naming its handler (set_defaults(func=...)); each room registers its own
    for add in (
        _validate_parser,
        _schema_parser,
        sim_parsers,
        up_parsers,
        attack_parsers,
        view_parsers,
        stack_parsers,
        export_parsers,
        campaign_parsers,
        _bench_parser,
    ):
        add(sub, EPILOG)
    return p


def _validate_parser(sub, epilog: str) -> None:
    """`swarm-emu validate`."""
    v = sub.add_parser("validate", help="check scenario and campaign files and report the first error in each")
    v.add_argument("files", nargs="+", metavar="FILE")
    v.add_argument("--resolved", action="store_true", help="print each scenario with every default filled in")
    v.set_defaults(func=_validate)


def _schema_parser(sub, epilog: str) -> None:
    """`swarm-emu schema`."""
    sc = sub.add_parser(
        "schema",
        help="print the JSON Schema of scenario files (for editors)",
        description="Print the JSON Schema of a scenario file, from the same declaration that "
        "validates scenarios: point an editor's YAML support at it to complete and check "
        "scenario files (e.g. '# yaml-language-server: $schema=scenario.schema.json').",
    )
    sc.add_argument("--out", metavar="FILE", help="write it to FILE instead of standard output")
    sc.add_argument("--campaign", action="store_true", help="the schema of campaign files (swarm-emu sweep) instead")
    sc.add_argument(
        "--markdown", action="store_true", help="the scenario reference as Markdown (docs/scenario-reference.md)"
    )
    sc.set_defaults(func=_schema)


def _bench_parser(sub, epilog: str) -> None:
    """`swarm-emu bench`."""
    b = sub.add_parser("bench", help="benchmarks: print figures (not a pass/fail test)")
    b.add_argument(
        "what",
        choices=BENCHES,
        help="sim: simulator throughput; up: the process swarm (real time and lockstep); link: "
        "the link model; e2e: whole commands as a user runs them; hostile: a real-time swarm under "
        "each attack; faults: fault onset precision, a schedule's cost at 40 x 50 Hz, "
        "kill-to-rejoin; stack: a swarm through swarm-emu channel, the delay measurement's error, "
        "fit-link's time; scale: modelled links (lossy, acoustic, faults) at 40 x 50 Hz beside the "
        "ideal link, interleaved, and the whole lockstep command; sweep: a 1,000-point campaign "
        "against a shell loop, an external Dask cluster, lockstep points in parallel; radio: 7 and 20 "
        "vehicles on serial radios through swarm-emu radio at 57,600 and 115,200 baud; soak: 40 x 50 Hz over "
        "UDP with a lossy link for 10 minutes, minute by minute; cells: 120 x 20 Hz over a 300 m field with "
        "range-limited delivery (link.cells), and 80 x 50 Hz over UDP",
    )
    b.add_argument(
        "--transport",
        choices=("zenoh", "mavlink"),
        help="with up: mavlink runs the `up` figures over both transports side by side, signed and "
        "unsigned, with the codec per frame and the ground station's books (same as `bench mavlink`)",
    )
    b.add_argument("--quick", action="store_true", help="smaller sizes, for a smoke run")
    b.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    b.set_defaults(func=_bench)


def _validate(args) -> int:
    from swarm_emu.scenario import load_scenario, scenario_yaml

    code = EXIT_OK
    for f in args.files:
        try:
            if is_campaign(f):
                print(validate_campaign(f))
                continue
            sc = load_scenario(f)
        except ScenarioError as e:
            print(f"error: {e}", file=sys.stderr)
            code = EXIT_USAGE
            continue
        if args.resolved:
            print(f"# {f}")
            print(scenario_yaml(sc), end="")
        else:
            print(f"{f}: ok ({sc.count} vehicles, {sc.duration_s:g} s at {sc.rate_hz:g} Hz, clock {sc.clock})")
    return code


def _schema(args) -> int:
    import json

    from swarm_emu.scenario import json_schema

    if args.campaign:
        from swarm_emu.campaign.spec import json_schema
    if args.markdown and args.campaign:
        raise InputError(
            "--markdown is the scenario reference; campaign files have their JSON Schema only "
            "(swarm-emu schema --campaign), and docs/campaigns.md"
        )
    if args.markdown:
        from swarm_emu.scenario.reference import reference_markdown

        text = reference_markdown()
    else:
        text = json.dumps(json_schema(), indent=2) + "\n"
    try:
        Path(args.out).write_text(text, encoding="utf-8") if args.out else sys.stdout.write(text)
    except OSError as e:
        raise InputError(f"{args.out}: cannot write: {e.strerror}") from None
    return EXIT_OK


def _bench(args) -> int:
    from swarm_emu import bench

    what = "mavlink" if args.what == "up" and args.transport == "mavlink" else args.what
    return bench.run(what, quick=args.quick, json_path=args.json)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return EXIT_USAGE
    _log_to_stderr(quiet=bool(getattr(args, "quiet", False)))
    try:
        return args.func(args)
    except (ScenarioError, InputError) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except RunError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_RUN
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_OK


class _Stderr(logging.Handler):
    """Log records as ``level: message`` lines on the current sys.stderr (a test's capture included)."""

    def emit(self, record: logging.LogRecord) -> None:
        level = "note" if record.levelno == logging.INFO else record.levelname.lower()
        print(f"{level}: {record.getMessage()}", file=sys.stderr, flush=True)


def _log_to_stderr(quiet: bool) -> None:
    """What the library says along the way (``logging.getLogger("swarm_emu...")``): notes and warnings on
    stderr, only errors with --quiet.  Set again by every command (tests run several in one process)."""
    root = logging.getLogger("swarm_emu")
    if not any(isinstance(h, _Stderr) for h in root.handlers):
        root.addHandler(_Stderr())
        root.propagate = False
    root.setLevel(logging.ERROR if quiet else logging.INFO)


def entry() -> None:
    """The ``swarm-emu`` command: main(), then out without the interpreter's teardown.  Every file of the
    run is closed by then; unwinding zenoh's runtime and numba's modules made every command ~0.2 s longer."""
    try:
        code = main()
    finally:
        from swarm_emu.up.spawner import discard_prestarted

        discard_prestarted()  # (a fork server started for `up` that failed before it took it)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    entry()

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
from swarm_emu.errors import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_RUN,
    EXIT_USAGE,
    InputError,
    RunError,
    ScenarioError,
)
from swarm_emu.results.commands import export_parsers
from swarm_emu.scenario.faultspec import LIVE_LINK_FAULTS
from swarm_emu.stack.commands import stack_parsers
from swarm_emu.up.commands import attack_parsers, view_parsers
from vehicle.faults import LIVE as LIVE_VEHICLE_FAULTS

__all__ = ["main", "build_parser"]

BENCHES = ("sim", "up", "link", "e2e", "hostile", "mavlink", "faults", "stack", "scale", "sweep", "radio", "hosts", "mcap", "view")  # bench.TARGETS
EPILOG = """exit codes: 0 all expectations passed, 1 an expectation failed, 2 bad input or usage,
3 the run could not be carried out, 130 interrupted (the run folder is still complete)"""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # usage errors exit 2 with the usage line, never a traceback
        self.print_usage(sys.stderr)
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="swarm-emu", description="A MAVLink-speaking emulator of a swarm of AUVs running the "
                "finite-time consensus formation law of Yuan et al.", epilog=EPILOG,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"swarm-emu {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    # one function a command, each naming its handler (set_defaults(func=...))
    for add in (_control_parsers, _status_parser, _keygen_parser,
                _fit_link_parser, _validate_parser, _sim_parser, _up_parser, _schema_parser, _bench_parser):
        add(sub)
    attack_parsers(sub, EPILOG)
    view_parsers(sub, EPILOG)
    stack_parsers(sub, EPILOG)
    export_parsers(sub, EPILOG)
    campaign_parsers(sub, EPILOG)
    return p


def _control_parsers(sub) -> None:
    """inject and clear: live faults on a running swarm."""
    for op, what in (("inject", "begin a vehicle fault on a running swarm"), ("clear", "end a live fault")):
        ij = sub.add_parser(op, help=what, description=f"{what[0].upper()}{what[1:]} (`swarm-emu up`), through its "
                            "router: the orchestrator checks the request and answers; each vehicle takes the fault "
                            "2 steps after it hears it and records that step in events.jsonl; the run's "
                            "scenario-replay.yaml then holds it as a scheduled fault.", epilog=EPILOG,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
        ij.set_defaults(func=_control)
        ij.add_argument("run", metavar="RUN", help="the run folder of a running `up` (its --out)")
        ij.add_argument("type", choices=(*LIVE_VEHICLE_FAULTS, *LIVE_LINK_FAULTS),
                        help="the fault: a vehicle's (thruster, wrong, stuck, radio_off: it sends and takes no "
                             "state) or the link's, for the whole swarm from one step on (real time)")
        ij.add_argument("--vehicles", type=int, nargs="+", metavar="ID",
                        help="its targets (vehicle faults; blackout; loss_burst and delay_spike: receivers)")
        if op == "inject":
            ij.add_argument("--direction", choices=("rx", "tx", "both"), help="blackout: default both")
            ij.add_argument("--groups", nargs="+", metavar="IDS", help="partition: groups as comma-separated ids, "
                                                                         "e.g. --groups 1,2,3 4,5")
            ij.add_argument("--src", type=int, nargs="+", metavar="ID", help="one_way: senders no longer heard")
            ij.add_argument("--dst", type=int, nargs="+", metavar="ID", help="one_way: by these receivers")
            ij.add_argument("--loss", type=float, help="loss_burst: the probability a frame is lost")
            ij.add_argument("--extra-delay-ms", type=float, help="delay_spike: added to every frame's delay")
            ij.add_argument("--fraction", type=float, help="thruster: the share of the acceleration limit left "
                                                             "(0: none)")
            ij.add_argument("--bias-m", type=float, nargs=3, metavar=("N", "E", "D"),
                            help="wrong: the bias on the position it broadcasts (m)")


def _status_parser(sub) -> None:
    """`swarm-emu status`."""
    st = sub.add_parser("status", help="ask a running swarm where it is",
                        description="Ask a running `swarm-emu up` for its roster and each vehicle's step.")
    st.add_argument("run", metavar="RUN", help="the run folder of a running `up` (its --out)")
    st.set_defaults(func=_control)


def _keygen_parser(sub) -> None:
    """`swarm-emu keygen`."""
    kg = sub.add_parser("keygen", help="write a new MAVLink signing key (32 random bytes, as hex) to a new file",
                        description="Write a new random MAVLink 2 signing key to FILE (created 0600; an existing "
                        "file is never replaced).  Use it with --signing-key FILE or signing.key_file.")
    kg.add_argument("file", metavar="FILE")
    kg.set_defaults(func=_keygen)


def _fit_link_parser(sub) -> None:
    """`swarm-emu fit-link`."""
    fl = sub.add_parser("fit-link", help="fit a link model to what a comms stack did in a run",
                        description="Fit a link section in the scenario's own vocabulary (range, delay base + "
                        "distance / sound speed if the data show one, jitter, Bernoulli or Gilbert-Elliott loss) to "
                        "the frames a run with link.external measured; print it with its goodness of fit and write "
                        "RUN/fitted-link.yaml, a scenario that `sim` runs with it.", epilog=EPILOG,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    fl.add_argument("run", metavar="RUN", help="the run folder of an `up` with link.external")
    fl.set_defaults(func=_fit_link)


def _validate_parser(sub) -> None:
    """`swarm-emu validate`."""
    v = sub.add_parser("validate", help="check scenario and campaign files and report the first error in each")
    v.add_argument("files", nargs="+", metavar="FILE")
    v.add_argument("--resolved", action="store_true", help="print each scenario with every default filled in")
    v.set_defaults(func=_validate)


def _run_args(sp: argparse.ArgumentParser) -> None:
    """The arguments every command that runs a scenario takes (sim, up)."""
    sp.add_argument("file", metavar="FILE", help="scenario YAML")
    sp.add_argument("--out", metavar="DIR", help="run folder (default runs/<UTC timestamp>-<name>)")
    sp.add_argument("--seed", type=int, help="override the scenario's seed")
    sp.add_argument("--duration-s", type=float, metavar="S", help="override the scenario's duration_s")
    sp.add_argument("--quiet", "-q", action="store_true", help="no progress or status output (for CI)")
    sp.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    sp.add_argument("--no-mcap", action="store_true", help="skip run.mcap (the run for Foxglove: docs/run-folder.md)")
    sp.add_argument("--junit", metavar="FILE", help="also write the expectations as JUnit XML")
    sp.add_argument("--force", action="store_true", help="replace an existing --out folder whole (never appended "
                    "to) if a run made it (never the current, home or scenario's folder), and write a trajectory "
                    "larger than the usual bound")
    sp.add_argument("--out-mode", choices=("700", "750", "755"), default="700",
                    help="permissions of the run folder (default 700: only you; its tlogs and endpoints.json "
                         "show where every vehicle is and how to reach it); 750: your group may read it")


def _sim_parser(sub) -> None:
    """`swarm-emu sim`."""
    s = sub.add_parser("sim", help="run a scenario in one process (vectorised, deterministic)",
                       description="Run every vehicle of a scenario in this process and write a run folder.",
                       epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    _run_args(s)
    s.set_defaults(func=_sim)


def _up_parser(sub) -> None:
    """`swarm-emu up`."""
    u = sub.add_parser("up", help="run a scenario with one OS process per vehicle, over Zenoh or MAVLink/UDP",
                       description="Start one OS process per vehicle, exchanging MAVLink 2 frames over Zenoh or "
                       "UDP, each vehicle a MAVLink system a ground station sees (udpout:127.0.0.1:14550 by "
                       "default), and write a run folder.  An embedded Zenoh router on a free loopback port "
                       "carries the run's clock and status (and the frames, over Zenoh); --connect uses an "
                       "external router instead.",
                       epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    _run_args(u)
    u.add_argument("--clock", choices=("realtime", "lockstep"), help="override the scenario's clock")
    u.add_argument("--transport", choices=("zenoh", "mavlink"),
                   help="what carries the frames between vehicles: the run's Zenoh router, or MAVLink 2 over UDP "
                        "(each vehicle on its own port); overrides the scenario's transport")
    u.add_argument("--gcs", metavar="ENDPOINT",
                   help="where each vehicle's ground-station telemetry goes (default udpout:127.0.0.1:14550, as "
                        "QGroundControl and MAVProxy listen); none: no ground station")
    u.add_argument("--gcs-control", choices=("signed", "open"),
                   help="who may change a vehicle from its MAVLink port (PARAM_SET, MAV_CMD_INJECT_FAILURE): "
                        "signed (default) frames signed with the run's key, so with no key nobody (read only); "
                        "open: anyone who can send to the port. Reading is always open")
    u.add_argument("--base-port", type=int, metavar="PORT",
                   help="vehicle i's MAVLink endpoint is UDP PORT + i (default: the first free block of 14600 + 300 k)")
    u.add_argument("--via", metavar="HOST:PORT",
                   help="with --transport mavlink: send every frame to this endpoint (an external MAVLink router "
                        "or a comms stack under test) instead of to each vehicle")
    u.add_argument("--signing-key", metavar="FILE",
                   help="sign every frame with the 32-byte key in FILE and refuse unsigned ones (see keygen)")
    u.add_argument("--connect", metavar="ENDPOINT", help="external Zenoh router, e.g. tcp/127.0.0.1:7447")
    u.add_argument("--listen", metavar="ENDPOINT", help="endpoint of the embedded router tools connect to (default tcp/127.0.0.1:<free port>)")
    u.add_argument("--scheduler", metavar="ADDRESS", help="the vehicles on the hosts of this Dask cluster (tcp://HOST:PORT), "
                   "a Zenoh router on each joined to ours (docs/hosts.md)")
    u.add_argument("--per-host", type=int, metavar="N", help="with --scheduler: N vehicles a host (default: evenly)")
    u.add_argument("--insecure", action="store_true",
                   help="one open embedded router, as before authentication: anyone on the endpoint may put anything "
                        "(the summary says so); default: the vehicles on an authenticated router of their own, tools "
                        "on an authenticated gate whose access control leaves them read-only")
    u.add_argument("--allow-publish", action="append", default=[], metavar="KEYEXPR",
                   help="let external sessions put on swarm/<run>/KEYEXPR (e.g. 3/mavlink: a spoofing experiment); "
                        "repeatable; adds to the scenario's access.external_publish")
    u.add_argument("--no-pin", action="store_true",
                   help="leave CPU placement to the scheduler (default: each vehicle pinned to one CPU, "
                        "the embedded router to its own)")
    u.add_argument("--view", nargs="?", const=8765, type=int, metavar="PORT",
                   help="also serve the run live to Foxglove on ws://127.0.0.1:PORT (default 8765): `swarm-emu view`")
    u.set_defaults(func=_up)


def _schema_parser(sub) -> None:
    """`swarm-emu schema`."""
    sc = sub.add_parser("schema", help="print the JSON Schema of scenario files (for editors)",
                        description="Print the JSON Schema of a scenario file, from the same declaration that "
                        "validates scenarios: point an editor's YAML support at it to complete and check "
                        "scenario files (e.g. '# yaml-language-server: $schema=scenario.schema.json').")
    sc.add_argument("--out", metavar="FILE", help="write it to FILE instead of standard output")
    sc.add_argument("--campaign", action="store_true", help="the schema of campaign files (swarm-emu sweep) instead")
    sc.add_argument("--markdown", action="store_true", help="the scenario reference as Markdown (docs/scenario-reference.md)")
    sc.set_defaults(func=_schema)


def _bench_parser(sub) -> None:
    """`swarm-emu bench`."""
    b = sub.add_parser("bench", help="benchmarks: print figures (not a pass/fail test)")
    b.add_argument("what", choices=BENCHES,
                   help="sim: simulator throughput; up: the process swarm (real time and lockstep); link: "
                        "the link model; e2e: whole commands as a user runs them; hostile: a real-time swarm under "
                        "each attack; faults: fault onset precision, a schedule's cost at 40 x 50 Hz, "
                        "kill-to-rejoin; stack: a swarm through swarm-emu channel, the delay measurement's error, "
                        "fit-link's time; scale: modelled links (lossy, acoustic, faults) at 40 x 50 Hz beside the "
                        "ideal link, interleaved, and the whole lockstep command; sweep: a 1,000-point campaign "
                        "against a shell loop, an external Dask cluster, lockstep points in parallel; radio: 7 and 20 "
                        "vehicles on serial radios through swarm-emu radio at 57,600 and 115,200 baud")
    b.add_argument("--transport", choices=("zenoh", "mavlink"),
                   help="with up: mavlink runs the `up` figures over both transports side by side, signed and "
                        "unsigned, with the codec per frame and the ground station's books (same as `bench mavlink`)")
    b.add_argument("--quick", action="store_true", help="smaller sizes, for a smoke run")
    b.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    b.set_defaults(func=_bench)


_OVERRIDES = {"seed": "--seed", "duration_s": "--duration-s", "clock": "--clock"}  # key: flag


def _apply_overrides(sc, args):
    """The scenario with its command-line overrides, each held to the bounds of its key in the file."""
    from swarm_emu.scenario import with_overrides

    for key, flag in _OVERRIDES.items():
        value = getattr(args, key, None)
        if value is not None:
            sc = with_overrides(sc, flag, **{key: value})
    if getattr(args, "transport", None):
        sc = with_overrides(sc, "--transport", transport=args.transport)
    mav = {flag: value for flag, key, value in (("--gcs", "gcs", getattr(args, "gcs", None)),
                                                ("--base-port", "base_port", getattr(args, "base_port", None)),
                                                ("--via", "via", getattr(args, "via", None)),
                                                ("--gcs-control", "gcs_control", getattr(args, "gcs_control", None)))
           if value is not None}
    for flag, value in mav.items():
        key = flag.removeprefix("--").replace("-", "_")
        sc = with_overrides(sc, flag, mavlink={**_plain(sc.mavlink), key: value})
    if getattr(args, "signing_key", None):
        sc = with_overrides(sc, "--signing-key", signing={"key_file": str(Path(args.signing_key).resolve()),
                                                           "require": sc.signing.require})
    if getattr(args, "allow_publish", None):  # recorded in scenario.yaml: the run reproduces with it
        sc = with_overrides(sc, "--allow-publish",
                            access={"external_publish": [*sc.access.external_publish, *args.allow_publish]})
    return sc


def _plain(section) -> dict:
    import msgspec

    return {k: v for k, v in msgspec.to_builtins(section).items() if v is not None}


def _control(args) -> int:
    import json

    from swarm_emu.up.control import ask

    if args.command == "status":
        rep = ask(args.run, {"op": "status"})
    else:
        fault: dict = {"type": args.type}
        if args.vehicles:
            fault["vehicles"] = args.vehicles
        elif args.type in (*LIVE_VEHICLE_FAULTS, "blackout"):
            raise InputError(f"{args.command} {args.type}: --vehicles is required")
        if args.command == "inject":
            if args.type == "partition":
                if not args.groups:
                    raise InputError("inject partition: --groups is required, e.g. --groups 1,2,3 4,5")
                try:
                    fault["groups"] = [[int(x) for x in g.split(",") if x] for g in args.groups]
                except ValueError:
                    raise InputError(f"--groups {' '.join(args.groups)}: groups are comma-separated ids, e.g. "
                                     "--groups 1,2,3 4,5") from None
            for key in ("direction", "src", "dst", "loss", "extra_delay_ms"):
                if getattr(args, key, None) is not None:
                    fault[key] = getattr(args, key)
            if args.type == "one_way" and not (args.src and args.dst):
                raise InputError("inject one_way: --src and --dst are required")
            if args.type == "loss_burst" and args.loss is None:
                raise InputError("inject loss_burst: --loss is required (0..1)")
            if args.type == "delay_spike" and args.extra_delay_ms is None:
                raise InputError("inject delay_spike: --extra-delay-ms is required")
            if args.type == "thruster":
                if args.fraction is None:
                    raise InputError("inject thruster: --fraction is required (0..1)")
                fault["fraction"] = args.fraction
            elif args.type == "wrong":
                if args.bias_m is None:
                    raise InputError("inject wrong: --bias-m N E D is required")
                fault["bias_m"] = list(args.bias_m)
        rep = ask(args.run, {"op": args.command, "fault": fault})
    if not rep.get("ok"):
        print(f"error: {args.run}: {rep.get('error')}", file=sys.stderr)
        return EXIT_USAGE
    print(rep.get("message") or json.dumps({k: v for k, v in rep.items() if k not in ("id", "op", "ok")}))
    return EXIT_OK


def _fit_link(args) -> int:
    from swarm_emu.stack.fit import main_fit

    return main_fit(args.run)


def _keygen(args) -> int:
    from swarm_emu.scenario.keyfile import write_key

    try:
        write_key(args.file)
    except FileExistsError:
        raise InputError(f"{args.file}: exists; a signing key is never overwritten (remove it first)") from None
    except OSError as e:
        raise InputError(f"{args.file}: cannot write: {e.strerror}") from None
    print(f"wrote a new signing key to {args.file} (mode 600); keep it secret, give it to every tool that signs")
    return EXIT_OK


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
        raise InputError("--markdown is the scenario reference; campaign files have their JSON Schema only "
                         "(swarm-emu schema --campaign), and docs/campaigns.md")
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


def _sim(args) -> int:
    from swarm_emu.scenario import load_scenario
    from swarm_emu.sim.runner import run_sim

    sc = _apply_overrides(load_scenario(args.file), args)
    summary = run_sim(sc, out=args.out, quiet=args.quiet, plots=not args.no_plots, junit=args.junit, force=args.force,
                      out_mode=int(args.out_mode, 8), mcap=not args.no_mcap)
    if summary.get("interrupted"):
        return EXIT_INTERRUPTED
    return EXIT_OK if summary["passed"] else EXIT_FAILED


def _up(args) -> int:
    from swarm_emu.scenario import load_scenario
    from swarm_emu.up.orchestrator import check_endpoint, run_up

    for flag in ("connect", "listen"):
        if getattr(args, flag):
            check_endpoint(getattr(args, flag), f"--{flag}")
    if args.scheduler:
        from swarm_emu.up.hosts import check_scheduler

        check_scheduler(args.scheduler)
    sc = _apply_overrides(load_scenario(args.file), args)
    if args.view is not None:  # the viewer beside the run, in a process of its own: it waits for the start
        import subprocess

        from swarm_emu.results.runfolder import default_run_dir

        args.out = args.out or str(default_run_dir(sc.name))
        viewer = subprocess.Popen([sys.executable, "-m", "swarm_emu", "view", args.out, "--port", str(args.view)],
                                  stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL if args.quiet else None)
    try:
        summary = _run_up(sc, args, run_up)
    finally:
        if args.view is not None:
            try:
                viewer.wait(timeout=10)  # (it ends with the run)
            except subprocess.TimeoutExpired:
                viewer.terminate()
                viewer.wait()
    if summary.get("interrupted"):
        return EXIT_INTERRUPTED
    return EXIT_OK if summary["passed"] else EXIT_FAILED


def _run_up(sc, args, run_up) -> dict:
    return run_up(sc, out=args.out, force=args.force, quiet=args.quiet, plots=not args.no_plots, junit=args.junit,
                  connect=args.connect, listen=args.listen, pin=not args.no_pin, insecure=args.insecure,
                  out_mode=int(args.out_mode, 8), scheduler=args.scheduler, per_host=args.per_host,
                  mcap=not args.no_mcap)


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
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    entry()

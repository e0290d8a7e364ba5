"""The command line of the process swarm (registered by swarm_emu.cli): ``swarm-emu up``; the tools
beside a running one: ``inject``, ``clear`` and ``status`` (through its router), ``attack`` and
``view``; and ``keygen``, the signing key a run and its tools share."""

from __future__ import annotations

import argparse
import sys

from swarm_emu.errors import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, InputError
from swarm_emu.scenario.cliargs import apply_overrides, run_args
from swarm_emu.scenario.faultspec import LIVE_LINK_FAULTS
from vehicle.faults import LIVE as LIVE_VEHICLE_FAULTS

__all__ = ["up_parsers", "attack_parsers", "view_parsers"]


def up_parsers(sub, epilog: str) -> None:
    """`swarm-emu up`, `inject`, `clear`, `status` and `keygen`."""
    _up_parser(sub, epilog)
    _control_parsers(sub, epilog)
    _status_parser(sub, epilog)
    _keygen_parser(sub, epilog)


def attack_parsers(sub, epilog: str) -> None:
    """`swarm-emu attack`."""
    at = sub.add_parser(
        "attack",
        help="send hostile MAVLink datagrams to a running swarm (an experiment)",
        description="An adversary on the UDP side of a running `up --transport mavlink`: spoofed, "
        "forged, huge-timestamp, replayed or fuzzed datagrams to every vehicle's port.  Without "
        "signing a spoof moves the formation; with signing every kind is refused and counted in "
        "summary.json.  Prints what it sent.",
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    at.add_argument("run", metavar="RUN", help="the run folder of a running `up` (its --out)")
    at.add_argument(
        "--kind",
        action="append",
        choices=("spoof", "forged", "huge", "replay", "fuzz", "babble"),
        help="what to send (repeat for several; default spoof)",
    )
    at.add_argument("--sysid", type=int, default=3, help="the vehicle to impersonate (default 3)")
    at.add_argument("--rate-hz", type=float, default=50.0, help="rounds per second (default 50)")
    at.add_argument("--duration-s", type=float, default=10.0, help="how long (default 10 s)")
    at.add_argument(
        "--at-m",
        type=float,
        nargs=3,
        default=(60.0, 60.0, 0.0),
        metavar=("N", "E", "D"),
        help="where the spoofed vehicle claims to be (NED, m; default 60 60 0)",
    )
    at.add_argument(
        "--offset-m",
        type=float,
        nargs=3,
        default=None,
        metavar=("N", "E", "D"),
        help="spoof the victim's own latest state moved by this (NED, m) instead of --at-m: it stays "
        "in its neighbours' range and they steer by it",
    )
    at.add_argument(
        "--to",
        type=int,
        nargs="+",
        default=None,
        metavar="ID",
        help="send only to these vehicles (default every vehicle but --sysid)",
    )
    at.add_argument("--wait-s", type=float, default=60.0, help="how long to wait for the run to start (default 60 s)")
    at.set_defaults(func=_attack)


def _attack(args) -> int:
    import json

    from swarm_emu.up.attack import attack

    if not (args.rate_hz > 0 and args.duration_s > 0):
        raise InputError("--rate-hz and --duration-s must be > 0")
    out = attack(
        args.run,
        args.kind or ["spoof"],
        sysid=args.sysid,
        rate_hz=args.rate_hz,
        duration_s=args.duration_s,
        at_m=tuple(args.at_m),
        wait_s=args.wait_s,
        offset_m=tuple(args.offset_m) if args.offset_m else None,
        to=args.to,
    )
    print(json.dumps(out))
    return EXIT_OK


def view_parsers(sub, epilog: str) -> None:
    """`swarm-emu view`."""
    vw = sub.add_parser(
        "view",
        help="a running swarm live in Foxglove (a read-only WebSocket server)",
        description="Joins a running `up` with its external credentials, listens to the "
        "vehicles' state frames, and serves them as Foxglove's WebSocket protocol on "
        "ws://HOST:PORT: each vehicle's pose as it arrives, and the transforms, the 3D scene and "
        "the formation metrics at 10 Hz (the topics of run.mcap).  Read-only: it advertises no "
        "capability, so a viewer cannot steer anything.  Ends with the run, on Ctrl-C, or after "
        "--duration-s; prints what it served as JSON.",
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    vw.add_argument("run", metavar="RUN", help="the run folder of a running `up` (its --out)")
    vw.add_argument(
        "--host", default="127.0.0.1", help="the address to serve on (default 127.0.0.1: this machine only)"
    )
    vw.add_argument("--port", type=int, default=8765, help="the port (default 8765, Foxglove's; 0: a free one)")
    vw.add_argument("--duration-s", type=float, default=None, help="stop after this long (default: with the run)")
    vw.add_argument("--wait-s", type=float, default=60.0, help="how long to wait for the run to start (default 60 s)")
    vw.set_defaults(func=_view)


def _view(args) -> int:
    import json

    from swarm_emu.up.view import view

    if args.duration_s is not None and not args.duration_s > 0:
        raise InputError(f"--duration-s {args.duration_s:g}: must be > 0")
    out = view(
        args.run,
        host=args.host,
        port=args.port,
        wait_s=args.wait_s,
        duration_s=args.duration_s,
        on_ready=lambda port: print(
            f"serving ws://{args.host}:{port} (Foxglove: Open connection > Foxglove WebSocket)", flush=True
        ),
    )
    print(json.dumps(out))
    return EXIT_OK


def _control_parsers(sub, epilog: str) -> None:
    """inject and clear: live faults on a running swarm."""
    for op, what in (("inject", "begin a vehicle fault on a running swarm"), ("clear", "end a live fault")):
        ij = sub.add_parser(
            op,
            help=what,
            description=f"{what[0].upper()}{what[1:]} (`swarm-emu up`), through its "
            "router: the orchestrator checks the request and answers; each vehicle takes the fault "
            "2 steps after it hears it and records that step in events.jsonl; the run's "
            "scenario-replay.yaml then holds it as a scheduled fault.",
            epilog=epilog,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        ij.set_defaults(func=_control)
        ij.add_argument("run", metavar="RUN", help="the run folder of a running `up` (its --out)")
        ij.add_argument(
            "type",
            choices=(*LIVE_VEHICLE_FAULTS, *LIVE_LINK_FAULTS),
            help="the fault: a vehicle's (thruster, wrong, stuck, radio_off: it sends and takes no "
            "state) or the link's, for the whole swarm from one step on (real time)",
        )
        ij.add_argument(
            "--vehicles",
            type=int,
            nargs="+",
            metavar="ID",
            help="its targets (vehicle faults; blackout; loss_burst and delay_spike: receivers)",
        )
        if op == "inject":
            ij.add_argument("--direction", choices=("rx", "tx", "both"), help="blackout: default both")
            ij.add_argument(
                "--groups",
                nargs="+",
                metavar="IDS",
                help="partition: groups as comma-separated ids, e.g. --groups 1,2,3 4,5",
            )
            ij.add_argument("--src", type=int, nargs="+", metavar="ID", help="one_way: senders no longer heard")
            ij.add_argument("--dst", type=int, nargs="+", metavar="ID", help="one_way: by these receivers")
            ij.add_argument("--loss", type=float, help="loss_burst: the probability a frame is lost")
            ij.add_argument("--extra-delay-ms", type=float, help="delay_spike: added to every frame's delay")
            ij.add_argument(
                "--fraction", type=float, help="thruster: the share of the acceleration limit left (0: none)"
            )
            ij.add_argument(
                "--bias-m",
                type=float,
                nargs=3,
                metavar=("N", "E", "D"),
                help="wrong: the bias on the position it broadcasts (m)",
            )


def _status_parser(sub, epilog: str) -> None:
    """`swarm-emu status`."""
    st = sub.add_parser(
        "status",
        help="ask a running swarm where it is",
        description="Ask a running `swarm-emu up` for its roster and each vehicle's step.",
    )
    st.add_argument("run", metavar="RUN", help="the run folder of a running `up` (its --out)")
    st.set_defaults(func=_control)


def _keygen_parser(sub, epilog: str) -> None:
    """`swarm-emu keygen`."""
    kg = sub.add_parser(
        "keygen",
        help="write a new MAVLink signing key (32 random bytes, as hex) to a new file",
        description="Write a new random MAVLink 2 signing key to FILE (created 0600; an existing "
        "file is never replaced).  Use it with --signing-key FILE or signing.key_file.",
    )
    kg.add_argument("file", metavar="FILE")
    kg.set_defaults(func=_keygen)


def _up_parser(sub, epilog: str) -> None:
    """`swarm-emu up`."""
    u = sub.add_parser(
        "up",
        help="run a scenario with one OS process per vehicle, over Zenoh or MAVLink/UDP",
        description="Start one OS process per vehicle, exchanging MAVLink 2 frames over Zenoh or "
        "UDP, each vehicle a MAVLink system a ground station sees (udpout:127.0.0.1:14550 by "
        "default), and write a run folder.  An embedded Zenoh router on a free loopback port "
        "carries the run's clock and status (and the frames, over Zenoh); --connect uses an "
        "external router instead.",
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    run_args(u)
    u.add_argument("--clock", choices=("realtime", "lockstep"), help="override the scenario's clock")
    u.add_argument(
        "--transport",
        choices=("zenoh", "mavlink"),
        help="what carries the frames between vehicles: the run's Zenoh router, or MAVLink 2 over UDP "
        "(each vehicle on its own port); overrides the scenario's transport",
    )
    u.add_argument(
        "--gcs",
        metavar="ENDPOINT",
        help="where each vehicle's ground-station telemetry goes (default udpout:127.0.0.1:14550, as "
        "QGroundControl and MAVProxy listen); none: no ground station",
    )
    u.add_argument(
        "--gcs-control",
        choices=("signed", "open"),
        help="who may change a vehicle from its MAVLink port (PARAM_SET, MAV_CMD_INJECT_FAILURE): "
        "signed (default) frames signed with the run's key, so with no key nobody (read only); "
        "open: anyone who can send to the port. Reading is always open",
    )
    u.add_argument(
        "--base-port",
        type=int,
        metavar="PORT",
        help="vehicle i's MAVLink endpoint is UDP PORT + i (default: the first free block of 14600 + 300 k)",
    )
    u.add_argument(
        "--via",
        metavar="HOST:PORT",
        help="with --transport mavlink: send every frame to this endpoint (an external MAVLink router "
        "or a comms stack under test) instead of to each vehicle",
    )
    u.add_argument(
        "--signing-key",
        metavar="FILE",
        help="sign every frame with the 32-byte key in FILE and refuse unsigned ones (see keygen)",
    )
    u.add_argument("--connect", metavar="ENDPOINT", help="external Zenoh router, e.g. tcp/127.0.0.1:7447")
    u.add_argument(
        "--listen",
        metavar="ENDPOINT",
        help="endpoint of the embedded router tools connect to (default tcp/127.0.0.1:<free port>)",
    )
    u.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="the vehicles on the hosts of this Dask cluster (tcp://HOST:PORT), "
        "a Zenoh router on each joined to ours (docs/hosts.md)",
    )
    u.add_argument("--per-host", type=int, metavar="N", help="with --scheduler: N vehicles a host (default: evenly)")
    u.add_argument(
        "--insecure",
        action="store_true",
        help="one open embedded router, as before authentication: anyone on the endpoint may put anything "
        "(the summary says so); default: the vehicles on an authenticated router of their own, tools "
        "on an authenticated gate whose access control leaves them read-only",
    )
    u.add_argument(
        "--allow-publish",
        action="append",
        default=[],
        metavar="KEYEXPR",
        help="let external sessions put on swarm/<run>/KEYEXPR (e.g. 3/mavlink: a spoofing experiment); "
        "repeatable; adds to the scenario's access.external_publish",
    )
    u.add_argument(
        "--no-pin",
        action="store_true",
        help="leave CPU placement to the scheduler (default: each vehicle pinned to one CPU, "
        "the embedded router to its own)",
    )
    u.add_argument(
        "--view",
        nargs="?",
        const=8765,
        type=int,
        metavar="PORT",
        help="also serve the run live to Foxglove on ws://127.0.0.1:PORT (default 8765): `swarm-emu view`",
    )
    u.set_defaults(func=_up)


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
                    raise InputError(
                        f"--groups {' '.join(args.groups)}: groups are comma-separated ids, e.g. --groups 1,2,3 4,5"
                    ) from None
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


def _up(args) -> int:
    from swarm_emu.scenario import load_scenario
    from swarm_emu.up.orchestrator import check_endpoint, run_up

    for flag in ("connect", "listen"):
        if getattr(args, flag):
            check_endpoint(getattr(args, flag), f"--{flag}")
    if args.scheduler:
        from swarm_emu.up.hosts import check_scheduler

        check_scheduler(args.scheduler)
    sc = apply_overrides(load_scenario(args.file), args)
    if args.view is not None:  # the viewer beside the run, in a process of its own: it waits for the start
        import subprocess

        from swarm_emu.results.runfolder import default_run_dir

        args.out = args.out or str(default_run_dir(sc.name))
        viewer = subprocess.Popen(
            [sys.executable, "-m", "swarm_emu", "view", args.out, "--port", str(args.view)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL if args.quiet else None,
        )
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
    return run_up(
        sc,
        out=args.out,
        force=args.force,
        quiet=args.quiet,
        plots=not args.no_plots,
        junit=args.junit,
        connect=args.connect,
        listen=args.listen,
        pin=not args.no_pin,
        insecure=args.insecure,
        out_mode=int(args.out_mode, 8),
        scheduler=args.scheduler,
        per_host=args.per_host,
        mcap=not args.no_mcap,
    )

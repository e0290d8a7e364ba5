"""The command line of the tools beside a running `up`: ``swarm-emu attack`` and ``swarm-emu view``
(registered by swarm_emu.cli)."""

from __future__ import annotations

import argparse

from swarm_emu.errors import EXIT_OK, InputError

__all__ = ["attack_parsers", "view_parsers"]


def attack_parsers(sub, epilog: str) -> None:
    """`swarm-emu attack`."""
    at = sub.add_parser("attack", help="send hostile MAVLink datagrams to a running swarm (an experiment)",
                        description="An adversary on the UDP side of a running `up --transport mavlink`: spoofed, "
                        "forged, huge-timestamp, replayed or fuzzed datagrams to every vehicle's port.  Without "
                        "signing a spoof moves the formation; with signing every kind is refused and counted in "
                        "summary.json.  Prints what it sent.", epilog=epilog,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    at.add_argument("run", metavar="RUN", help="the run folder of a running `up` (its --out)")
    at.add_argument("--kind", action="append", choices=("spoof", "forged", "huge", "replay", "fuzz", "babble"),
                    help="what to send (repeat for several; default spoof)")
    at.add_argument("--sysid", type=int, default=3, help="the vehicle to impersonate (default 3)")
    at.add_argument("--rate-hz", type=float, default=50.0, help="rounds per second (default 50)")
    at.add_argument("--duration-s", type=float, default=10.0, help="how long (default 10 s)")
    at.add_argument("--at-m", type=float, nargs=3, default=(60.0, 60.0, 0.0), metavar=("N", "E", "D"),
                    help="where the spoofed vehicle claims to be (NED, m; default 60 60 0)")
    at.add_argument("--offset-m", type=float, nargs=3, default=None, metavar=("N", "E", "D"),
                    help="spoof the victim's own latest state moved by this (NED, m) instead of --at-m: it stays "
                    "in its neighbours' range and they steer by it")
    at.add_argument("--to", type=int, nargs="+", default=None, metavar="ID",
                    help="send only to these vehicles (default every vehicle but --sysid)")
    at.add_argument("--wait-s", type=float, default=60.0, help="how long to wait for the run to start (default 60 s)")
    at.set_defaults(func=_attack)



def _attack(args) -> int:
    import json

    from swarm_emu.up.attack import attack

    if not (args.rate_hz > 0 and args.duration_s > 0):
        raise InputError("--rate-hz and --duration-s must be > 0")
    out = attack(args.run, args.kind or ["spoof"], sysid=args.sysid, rate_hz=args.rate_hz, duration_s=args.duration_s,
                 at_m=tuple(args.at_m), wait_s=args.wait_s,
                 offset_m=tuple(args.offset_m) if args.offset_m else None, to=args.to)
    print(json.dumps(out))
    return EXIT_OK




def view_parsers(sub, epilog: str) -> None:
    """`swarm-emu view`."""
    vw = sub.add_parser("view", help="a running swarm live in Foxglove (a read-only WebSocket server)",
                        description="Joins a running `up` with its external credentials, listens to the "
                        "vehicles' state frames, and serves them as Foxglove's WebSocket protocol on "
                        "ws://HOST:PORT: each vehicle's pose as it arrives, and the transforms, the 3D scene and "
                        "the formation metrics at 10 Hz (the topics of run.mcap).  Read-only: it advertises no "
                        "capability, so a viewer cannot steer anything.  Ends with the run, on Ctrl-C, or after "
                        "--duration-s; prints what it served as JSON.", epilog=epilog,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    vw.add_argument("run", metavar="RUN", help="the run folder of a running `up` (its --out)")
    vw.add_argument("--host", default="127.0.0.1", help="the address to serve on (default 127.0.0.1: this machine only)")
    vw.add_argument("--port", type=int, default=8765, help="the port (default 8765, Foxglove's; 0: a free one)")
    vw.add_argument("--duration-s", type=float, default=None, help="stop after this long (default: with the run)")
    vw.add_argument("--wait-s", type=float, default=60.0, help="how long to wait for the run to start (default 60 s)")
    vw.set_defaults(func=_view)


def _view(args) -> int:
    import json

    from swarm_emu.up.view import view

    if args.duration_s is not None and not args.duration_s > 0:
        raise InputError(f"--duration-s {args.duration_s:g}: must be > 0")
    out = view(args.run, host=args.host, port=args.port, wait_s=args.wait_s, duration_s=args.duration_s,
               on_ready=lambda port: print(f"serving ws://{args.host}:{port} (Foxglove: Open connection > "
                                           "Foxglove WebSocket)", flush=True))
    print(json.dumps(out))
    return EXIT_OK

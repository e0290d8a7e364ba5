"""The comms-stack commands: the stand-ins ``swarm-emu channel`` (UDP, Zenoh) and ``swarm-emu radio``
(serial), and ``swarm-emu fit-link``, a link model fitted to what a stack did in a run."""

from __future__ import annotations

import argparse

__all__ = ["stack_parsers"]


def stack_parsers(sub, epilog: str) -> None:
    _channel_parser(sub, epilog)
    _radio_parser(sub, epilog)
    _fit_link_parser(sub, epilog)


def _channel_parser(sub, epilog: str) -> None:
    """`swarm-emu channel`."""
    ch = sub.add_parser(
        "channel",
        help="swarm-emu's link model as a comms stack out of process (link.external)",
        description="The reference comms stack: listens where SCENARIO's link.external hands the "
        "frames, decides each one's fate with MODEL's link (range, delay, jitter, loss, modem, "
        "seed) from the truth feed, and delivers it to the receiver's port when due.  Start it, "
        "then `swarm-emu up SCENARIO`.  Prints its counts as JSON when stopped.",
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ch.add_argument(
        "scenario", metavar="SCENARIO", help="the run's scenario (with link.external and a fixed mavlink.base_port)"
    )
    ch.add_argument(
        "--model", required=True, metavar="MODEL", help="a scenario whose link section (and seed) the channel applies"
    )
    ch.add_argument(
        "--duration-s",
        type=float,
        metavar="S",
        help="stop after this long (default: until stopped, or 5 s without traffic once some came)",
    )
    ch.add_argument(
        "--run",
        metavar="RUN",
        help="the Zenoh form (link.external.zenoh): the run's --out folder, "
        "whose external credentials the channel connects with (it waits for them)",
    )
    ch.add_argument(
        "--log",
        metavar="FILE.npy",
        help="write every state frame it delivered (src, dst, time_usec, t_in, t_out) there: what it really did",
    )
    ch.add_argument(
        "--pack-bytes",
        type=int,
        metavar="N",
        help="frames due together for one vehicle go "
        "back to back in datagrams (Zenoh form: samples) of up to N bytes, as a modem driver hands on what it read "
        "at once (default 1400; 0: one frame a datagram, as a MAVLink router sends them)",
    )
    ch.set_defaults(func=_channel)


def _radio_parser(sub, epilog: str) -> None:
    """`swarm-emu radio`."""
    from swarm_emu.stack.radio import BUFFER_BYTES

    rd = sub.add_parser(
        "radio",
        help="a reference radio network joining the vehicles' serial ports (ptys)",
        description="The reference telemetry radios: a pseudo-terminal per vehicle, named where "
        "SCENARIO's mavlink.swarm_link says (serial:{radio}/{id}:BAUD), joined through a radio "
        "network at that baud: one talker at a time (or --channel pairs), MODEL's link (range, "
        "delay, jitter, loss, seed) per frame on the air, byte errors, RADIO_STATUS.  Start it, "
        "then `swarm-emu up SCENARIO`.  Prints its counts as JSON when stopped.",
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    rd.add_argument("scenario", metavar="SCENARIO", help="the run's scenario (with mavlink.swarm_link on serial ports)")
    rd.add_argument(
        "--model", required=True, metavar="MODEL", help="a scenario whose link section (and seed) the radio applies"
    )
    rd.add_argument(
        "--channel",
        choices=("shared", "pairs"),
        default="shared",
        help="shared: one radio on the air at a time, as a SiK network (default); pairs: each radio its own air",
    )
    rd.add_argument(
        "--byte-error-rate",
        type=float,
        default=0.0,
        metavar="P",
        help="each delivered byte corrupted with this probability (default 0)",
    )
    rd.add_argument(
        "--radio-status",
        action="store_true",
        help="report RADIO_STATUS (free buffer in txbuf) to each vehicle once a second, as SiK does",
    )
    rd.add_argument(
        "--buffer-bytes",
        type=int,
        default=BUFFER_BYTES,
        metavar="N",
        help=f"each radio's transmit buffer; a frame that does not fit is dropped (default {BUFFER_BYTES})",
    )
    rd.add_argument(
        "--duration-s",
        type=float,
        metavar="S",
        help="stop after this long (default: until stopped, or 5 s without traffic once some came)",
    )
    rd.add_argument(
        "--log",
        metavar="FILE.npy",
        help="write every state frame it delivered (src, dst, time_usec, t_in, t_out) there",
    )
    rd.add_argument("--quiet", "-q", action="store_true", help="no line on stderr when the ports are up")
    rd.set_defaults(func=_radio)


def _channel(args) -> int:
    from swarm_emu.stack.channel import main_channel

    return main_channel(args.scenario, args.model, args.duration_s, args.log, args.run, args.pack_bytes)


def _radio(args) -> int:
    from swarm_emu.stack.radio import main_radio

    return main_radio(
        args.scenario,
        args.model,
        channel=args.channel,
        byte_error_rate=args.byte_error_rate,
        radio_status=args.radio_status,
        buffer_bytes=args.buffer_bytes,
        duration_s=args.duration_s,
        log=args.log,
    )


def _fit_link_parser(sub, epilog: str) -> None:
    """`swarm-emu fit-link`."""
    fl = sub.add_parser(
        "fit-link",
        help="fit a link model to what a comms stack did in a run",
        description="Fit a link section in the scenario's own vocabulary (range, delay base + "
        "distance / sound speed if the data show one, jitter, Bernoulli or Gilbert-Elliott loss) to "
        "the frames a run with link.external measured; print it with its goodness of fit and write "
        "RUN/fitted-link.yaml, a scenario that `sim` runs with it.",
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    fl.add_argument("run", metavar="RUN", help="the run folder of an `up` with link.external")
    fl.set_defaults(func=_fit_link)


def _fit_link(args) -> int:
    from swarm_emu.stack.fit import main_fit

    return main_fit(args.run)

"""A vehicle's side of the ground-station protocols: what QGroundControl or MAVProxy sends, answered.

    telemetry       HEARTBEAT (MAV_TYPE_SUBMARINE, MAV_AUTOPILOT_GENERIC, armed, GUIDED) at 1 Hz, and the
                    streams of ``vehicle.gcs_streams`` (state at 4 Hz, health at 1 Hz, home every 10 s and
                    when a link comes up), on the ground-station link's own sequence
    parameters      PARAM_REQUEST_LIST / PARAM_REQUEST_READ -> PARAM_VALUE (``vehicle.params``; SYSID_THISMAV
                    an INT32); PARAM_SET -> set between steps, echoed as PARAM_VALUE, an event with the step
    missions        the mission protocol answered (the formation law steers, no mission is kept): a list
                    is 0 items, an upload MISSION_ACK UNSUPPORTED, a clear ACCEPTED, an item request
                    INVALID_SEQUENCE, each with the request's mission_type
    commands        REQUEST_MESSAGE / REQUEST_AUTOPILOT_CAPABILITIES / GET_HOME_POSITION /
                    REQUEST_PROTOCOL_VERSION -> ACCEPTED, then the message; SET_MESSAGE_INTERVAL /
                    GET_MESSAGE_INTERVAL for the streams; INJECT_FAILURE -> a vehicle fault begun or ended;
                    any other COMMAND_LONG or COMMAND_INT -> COMMAND_ACK UNSUPPORTED
    other           TIMESYNC and PING answered; MAVLink FTP refused at once (NAK: no file system)
    links           a ground station's HEARTBEATs make its link: ``gcs_link_up`` when one is first heard
                    (or heard again), ``gcs_link_lost`` after LINK_LOST_S without one

Answers go to the address a request came from if that address has announced itself with a
HEARTBEAT (as MAVLink routers learn their endpoints), else to the configured ground station:
a forged request cannot aim a stream of answers at a third party that never spoke.  Messages
addressed to another system, or to another component of this one (a camera, a gimbal), are ignored.
A peer that speaks MAVLink 1 only is answered in MAVLink 1 where the message exists there (unsigned).  At most BURST datagrams are parsed per call, so a
flood costs a bounded amount each step; the rest are counted (``flood``) and dropped.

Who may change the vehicle, and the budgets every source is held to: ``vehicle.gcs_access``.
"""

from __future__ import annotations

import struct
import time
from collections import Counter
from typing import TYPE_CHECKING, Callable

from pymavlink.dialects.v20 import common as mavlink2

from vehicle import faults, params
from vehicle.codec import COMPID
from vehicle.gcs_access import CHANGING_COMMANDS, Gate
from vehicle.gcs_streams import PROTOCOL_VERSION_ID, VIEW, Builders, Streams

if TYPE_CHECKING:
    from vehicle.node import Node
    from vehicle.signing import Signer, Verifier

__all__ = ["GroundStation", "LINK_LOST_S", "BURST", "VERSION", "MAX_LIVE_FAULTS"]

LINK_LOST_S = 5.0  # a ground station silent this long has lost its link
BURST = 64  # datagrams parsed per call at most
VERSION = (0, 11, 0)  # flight_sw_version of AUTOPILOT_VERSION: swarm-emu's (major, minor, patch)
M = mavlink2
_REQUESTABLE = (
    M.MAVLINK_MSG_ID_HEARTBEAT,
    M.MAVLINK_MSG_ID_SYS_STATUS,
    M.MAVLINK_MSG_ID_ATTITUDE,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
    M.MAVLINK_MSG_ID_HOME_POSITION,
    M.MAVLINK_MSG_ID_ODOMETRY,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    M.MAVLINK_MSG_ID_GPS_RAW_INT,
    M.MAVLINK_MSG_ID_VFR_HUD,
    PROTOCOL_VERSION_ID,
)
# commands answered with a message after the ACK: the command -> the message id (None: param1 names it)
_ANSWERS = {
    M.MAV_CMD_REQUEST_MESSAGE: None,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
    M.MAV_CMD_GET_HOME_POSITION: M.MAVLINK_MSG_ID_HOME_POSITION,
    M.MAV_CMD_REQUEST_PROTOCOL_VERSION: PROTOCOL_VERSION_ID,
}
_INT_PARAMS = frozenset({"SYSID_THISMAV"})

MAX_LIVE_FAULTS = 64  # faults a ground station may begin on one vehicle in a run (each is checked every step)
Addr = tuple[str, int]
# MAV_CMD_INJECT_FAILURE (failure unit, failure type) -> the vehicle fault it begins, and its value
FAILURES = {
    (mavlink2.FAILURE_UNIT_SYSTEM_MOTOR, mavlink2.FAILURE_TYPE_OFF): ("thruster", 0.0),
    (mavlink2.FAILURE_UNIT_SENSOR_GPS, mavlink2.FAILURE_TYPE_WRONG): ("wrong", (10.0, 0.0, 0.0)),
    (mavlink2.FAILURE_UNIT_SENSOR_GPS, mavlink2.FAILURE_TYPE_STUCK): ("stuck", None),
    (mavlink2.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL, mavlink2.FAILURE_TYPE_OFF): ("radio_off", None),
}
_CLEARS = {
    mavlink2.FAILURE_UNIT_SYSTEM_MOTOR: ("thruster",),
    mavlink2.FAILURE_UNIT_SENSOR_GPS: ("wrong", "stuck"),
    mavlink2.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL: ("radio_off",),
}


class GroundStation:
    """The ground-station side of vehicle ``node``; ``send(addr, frame)`` puts a frame on the wire, ``signer``
    (optional) signs every frame, ``verifier`` (optional) judges every frame that comes in."""

    def __init__(
        self,
        node: "Node",
        gcs_addr: Addr | None,
        send: Callable[[Addr, bytes], bool],
        signer: "Signer | None" = None,
        verifier: "Verifier | None" = None,
        record: Callable | None = None,
        serve: bool = True,
        control: str | None = None,
    ):
        self.node, self.gcs_addr, self._send = node, gcs_addr, send
        self.gate = Gate(control, keyed=verifier is not None)
        self.control = self.gate.control
        self._injected = 0  # faults begun live (MAX_LIVE_FAULTS at most)
        # serve False (no ground station, --gcs none): what comes is still parsed and counted, never answered
        self.serve = serve
        self.radio_off_allowed = True  # MAVLINK_SIGNAL off (the loop's owner says no in lockstep)
        self.signer, self.verifier, self._record = signer, verifier, record
        self.enc = node.gcs_encoder  # (the ground-station link's own sequence: vehicle.node)
        self.streams = Streams(1.0 / node.cfg.h_s)
        self.build = Builders(node, self.enc, VERSION)
        self._v1: set[Addr] = set()  # peers heard in MAVLink 1 only: answered in MAVLink 1
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self.links: dict[Addr, dict] = {}  # addr -> {"sysid", "last_s", "up"}
        self.events: list[dict] = []  # not yet written by the recorder
        self.counts: Counter = Counter()  # sent, received, answered, ignored

    # -- out ------------------------------------------------------------------------------------
    def _emit(self, frame: bytes, to: list[Addr], recorded: bool = False) -> None:
        """Send a frame (signed, unless ``recorded``: signed and in the tlog already) to each of ``to``."""
        if not recorded:
            if self.signer is not None and frame[0] == 0xFD:
                frame = self.signer.sign(frame)
            if self._record is not None:
                self._record(frame)
        for addr in to:
            if self._send(addr, frame):
                self.counts["sent"] += 1

    def _mavlink1(self, to: list[Addr] | None) -> bool:
        """Whether answers to ``to`` go in MAVLink 1: every one of them speaks only that (and nothing is signed)."""
        if not to:
            return False
        return self.signer is None and all(a in self._v1 for a in to)

    def _pack(self, msg, to: list[Addr] | None = None) -> bytes:
        """``msg`` packed on the ground-station link, in MAVLink 1 where ``to`` needs it."""
        return self.build.pack(msg, mavlink1=self._mavlink1(to))

    def destinations(self) -> list[Addr]:
        """Where telemetry goes: the configured ground station and every live link that announced itself."""
        if not self.serve:
            return []
        out = [self.gcs_addr] if self.gcs_addr else []
        out += [a for a, ln in self.links.items() if ln["up"] and a not in out]
        return out

    def heartbeat(self) -> bytes:
        return self.build.heartbeat()

    def send_heartbeat(self) -> None:
        to = self.destinations()
        if to:
            self._emit(self.heartbeat(), to)

    def stream(self, k: int) -> list[bytes]:
        """The streamed messages due at step k (unsigned: the loop signs, records and sends them, as
        ``send_view``); ATTITUDE, LOCAL_POSITION_NED and GLOBAL_POSITION_INT compiled when all three are due."""
        due = self.streams.due(k)
        if not due:
            return []
        view = [m for m in VIEW if m in due]
        out = self.build.view() if len(view) == 3 else [f for m in view for f in self.build.build(m)]
        for m in due:
            if m not in VIEW:
                out += self.build.build(m)
        return out

    def send_view(self, frames: list[bytes]) -> None:
        """The codec's ATTITUDE, LOCAL_POSITION_NED and GLOBAL_POSITION_INT of this step, as the loop
        signed and recorded them."""
        to = self.destinations()
        for f in frames if to else ():
            self._emit(f, to, recorded=True)

    # -- in -------------------------------------------------------------------------------------
    def handle(self, datagrams: list[tuple[bytes, Addr]], now_s: float) -> None:
        """Parse and answer what came (at most BURST of them); note the links' heartbeats."""
        if len(datagrams) > BURST:
            self.node.rejected["flood"] += len(datagrams) - BURST
            datagrams = datagrams[:BURST]
        for data, addr in datagrams:
            self.counts["received"] += 1
            for msg, signed in self._parse(data):
                try:
                    self._one(msg, addr, now_s, signed)
                except (struct.error, ValueError, TypeError, OverflowError) as e:  # a field pymavlink cannot pack
                    self.node.rejected["malformed"] += 1
                    self._event("gcs_request_failed", what=msg.get_type(), error=str(e))
        self.tick(now_s)

    def _parse(self, data: bytes) -> list:
        p = self._parser
        p.buf, p.buf_index = bytearray(), 0
        try:
            msgs = p.parse_buffer(data) or []
        except (struct.error, mavlink2.MAVError, ValueError, IndexError):
            self.node.rejected["malformed"] += 1
            msgs = []
        if len(p.buf) - p.buf_index > 0:
            self.node.rejected["truncated"] += 1
        p.buf, p.buf_index = bytearray(), 0
        out = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.node.rejected["bad_frame"] += 1
                continue
            signed = False
            if self.verifier is not None:
                buf = bytes(m.get_msgbuf())
                why = self.verifier.check(buf)
                if why is not None:
                    self.node.rejected[why] += 1
                    continue
                signed = len(buf) > 2 and buf[0] == 0xFD and bool(buf[2] & 1)  # and its signature checked
            out.append((m, signed))
        return out

    def _for_me(self, msg) -> bool:
        return getattr(msg, "target_system", 0) in (0, self.node.vid) and getattr(msg, "target_component", 0) in (
            0,
            COMPID,
        )

    def _one(self, msg, addr: Addr, now_s: float, signed: bool = False) -> None:
        t = msg.get_type()
        if not self.serve:
            self.node.rejected["unexpected_message"] += 1
            return
        if t == "HEARTBEAT":
            self._heartbeat(msg, addr, now_s)
            return
        if not self._for_me(msg):
            return
        reply = [addr] if addr in self.links else ([self.gcs_addr] if self.gcs_addr else [])
        if not reply:
            return
        mav = self.enc.mav
        changes = t == "PARAM_SET" or (t in ("COMMAND_LONG", "COMMAND_INT") and msg.command in CHANGING_COMMANDS)
        if changes:  # (the budget first: a flood of refused requests is not answered one for one either)
            if not self.gate.admit(addr, now_s, changes=True):
                self.node.rejected["flood"] += 1
                return
            if not self.gate.may_change(signed):
                self._refuse(msg, t, addr, now_s, reply)
                return
        elif not self.gate.admit(addr, now_s, changes=False, listing=t == "PARAM_REQUEST_LIST"):
            self.node.rejected["flood"] += 1
            return
        if t == "PARAM_REQUEST_LIST":
            values = params.read(self.node)
            for i, (name, v) in enumerate(values.items()):
                self._emit(self._param_value(name, v, i, len(values), reply), reply)
        elif t == "PARAM_REQUEST_READ":
            values = params.read(self.node)
            wanted: str | None = _param_id(msg.param_id)
            idx = msg.param_index
            if idx >= 0:
                wanted = params.NAMES[idx] if idx < len(params.NAMES) else None
            if wanted is not None and wanted in values:
                self._emit(
                    self._param_value(wanted, values[wanted], params.NAMES.index(wanted), len(values), reply), reply
                )
        elif t == "PARAM_SET":
            self._param_set(_param_id(msg.param_id), _as_meant(msg.param_value), msg.get_srcSystem(), reply)
        elif t.startswith("MISSION_"):
            if not self._mission(msg, t, reply, now_s, addr):
                self.counts["ignored"] += 1
                return
        elif t == "TIMESYNC":
            if msg.tc1 != 0:  # an answer to someone's request, not a request
                self.counts["ignored"] += 1
                return
            self._emit(self._pack(mav.timesync_encode(time.monotonic_ns(), msg.ts1), reply), reply)
        elif t == "PING":
            if msg.target_system != 0:  # an answer
                self.counts["ignored"] += 1
                return
            self._emit(
                self._pack(mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()), reply),
                reply,
            )
        elif t == "FILE_TRANSFER_PROTOCOL":
            self._ftp_nak(msg, reply)
        elif t in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(msg, reply)
        else:
            self.counts["ignored"] += 1
            return
        self.counts["answered"] += 1

    def _mission(self, msg, t: str, reply: list[Addr], now_s: float, addr: Addr) -> bool:
        """The mission protocol, answered: no mission is kept (the formation law steers)."""
        mav, src, comp = self.enc.mav, msg.get_srcSystem(), msg.get_srcComponent()
        mtype = getattr(msg, "mission_type", M.MAV_MISSION_TYPE_MISSION)
        if t == "MISSION_REQUEST_LIST":
            self._emit(self._pack(mav.mission_count_encode(src, comp, 0, mtype), reply), reply)
            return True
        result = {
            "MISSION_COUNT": M.MAV_MISSION_UNSUPPORTED,
            "MISSION_ITEM_INT": M.MAV_MISSION_UNSUPPORTED,
            "MISSION_ITEM": M.MAV_MISSION_UNSUPPORTED,
            "MISSION_CLEAR_ALL": M.MAV_MISSION_ACCEPTED,
            "MISSION_REQUEST_INT": M.MAV_MISSION_INVALID_SEQUENCE,
            "MISSION_REQUEST": M.MAV_MISSION_INVALID_SEQUENCE,
        }.get(t)
        if result is None:  # MISSION_ACK, MISSION_CURRENT, ...: nothing to answer
            return False
        self._emit(self._pack(mav.mission_ack_encode(src, comp, result, mtype), reply), reply)
        if t == "MISSION_COUNT" and self.gate.tell(addr, now_s):
            self._emit(
                self._pack(mav.statustext_encode(M.MAV_SEVERITY_INFO, b"No missions: the formation law steers"), reply),
                reply,
            )
        return True

    def _ftp_nak(self, msg, reply: list[Addr]) -> None:
        """MAVLink FTP refused at once (a NAK, FileNotFound... here: no file system), so that a ground station
        falls back to the parameter protocol without waiting for its time-out."""
        p = bytes(msg.payload)
        if len(p) < 4 or p[3] >= 128:  # (an ACK or NAK of someone else's: not a request)
            return
        seq = int.from_bytes(p[0:2], "little")
        nak = bytearray(251)
        nak[0:2] = ((seq + 1) & 0xFFFF).to_bytes(2, "little")
        nak[2] = p[2] if len(p) > 2 else 0  # session
        nak[3] = 129  # opcode NAK
        nak[4] = 1  # size: one byte of data, the error
        nak[5] = p[3] if len(p) > 3 else 0  # req_opcode
        nak[12] = 10 if p[3] in (3, 4, 6, 11) else 1  # FileNotFound for list/open/create, else Fail: no files here
        self._emit(
            self._pack(
                self.enc.mav.file_transfer_protocol_encode(0, msg.get_srcSystem(), msg.get_srcComponent(), list(nak)),
                reply,
            ),
            reply,
        )

    def _refuse(self, msg, t: str, addr: Addr, now_s: float, reply: list[Addr]) -> None:
        """A state-changing request that this port's control does not allow: answered as refused (the old
        value, or DENIED), told why at most once a second per source, counted, the first an event."""
        self.counts["control_refused"] += 1
        mav = self.enc.mav
        if t == "PARAM_SET":
            name = _param_id(msg.param_id)
            values = params.read(self.node)
            if name in values:
                self._emit(self._param_value(name, values[name], params.NAMES.index(name), len(values), reply), reply)
            what = f"PARAM_SET {name}"
        else:
            self._emit(
                self._pack(
                    mav.command_ack_encode(
                        msg.command, mavlink2.MAV_RESULT_DENIED, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
                    )
                ),
                reply,
            )
            what = f"COMMAND {msg.command}"
        if self.gate.tell(addr, now_s):
            self._emit(
                self._pack(mav.statustext_encode(mavlink2.MAV_SEVERITY_WARNING, self.gate.refusal.encode())), reply
            )
        if self.gate.first(addr, what):
            self._event(
                "gcs_control_refused",
                what=what,
                control=self.control,
                by_sysid=msg.get_srcSystem(),
                addr=f"{addr[0]}:{addr[1]}",
            )

    def _heartbeat(self, msg, addr: Addr, now_s: float) -> None:
        if (
            msg.type == mavlink2.MAV_TYPE_SUBMARINE
            and 0 <= msg.get_srcSystem() < 256
            and self.node.slot_of[msg.get_srcSystem()] >= 0
        ):
            return  # another vehicle of the swarm (through a router), not a ground station
        ln = self.links.get(addr)
        if ln is None:
            if len(self.links) >= 64:  # a flood of made-up ground stations: the oldest silent one goes
                stale = min(self.links, key=lambda a: self.links[a]["last_s"])
                del self.links[stale]
            ln = self.links[addr] = {"sysid": msg.get_srcSystem(), "last_s": now_s, "up": False}
        ln["last_s"] = now_s
        if msg.get_msgbuf()[0] == 0xFE:  # it speaks MAVLink 1: answered in it (the specification's handshake)
            self._v1.add(addr)
        else:
            self._v1.discard(addr)
        if not ln["up"]:
            ln["up"] = True
            self._event("gcs_link_up", sysid=ln["sysid"], addr=f"{addr[0]}:{addr[1]}")
            for f in self.build.build(M.MAVLINK_MSG_ID_HOME_POSITION, self._mavlink1([addr])):  # (never polled for)
                self._emit(f, [addr])

    def tick(self, now_s: float) -> None:
        """Links whose ground station has been silent for LINK_LOST_S are lost."""
        for addr, ln in self.links.items():
            if ln["up"] and now_s - ln["last_s"] > LINK_LOST_S:
                ln["up"] = False
                self._event(
                    "gcs_link_lost",
                    sysid=ln["sysid"],
                    addr=f"{addr[0]}:{addr[1]}",
                    silent_s=round(now_s - ln["last_s"], 3),
                )

    def _param_value(self, name: str, value: float, index: int, count: int, to: list[Addr] | None = None) -> bytes:
        ptype = M.MAV_PARAM_TYPE_REAL32
        if name in _INT_PARAMS:  # bytewise (AUTOPILOT_VERSION says so): the int's four bytes in the float field
            ptype, value = M.MAV_PARAM_TYPE_INT32, struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return self._pack(self.enc.mav.param_value_encode(name.encode(), value, ptype, count, index), to)

    def _param_set(self, name: str, value: float, by: int, reply: list[Addr]) -> None:
        why = params.apply(self.node, name, value)
        if why is None:
            for e in reversed(self.events):  # one set per parameter and step: the last one, which the step runs with
                if e["event"] == "param_set" and e["name"] == name and e["k"] == self.node.k:
                    e.update(value=value, by_sysid=by)
                    break
            else:
                self._event("param_set", name=name, value=value, by_sysid=by)
        else:
            self._event("param_refused", name=name, value=value, by_sysid=by, why=why)
        values = params.read(self.node)
        if name in values:  # echoed: the value now in force
            self._emit(self._param_value(name, values[name], params.NAMES.index(name), len(values), reply), reply)
        if why is not None:  # and why it is not the one asked for
            text = why if len(why) <= 50 else why[:49] + "~"  # (STATUSTEXT holds 50 characters)
            self._emit(self._pack(self.enc.mav.statustext_encode(M.MAV_SEVERITY_WARNING, text.encode())), reply)

    def _command(self, msg, reply: list[Addr]) -> None:
        mav = self.enc.mav
        cmd = msg.command
        result = mavlink2.MAV_RESULT_UNSUPPORTED
        then = None  # the message asked for: packed after the ACK, so the sequence runs as the frames go out
        if cmd in _ANSWERS:
            want = _ANSWERS[cmd] if _ANSWERS[cmd] is not None else _msgid(msg.param1)
            if want in _REQUESTABLE:
                then, result = want, M.MAV_RESULT_ACCEPTED
            else:
                result = M.MAV_RESULT_DENIED
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            ok = self.streams.set_interval(_msgid(msg.param1), float(msg.param2))
            result = M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_DENIED
        elif cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            want = _msgid(msg.param1)
            then, result = ("interval", want), M.MAV_RESULT_ACCEPTED
        elif cmd == mavlink2.MAV_CMD_INJECT_FAILURE:
            result = self._inject_failure(int(msg.param1), int(msg.param2), msg.get_srcSystem())
        self._emit(
            self._pack(mav.command_ack_encode(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()), reply),
            reply,
        )
        if isinstance(then, tuple):
            self._emit(
                self._pack(mav.message_interval_encode(then[1], self.streams.interval_us(then[1])), reply), reply
            )
        elif then is not None:
            for f in self.build.build(then, self._mavlink1(reply)):
                self._emit(f, reply)
        self.counts["commands"] += 1
        if cmd in CHANGING_COMMANDS:  # (an event each: the rest, requests for messages, only counted)
            self._event("gcs_command", command=int(cmd), result=int(result), by_sysid=msg.get_srcSystem())
        elif cmd == M.MAV_CMD_GET_HOME_POSITION:
            self.counts["home_requests"] += 1

    def _inject_failure(self, unit: int, ftype: int, by: int) -> int:
        """MAV_CMD_INJECT_FAILURE as PX4's ``failure`` command sends it, for the failures a vehicle can
        have by itself: MOTOR off (``thruster`` with nothing left), GPS wrong (``wrong``: 10 m off) or
        stuck (``stuck``), MAVLINK_SIGNAL off (``radio_off``: it sends and takes no state; real time
        only, else DENIED; the ground-station link stays, so OK can end it); failure type OK ends it.  Recorded as an event with its step (and written to
        the run's scenario-replay.yaml as a scheduled fault).  Others: UNSUPPORTED."""
        kind = FAILURES.get((unit, ftype))
        if ftype == mavlink2.FAILURE_TYPE_OK and unit in _CLEARS:
            for k in _CLEARS[unit]:
                for k0, k1, kd, value in faults.clear(self.node, k):
                    self._event("fault_cleared", fault=kd, value=value, k0=k0, k1=k1, by_sysid=by)
            return mavlink2.MAV_RESULT_ACCEPTED
        if kind is None:
            return mavlink2.MAV_RESULT_UNSUPPORTED
        name, value = kind
        if name == "radio_off" and not self.radio_off_allowed:  # (a silent vehicle would hold a lockstep swarm)
            return mavlink2.MAV_RESULT_DENIED
        if self._injected >= MAX_LIVE_FAULTS:
            if self._injected == MAX_LIVE_FAULTS:
                self._event("gcs_fault_cap", fault=name, cap=MAX_LIVE_FAULTS, by_sysid=by)
                self._injected += 1
            self.counts["fault_cap"] += 1
            return mavlink2.MAV_RESULT_DENIED
        began = faults.inject(self.node, name, value)
        if began is None:  # on already: nothing changes
            return mavlink2.MAV_RESULT_ACCEPTED
        self._injected += 1
        self._event("fault_injected", fault=name, value=value, unit=unit, failure_type=ftype, by_sysid=by, at_k=began)
        return mavlink2.MAV_RESULT_ACCEPTED

    def _event(self, kind: str, **fields) -> None:
        self.events.append({"event": kind, "vehicle": self.node.vid, "k": self.node.k, "t": self.node.t, **fields})


def _as_meant(x: float) -> float:
    """A float32 from the wire as the decimal a user typed (0.05, not 0.05000000074505806): the shortest one
    that is the same float32."""
    import numpy as np

    return float(str(np.float32(x))) if np.isfinite(x) else float(x)


def _msgid(x: float) -> int:
    """A command's float parameter as a message id (-1 if it is none)."""
    try:
        v = int(x)
    except (ValueError, OverflowError):
        return -1
    return v if 0 <= v < 1 << 24 else -1


def _param_id(raw) -> str:
    """A PARAM_* message's param_id as text (pymavlink gives str or bytes, NUL padded)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\0", 1)[0]

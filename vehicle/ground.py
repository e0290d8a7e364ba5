"""A vehicle's side of the ground-station protocols: what QGroundControl or MAVProxy sends, answered.

    telemetry       HEARTBEAT (MAV_TYPE_SUBMARINE, MAV_AUTOPILOT_GENERIC, armed, mode AUTO) and SYS_STATUS
                    at 1 Hz; ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT at 4 Hz (those of the codec)
    parameters      PARAM_REQUEST_LIST / PARAM_REQUEST_READ -> PARAM_VALUE (``vehicle.params``);
                    PARAM_SET -> set between steps, echoed as PARAM_VALUE, an event with the step
    missions        MISSION_REQUEST_LIST -> MISSION_COUNT 0 (the formation law steers, not a mission)
    commands        MAV_CMD_REQUEST_MESSAGE / REQUEST_AUTOPILOT_CAPABILITIES -> the message and ACCEPTED;
                    MAV_CMD_INJECT_FAILURE -> a vehicle fault begun or ended;
                    any other COMMAND_LONG or COMMAND_INT -> COMMAND_ACK UNSUPPORTED
    links           a ground station's HEARTBEATs make its link: ``gcs_link_up`` when one is first heard
                    (or heard again), ``gcs_link_lost`` after LINK_LOST_S without one

Answers go to the address a request came from if that address has announced itself with a
HEARTBEAT (as MAVLink routers learn their endpoints), else to the configured ground station:
a forged request cannot aim a stream of answers at a third party that never spoke.  Messages
addressed to another system are ignored.  At most BURST datagrams are parsed per call, so a
flood costs a bounded amount each step; the rest are counted (``flood``) and dropped.

Who may change the vehicle (``control``; reading is always open: telemetry, parameters, missions,
REQUEST_MESSAGE):

    read_only   nobody: no signing key, and the user did not open control (the default without a key)
    signed      frames signed with the run's key (the default with a key)
    open        anyone who can send to the port (``mavlink.gcs_control: open``, chosen on purpose)

A request that would change state (PARAM_SET, a command in CHANGING_COMMANDS) and is not allowed is
answered as refused: COMMAND_ACK DENIED, or PARAM_VALUE with the value still in force, and at most
one STATUSTEXT a second per source saying why and how to allow it.  Every state-changing request,
allowed or not, is held to a budget (CHANGES_PER_S per source and CHANGES_PER_S_ALL in all) and
parameter lists to LISTS_PER_S per source: past it a request is counted (``flood``) and dropped
unanswered, so a flood costs neither the vehicle's steps nor the run folder's size.
"""

from __future__ import annotations

import struct
from collections import Counter
from typing import TYPE_CHECKING, Callable

from pymavlink.dialects.v20 import common as mavlink2

from vehicle import faults, params

if TYPE_CHECKING:
    from vehicle.node import Node
    from vehicle.signing import Signer, Verifier

__all__ = ["GroundStation", "LINK_LOST_S", "BURST", "VERSION", "CONTROL_MODES", "CHANGING_COMMANDS", "Budget"]

LINK_LOST_S = 5.0  # a ground station silent this long has lost its link
BURST = 64  # datagrams parsed per call at most
VERSION = (0, 11, 0)  # flight_sw_version of AUTOPILOT_VERSION: swarm-emu's (major, minor, patch)
_REQUESTABLE = (mavlink2.MAVLINK_MSG_ID_HEARTBEAT, mavlink2.MAVLINK_MSG_ID_SYS_STATUS, mavlink2.MAVLINK_MSG_ID_ATTITUDE,
                mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, mavlink2.MAVLINK_MSG_ID_HOME_POSITION,
                mavlink2.MAVLINK_MSG_ID_ODOMETRY)

CONTROL_MODES = ("read_only", "signed", "open")
CHANGING_COMMANDS = frozenset({mavlink2.MAV_CMD_INJECT_FAILURE})  # the commands acted on that change the vehicle
CHANGES_PER_S = 10.0  # state-changing requests one source may make a second (and as a burst)
CHANGES_PER_S_ALL = 40.0  # ... all sources together (a flood from many ports)
LISTS_PER_S = 1.0  # whole parameter lists one source may ask for a second (each is 13 frames out)
MAX_LIVE_FAULTS = 64  # faults a ground station may begin on one vehicle in a run (each is checked every step)
STATUSTEXT_EVERY_S = 1.0  # at most one refusal's STATUSTEXT per source this often
_REFUSED = {"read_only": "Refused: read only. Sign, or --gcs-control open",
            "signed": "Refused: unsigned. Sign with the run's key"}
Addr = tuple[str, int]


class Budget:
    """Token buckets: ``take(key, now_s)`` is True while ``key`` has a token left (``rate`` a second, as
    many at once); at most ``keys`` keys are held (the longest idle goes: a flood of made-up sources
    cannot grow it)."""

    def __init__(self, rate: float, keys: int = 256):
        self.rate, self.keys = rate, keys
        self._b: dict = {}

    def take(self, key, now_s: float) -> bool:
        tokens, last = self._b.get(key, (self.rate, now_s))
        tokens = min(self.rate, tokens + (now_s - last) * self.rate)
        ok = tokens >= 1.0
        if key not in self._b and len(self._b) >= self.keys:
            del self._b[min(self._b, key=lambda k: self._b[k][1])]
        self._b[key] = (tokens - 1.0 if ok else tokens, now_s)
        return ok
# MAV_CMD_INJECT_FAILURE (failure unit, failure type) -> the vehicle fault it begins, and its value
FAILURES = {(mavlink2.FAILURE_UNIT_SYSTEM_MOTOR, mavlink2.FAILURE_TYPE_OFF): ("thruster", 0.0),
            (mavlink2.FAILURE_UNIT_SENSOR_GPS, mavlink2.FAILURE_TYPE_WRONG): ("wrong", (10.0, 0.0, 0.0)),
            (mavlink2.FAILURE_UNIT_SENSOR_GPS, mavlink2.FAILURE_TYPE_STUCK): ("stuck", None),
            (mavlink2.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL, mavlink2.FAILURE_TYPE_OFF): ("radio_off", None)}
_CLEARS = {mavlink2.FAILURE_UNIT_SYSTEM_MOTOR: ("thruster",), mavlink2.FAILURE_UNIT_SENSOR_GPS: ("wrong", "stuck"),
           mavlink2.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL: ("radio_off",)}


class GroundStation:
    """The ground-station side of vehicle ``node``; ``send(addr, frame)`` puts a frame on the wire, ``signer``
    (optional) signs every frame, ``verifier`` (optional) judges every frame that comes in."""

    def __init__(self, node: "Node", gcs_addr: Addr | None, send: Callable[[Addr, bytes], bool],
                 signer: "Signer | None" = None, verifier: "Verifier | None" = None, record: Callable | None = None,
                 serve: bool = True, control: str | None = None):
        self.node, self.gcs_addr, self._send = node, gcs_addr, send
        if control is None:
            control = "signed" if verifier is not None else "read_only"
        if control not in CONTROL_MODES or (control == "signed" and verifier is None):
            raise ValueError(f"control {control!r}: one of {', '.join(CONTROL_MODES)} ('signed' needs a key)")
        self.control = control
        self._changes, self._changes_all = Budget(CHANGES_PER_S), Budget(CHANGES_PER_S_ALL, keys=1)
        self._lists, self._told = Budget(LISTS_PER_S), Budget(1.0 / STATUSTEXT_EVERY_S)
        self._injected = 0  # faults begun live (MAX_LIVE_FAULTS at most)
        self._refused_seen: set = set()  # (addr, what): the first refusal of each is an event, the rest counted
        # serve False (no ground station, --gcs none): what comes is still parsed and counted, never answered
        self.serve = serve
        self.radio_off_allowed = True  # MAVLINK_SIGNAL off (the loop's owner says no in lockstep)
        self.signer, self.verifier, self._record = signer, verifier, record
        self.enc = node.encoder
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self.links: dict[Addr, dict] = {}  # addr -> {"sysid", "last_s", "up"}
        self.events: list[dict] = []  # not yet written by the recorder
        self.counts: Counter = Counter()  # sent, received, answered, ignored

    # -- out ------------------------------------------------------------------------------------
    def _emit(self, frame: bytes, to: list[Addr], recorded: bool = False) -> None:
        """Send a frame (signed, unless ``recorded``: signed and in the tlog already) to each of ``to``."""
        if not recorded:
            if self.signer is not None:
                frame = self.signer.sign(frame)
            if self._record is not None:
                self._record(frame)
        for addr in to:
            if self._send(addr, frame):
                self.counts["sent"] += 1

    def _pack(self, msg) -> bytes:
        return self.enc._pack(msg)

    def destinations(self) -> list[Addr]:
        """Where telemetry goes: the configured ground station and every live link that announced itself."""
        if not self.serve:
            return []
        out = [self.gcs_addr] if self.gcs_addr else []
        out += [a for a, ln in self.links.items() if ln["up"] and a not in out]
        return out

    def heartbeat(self) -> bytes:
        return self.node.heartbeat()

    def sys_status(self) -> bytes:
        present = mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        return self._pack(self.enc.mav.sys_status_encode(present, present, present, 0, 12000, -1, -1, 0, 0, 0, 0, 0, 0))

    def send_heartbeat(self) -> None:
        to = self.destinations()
        if to:
            self._emit(self.heartbeat(), to)
            self._emit(self.sys_status(), to)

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
        return getattr(msg, "target_system", 0) in (0, self.node.vid)

    def _may_change(self, signed: bool) -> bool:
        return self.control == "open" or (self.control == "signed" and signed)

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
            if not (self._changes.take(addr, now_s) and self._changes_all.take(None, now_s)):
                self.node.rejected["flood"] += 1
                return
            if not self._may_change(signed):
                self._refuse(msg, t, addr, now_s, reply)
                return
        if t == "PARAM_REQUEST_LIST":
            if not self._lists.take(addr, now_s):
                self.node.rejected["flood"] += 1
                return
            values = params.read(self.node)
            for i, (name, v) in enumerate(values.items()):
                self._emit(self._param_value(name, v, i, len(values)), reply)
        elif t == "PARAM_REQUEST_READ":
            values = params.read(self.node)
            name = _param_id(msg.param_id)
            idx = msg.param_index
            if idx >= 0:
                name = params.NAMES[idx] if idx < len(params.NAMES) else None
            if name in values:
                self._emit(self._param_value(name, values[name], params.NAMES.index(name), len(values)), reply)
        elif t == "PARAM_SET":
            self._param_set(_param_id(msg.param_id), float(msg.param_value), msg.get_srcSystem(), reply)
        elif t == "MISSION_REQUEST_LIST":
            self._emit(self._pack(mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                            msg.mission_type)), reply)
        elif t in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(msg, reply)
        else:
            self.counts["ignored"] += 1
            return
        self.counts["answered"] += 1

    def _refuse(self, msg, t: str, addr: Addr, now_s: float, reply: list[Addr]) -> None:
        """A state-changing request that this port's control does not allow: answered as refused (the old
        value, or DENIED), told why at most once a second per source, counted, the first an event."""
        self.counts["control_refused"] += 1
        mav = self.enc.mav
        if t == "PARAM_SET":
            name = _param_id(msg.param_id)
            values = params.read(self.node)
            if name in values:
                self._emit(self._param_value(name, values[name], params.NAMES.index(name), len(values)), reply)
            what = f"PARAM_SET {name}"
        else:
            self._emit(self._pack(mav.command_ack_encode(msg.command, mavlink2.MAV_RESULT_DENIED, 0, 0,
                                                         msg.get_srcSystem(), msg.get_srcComponent())), reply)
            what = f"COMMAND {msg.command}"
        if self._told.take(addr, now_s):
            self._emit(self._pack(mav.statustext_encode(mavlink2.MAV_SEVERITY_WARNING, _REFUSED[self.control].encode())),
                       reply)
        seen = (addr, what)
        if seen not in self._refused_seen and len(self._refused_seen) < 256:
            self._refused_seen.add(seen)
            self._event("gcs_control_refused", what=what, control=self.control, by_sysid=msg.get_srcSystem(),
                        addr=f"{addr[0]}:{addr[1]}")

    def _heartbeat(self, msg, addr: Addr, now_s: float) -> None:
        if msg.type == mavlink2.MAV_TYPE_SUBMARINE and 0 <= msg.get_srcSystem() < 256 and self.node.slot_of[msg.get_srcSystem()] >= 0:
            return  # another vehicle of the swarm (through a router), not a ground station
        ln = self.links.get(addr)
        if ln is None:
            if len(self.links) >= 64:  # a flood of made-up ground stations: the oldest silent one goes
                stale = min(self.links, key=lambda a: self.links[a]["last_s"])
                del self.links[stale]
            ln = self.links[addr] = {"sysid": msg.get_srcSystem(), "last_s": now_s, "up": False}
        ln["last_s"] = now_s
        if not ln["up"]:
            ln["up"] = True
            self._event("gcs_link_up", sysid=ln["sysid"], addr=f"{addr[0]}:{addr[1]}")

    def tick(self, now_s: float) -> None:
        """Links whose ground station has been silent for LINK_LOST_S are lost."""
        for addr, ln in self.links.items():
            if ln["up"] and now_s - ln["last_s"] > LINK_LOST_S:
                ln["up"] = False
                self._event("gcs_link_lost", sysid=ln["sysid"], addr=f"{addr[0]}:{addr[1]}",
                            silent_s=round(now_s - ln["last_s"], 3))

    def _param_value(self, name: str, value: float, index: int, count: int) -> bytes:
        return self._pack(self.enc.mav.param_value_encode(name.encode(), value, mavlink2.MAV_PARAM_TYPE_REAL32,
                                                          count, index))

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
            self._emit(self._param_value(name, values[name], params.NAMES.index(name), len(values)), reply)

    def _command(self, msg, reply: list[Addr]) -> None:
        mav = self.enc.mav
        cmd = msg.command
        result = mavlink2.MAV_RESULT_UNSUPPORTED
        out = None
        if cmd == mavlink2.MAV_CMD_REQUEST_MESSAGE:
            want = int(msg.param1)
            if want in _REQUESTABLE:
                out, result = self._message(want), mavlink2.MAV_RESULT_ACCEPTED
            else:
                result = mavlink2.MAV_RESULT_DENIED
        elif cmd == mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            out, result = self._message(mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION), mavlink2.MAV_RESULT_ACCEPTED
        elif cmd == mavlink2.MAV_CMD_INJECT_FAILURE:
            result = self._inject_failure(int(msg.param1), int(msg.param2), msg.get_srcSystem())
        self._emit(self._pack(mav.command_ack_encode(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())),
                   reply)
        for f in out or ():
            self._emit(f, reply)
        self._event("gcs_command", command=int(cmd), result=int(result), by_sysid=msg.get_srcSystem())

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
        k0 = faults.inject(self.node, name, value)
        if k0 is None:  # on already: nothing changes
            return mavlink2.MAV_RESULT_ACCEPTED
        self._injected += 1
        self._event("fault_injected", fault=name, value=value, unit=unit, failure_type=ftype, by_sysid=by, at_k=k0)
        return mavlink2.MAV_RESULT_ACCEPTED

    def _message(self, msgid: int) -> list[bytes]:
        n, mav = self.node, self.enc.mav
        if msgid == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
            return [self.heartbeat()]
        if msgid == mavlink2.MAVLINK_MSG_ID_SYS_STATUS:
            return [self.sys_status()]
        if msgid == mavlink2.MAVLINK_MSG_ID_ODOMETRY:
            return [self.enc.odometry(n.usec() * 1e-6, n.eta, n.eta_dot)]
        if msgid == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                    | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
            major, minor, patch = VERSION
            version = (major << 24) | (minor << 16) | (patch << 8) | 0xFF  # FIRMWARE_VERSION_TYPE_OFFICIAL
            return [self._pack(mav.autopilot_version_encode(caps, version, 0, 0, 0, b"\0" * 8, b"\0" * 8, b"\0" * 8,
                                                            0, 0, n.vid))]
        if msgid == mavlink2.MAVLINK_MSG_ID_HOME_POSITION:
            o = self.enc.origin
            return [self._pack(mav.home_position_encode(int(o.lat_deg * 1e7), int(o.lon_deg * 1e7), int(o.alt_m * 1000),
                                                        0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0))]
        att, lpn, gpi = self.enc.ground_station(n.t, n.eta, n.eta_dot)
        return [{mavlink2.MAVLINK_MSG_ID_ATTITUDE: att, mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: lpn}.get(msgid, gpi)]

    def _event(self, kind: str, **fields) -> None:
        self.events.append({"event": kind, "vehicle": self.node.vid, "k": self.node.k, "t": self.node.t, **fields})


def _param_id(raw) -> str:
    """A PARAM_* message's param_id as text (pymavlink gives str or bytes, NUL padded)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\0", 1)[0]

"""A real vehicle as a member of the formation (``vehicles.external``), from its stand-in process.

The stand-in is a vehicle process like the others, with the same node, link model and books, but the
state it sends and records is the real vehicle's, not its law's:

    in      the real vehicle's MAVLink on its endpoint (link/lines.py: udpin, tcp, tcpclient, serial),
            framed as any stream (link/stream.py: noise and broken frames counted, never a crash); its
            state from ODOMETRY (body velocities, as ArduPilot sends it) or LOCAL_POSITION_NED with
            ATTITUDE, taken from its sysid only
    state   after every step the node's state is set to the newest the real vehicle gave, so what the
            swarm hears from this id (its ODOMETRY, through each receiver's link model) and what
            trajectory.csv records is the real vehicle's; the law the node ran is thrown away
    out     every neighbour's state the link model delivered to this member (its range from the real
            vehicle's own position, its delay, its loss) is sent on to the real vehicle as ODOMETRY
            from that neighbour's sysid, once per new state
    silence no state for ``silent_after_s``: a blackout.  The member sends nothing to the swarm until
            the real vehicle is heard again (its neighbours' books show the gap); events
            ``external_silent`` and ``external_back`` say when

Whatever law runs on the real vehicle is its own.
"""

from __future__ import annotations

import math
import time

import numpy as np

from link.lines import Line
from link.stream import FrameStream

__all__ = ["ExternalMember"]

ODOMETRY_ID, LOCAL_POSITION_NED_ID, ATTITUDE_ID = 331, 32, 30


class ExternalMember:
    """The real vehicle behind vehicle ``node.vid``'s process (see the module docstring)."""

    def __init__(self, spec, line: Line, node, mono=time.monotonic):
        from pymavlink.dialects.v20 import common as mavlink2

        from vehicle.codec import Encoder

        self.spec, self.line, self.mono = spec, line, mono
        self.sysid = spec.mav_sysid
        self.frames = FrameStream()
        self.mav = mavlink2.MAVLink(None)
        self.mav.robust_parsing = True
        self._encoders = {int(v): Encoder(int(v), origin=node.cfg.origin) for v in node.ids if int(v) != node.vid}
        self._slots = [(int(s), int(v)) for s, v in enumerate(node.ids) if int(v) != node.vid]
        self._forwarded = np.full(len(node.ids), -1, dtype=np.int64)
        self._attitude = None  # the latest ATTITUDE (for local_position_ned)
        self.state: tuple[np.ndarray, np.ndarray] | None = None
        self.heard_at: float | None = None
        self.silent = True  # (until its first state)
        self.events: list[dict] = []
        self.counts = {
            "frames": 0,
            "states": 0,
            "other_messages": 0,
            "foreign_sysid": 0,
            "undecodable": 0,
            "forwarded": 0,
            "forward_failed": 0,
            "blackouts": 0,
            "blackout_s": 0.0,
            "unsupported_frame": 0,
            "noise_bytes": 0,
            "bad_frame": 0,
        }
        self._silent_since: float | None = None

    # -- in -----------------------------------------------------------------------------------
    def take(self) -> None:
        """Read what the real vehicle sent; keep its newest state."""
        self.line.poll()
        while True:
            data = self.line.read()
            if not data:
                break
            for f in self.frames.feed(data):
                self.counts["frames"] += 1
                self._one(f)
        self.counts["noise_bytes"], self.counts["bad_frame"] = self.frames.noise_bytes, self.frames.bad_frames

    def _one(self, frame: bytes) -> None:
        try:
            msg = self.mav.decode(bytearray(frame))
        except Exception:  # noqa: BLE001 - pymavlink raises its own and struct's; a bad frame is counted
            self.counts["undecodable"] += 1
            return
        if msg.get_srcSystem() != self.sysid:
            self.counts["foreign_sysid"] += 1
            return
        mid = msg.get_msgId()
        state = None
        if mid == ODOMETRY_ID and self.spec.state == "odometry":
            state = _from_odometry(msg)
        elif mid == ATTITUDE_ID and self.spec.state == "local_position_ned":
            self._attitude = msg
            self.counts["other_messages"] += 1
        elif mid == LOCAL_POSITION_NED_ID and self.spec.state == "local_position_ned" and self._attitude is not None:
            state = _from_local_position(msg, self._attitude)
        else:
            self.counts["other_messages"] += 1
        if state is None:
            if mid == ODOMETRY_ID and self.spec.state == "odometry":
                self.counts["unsupported_frame"] += 1  # (an ODOMETRY in frames it does not give NED state in)
            return
        eta, eta_dot = state
        if not (np.isfinite(eta).all() and np.isfinite(eta_dot).all()) or abs(eta[4]) >= math.pi / 2 - 1e-3:
            self.counts["undecodable"] += 1  # (NaN, or pitch at +-90 deg: no Euler rates there)
            return
        self.state = (eta, eta_dot)
        self.heard_at = self.mono()
        self.counts["states"] += 1

    # -- the node's state, each step ----------------------------------------------------------------
    def sync(self, node, forward: bool = True) -> None:
        """After a step (and before the first): the node's state is the real vehicle's newest; a silence
        begins or ends; what the link model delivered to this member goes to the real vehicle."""
        self.take()
        now = self.mono()
        fresh = self.heard_at is not None and now - self.heard_at <= self.spec.silence_s
        if fresh and self.state is not None:  # (a state is heard with heard_at set)
            node.eta[:], node.eta_dot[:] = self.state
            if self.silent:
                self.silent = False
                if self._silent_since is not None:
                    gap = now - self._silent_since
                    self.counts["blackout_s"] += gap
                    self.events.append({"event": "external_back", "vehicle": node.vid, "t": node.t, "silent_s": gap})
                self._silent_since = None
        elif not self.silent:
            self.silent = True
            self._silent_since = now
            self.counts["blackouts"] += 1
            self.events.append(
                {"event": "external_silent", "vehicle": node.vid, "t": node.t, "after_s": self.spec.silence_s}
            )
        if forward:
            self._forward(node)

    def _forward(self, node) -> None:
        from vehicle.wire import from_wire

        cur = node.cur_usec
        new = [(s, v) for s, v in self._slots if cur[s] > self._forwarded[s]]
        if not new:
            return
        slots = np.array([s for s, _ in new])
        f = node.cur_fields[slots]
        eta, eta_dot = from_wire(f[:, 0:3], f[:, 3:7], f[:, 7:13])
        out = []
        for i, (s, v) in enumerate(new):
            out.append(self._encoders[v].odometry(cur[s] * 1e-6, eta[i], eta_dot[i]))
            self._forwarded[s] = cur[s]
        data = b"".join(out)
        if self.line.write(data) == len(data):
            self.counts["forwarded"] += len(out)
        else:
            self.counts["forward_failed"] += len(out)

    def close(self) -> None:
        if self._silent_since is not None:
            self.counts["blackout_s"] += self.mono() - self._silent_since
            self._silent_since = self.mono()
        self.line.close()


def _from_odometry(msg) -> tuple[np.ndarray, np.ndarray] | None:
    from vehicle.wire import from_wire

    if msg.frame_id != 1 or msg.child_frame_id != 12:  # LOCAL_NED, and body velocities in FRD
        return None
    eta, eta_dot = from_wire(
        np.array([[msg.x, msg.y, msg.z]]),
        np.array([msg.q]),
        np.array([[msg.vx, msg.vy, msg.vz, msg.rollspeed, msg.pitchspeed, msg.yawspeed]]),
    )
    return eta[0], eta_dot[0]


def _from_local_position(pos, att) -> tuple[np.ndarray, np.ndarray]:
    """eta from LOCAL_POSITION_NED and ATTITUDE; eta_dot from the NED velocity and the body rates (Fossen:
    the Euler angle rates are T(Theta) omega)."""
    from vehicle.kinematics import t_theta

    if not abs(att.pitch) < math.pi / 2 - 1e-3:  # (no Euler rates at +-90 deg: counted as undecodable)
        return np.full(6, np.nan), np.full(6, np.nan)
    eta = np.array([pos.x, pos.y, pos.z, att.roll, att.pitch, att.yaw], dtype=float)
    rates = t_theta(eta[3], eta[4]) @ np.array([att.rollspeed, att.pitchspeed, att.yawspeed], dtype=float)
    return eta, np.concatenate([[pos.vx, pos.vy, pos.vz], rates])

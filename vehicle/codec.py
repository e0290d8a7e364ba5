"""Real MAVLink 2 frames (common dialect, pymavlink's definitions) for a vehicle's state.

Sender side (``Encoder``): HEARTBEAT (MAV_TYPE_SUBMARINE) and ODOMETRY with
frame_id LOCAL_NED (x, y, z, q) and child_frame_id BODY_FRD (nu), time_usec =
sim time of the sample; for ground stations also ATTITUDE, LOCAL_POSITION_NED
and GLOBAL_POSITION_INT from a geodetic origin.  pymavlink packs all of them
but ODOMETRY, the frame sent every step: ``vehicle.framing`` packs that one,
to the byte what pymavlink's encoder packs (``Encoder.odometry_pymavlink``,
the reference test_wire holds it to), the sequence number shared.

Receiver side (``Decoder``): robust parsing; a frame that is corrupt, of
the wrong frames, or carries NaN/inf or a non-unit quaternion is *rejected*
with a reason and counted, never handed to the law.  pymavlink raises
``struct.error`` (not a MAVLink error) on some malformed input: caught here.
"""

from __future__ import annotations

import math
import struct
import sys
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from vehicle import framing
from vehicle.kernels import from_wire_k, to_wire_k

__all__ = [
    "Encoder",
    "Decoder",
    "Heard",
    "Rejected",
    "Heartbeat",
    "GeoOrigin",
    "COMPID",
    "REASONS",
    "CRC_EXTRA",
    "FAST_DECODE",
    "states",
]

COMPID = 1
# custom_mode: ArduSub's table (pymavlink, MAVProxy, dronekit read a submarine's custom_mode by it) says GUIDED
# for 4, which is what the vehicle does: it follows targets from outside its own pilot (its neighbours, through
# the formation law); 0 read as STABILIZE, a mode under a pilot's sticks
GUIDED = 4
ARMED_AUTO = (
    mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    | mavlink2.MAV_MODE_FLAG_AUTO_ENABLED
    | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
    | mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
)  # HEARTBEAT base_mode
_NAN_COV = [math.nan] + [0.0] * 20  # "covariance unknown" per the ODOMETRY spec
_EARTH_R_M = 6_378_137.0


@dataclass(frozen=True)
class GeoOrigin:
    """Geodetic origin of the local NED frame (deg, deg, m above MSL)."""

    lat_deg: float = 36.07
    lon_deg: float = 120.38
    alt_m: float = 0.0


class Heard(NamedTuple):
    """A decoded ODOMETRY.  ``fields`` are the 13 float32 values as sent:
    x, y, z (m), q (w, x, y, z), nu (u, v, w, p, q, r).  ``states`` turns many
    of them into (eta, eta_dot) at once (numpy per frame would cost more than
    the parse)."""

    sysid: int
    seq: int
    time_usec: int
    fields: tuple[float, ...]
    nbytes: int

    # a NamedTuple, not a frozen dataclass: one is built per frame received (0.3 us instead of 1.2 us)

    @property
    def position(self) -> tuple[float, float, float]:
        return self.fields[0], self.fields[1], self.fields[2]


def states(heard: list[Heard]) -> tuple[np.ndarray, np.ndarray]:
    """(eta, eta_dot), each (M, 6), of the given frames, as vehicle.wire.from_wire rebuilds them."""
    if not heard:
        return np.empty((0, 6)), np.empty((0, 6))
    return from_wire_k(np.array([h.fields for h in heard], dtype=float))


@dataclass(frozen=True)
class Heartbeat:
    """A decoded HEARTBEAT: who sent it and its size."""

    sysid: int
    nbytes: int


@dataclass(frozen=True)
class Rejected:
    """A frame that was not used, and why: bad_frame, non_finite, bad_quaternion, wrong_frame, malformed,
    truncated, unexpected_message."""

    reason: str
    sysid: int | None
    nbytes: int
    detail: str = ""


class Encoder:
    """Packs one vehicle's frames.  Not thread-safe (pymavlink keeps a sequence counter)."""

    def __init__(self, sysid: int, compid: int = COMPID, origin: GeoOrigin | None = None):
        if not 1 <= sysid <= 250:
            raise ValueError(f"MAVLink sysid must be 1..250, got {sysid}")
        self.sysid = sysid
        self.saturated = 0  # ground-station frames whose values a field could not carry, saturated
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.origin = origin or GeoOrigin()
        self._odo = self.mav.odometry_encode(
            0,
            mavlink2.MAV_FRAME_LOCAL_NED,
            mavlink2.MAV_FRAME_BODY_FRD,
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            _NAN_COV,
            _NAN_COV,
            0,
            mavlink2.MAV_ESTIMATOR_TYPE_NAIVE,
            100,
        )
        # the payload after the 13 state fields (covariances, frame ids, estimator, quality), laid out
        # by pymavlink's own struct for the message
        self._tail = np.frombuffer(self._odo.pack(self.mav)[10 + 60 : 10 + _ODO.unpacker.size], dtype=np.uint8).copy()
        if self.mav.signing.sign_outgoing:  # the compiled packer writes unsigned frames only
            raise ValueError("signed MAVLink is not supported by the compiled ODOMETRY packer")

    def _pack(self, msg, mavlink1: bool = False) -> bytes:
        """``msg`` framed on this encoder's sequence; in MAVLink 1 if asked and the message exists there."""
        frame = msg.pack(self.mav, force_mavlink1=mavlink1 and msg.id < 256)
        self.mav.seq = (self.mav.seq + 1) % 256  # pymavlink advances seq in send(), not pack()
        return frame

    def heartbeat(self, active: bool = True, mavlink1: bool = False) -> bytes:
        """HEARTBEAT of a submarine with a generic autopilot (what ground stations take for a vehicle),
        armed, custom mode GUIDED; ACTIVE once it runs, STANDBY before."""
        return self._pack(
            self.mav.heartbeat_encode(
                mavlink2.MAV_TYPE_SUBMARINE,
                mavlink2.MAV_AUTOPILOT_GENERIC,
                ARMED_AUTO,
                GUIDED,
                mavlink2.MAV_STATE_ACTIVE if active else mavlink2.MAV_STATE_STANDBY,
            ),
            mavlink1,
        )

    def odometry(self, t_s: float, eta: np.ndarray, eta_dot: np.ndarray) -> bytes:
        """ODOMETRY of the state at sim time t_s, packed by ``framing.odometry_frame_k``: pymavlink's
        bytes exactly (test_wire holds them to ``odometry_pymavlink``), for a tenth of the CPU."""
        seq = self.mav.seq
        self.mav.seq = (seq + 1) % 256
        return framing.odometry_frame_k(
            np.asarray(eta, dtype=float),
            np.asarray(eta_dot, dtype=float),
            int(round(t_s * 1e6)),
            seq,
            self.sysid,
            self.mav.srcComponent,
            self._tail,
            CRC_EXTRA,
        ).tobytes()

    def odometry_pymavlink(self, t_s: float, eta: np.ndarray, eta_dot: np.ndarray) -> bytes:
        """The same frame through pymavlink's encoder (the reference of ``odometry``)."""
        v = to_wire_k(np.asarray(eta, dtype=float).reshape(1, 6), np.asarray(eta_dot, dtype=float).reshape(1, 6))[
            0
        ].tolist()
        msg = self._odo  # one message object, refilled: pymavlink packs it as it would a fresh one
        msg.time_usec = int(round(t_s * 1e6))
        msg.x, msg.y, msg.z = v[0], v[1], v[2]
        msg.q = v[3:7]
        msg.vx, msg.vy, msg.vz, msg.rollspeed, msg.pitchspeed, msg.yawspeed = v[7:13]
        return self._pack(msg)

    def ground_station(self, t_s: float, eta: np.ndarray, eta_dot: np.ndarray) -> list[bytes]:
        """ATTITUDE, LOCAL_POSITION_NED and GLOBAL_POSITION_INT for a GCS map: payloads laid out by
        pymavlink's own structs, framed by ``framing.frames_k`` in one call (pymavlink's bytes exactly:
        test_wire holds them to ``ground_station_pymavlink``)."""
        att, lpn, gpi = self._gcs_fields(t_s, eta, eta_dot)
        seq = self.mav.seq
        self.mav.seq = (seq + 3) % 256
        buf, lens = framing.frames_k(
            np.frombuffer(
                _ATT.unpacker.pack(*att) + _LPN.unpacker.pack(*lpn) + _GPI.unpacker.pack(*gpi), dtype=np.uint8
            ),
            _GCS_PLENS,
            _GCS_IDS,
            _GCS_CRC,
            seq,
            self.sysid,
            self.mav.srcComponent,
        )
        data, (a, b, _) = buf.tobytes(), lens.tolist()
        return [data[:a], data[a : a + b], data[a + b :]]

    def ground_station_pymavlink(self, t_s: float, eta: np.ndarray, eta_dot: np.ndarray) -> list[bytes]:
        """The same frames through pymavlink's encoder (the reference of ``ground_station``)."""
        att, lpn, gpi = self._gcs_fields(t_s, eta, eta_dot)
        m = self.mav
        return [
            self._pack(m.attitude_encode(*att)),
            self._pack(m.local_position_ned_encode(*lpn)),
            self._pack(m.global_position_int_encode(*gpi)),
        ]

    def _gcs_fields(self, t_s: float, eta: np.ndarray, eta_dot: np.ndarray) -> tuple[tuple, tuple, tuple]:
        """The fields of the three ground-station messages, in their wire order.  A value that its field
        cannot carry (a state run away to 1e30, NaN in an integer) is saturated to the field's range and
        counted in ``saturated``: telemetry never ends a vehicle."""
        ms = int(t_s * 1000) & 0xFFFFFFFF
        e, v = np.asarray(eta, float).tolist(), np.asarray(eta_dot, float).tolist()
        if not all(map(_carried, e + v)):
            self.saturated += 1
            e, v = [_f32(x) for x in e], [_f32(x) for x in v]
        o = self.origin
        lat = o.lat_deg + math.degrees(e[0] / _EARTH_R_M)
        lon = o.lon_deg + math.degrees(e[1] / (_EARTH_R_M * math.cos(math.radians(o.lat_deg))))
        hdg = _i(round(math.degrees(e[5]) % 360 * 100) if math.isfinite(e[5]) else 0, 0, 35999)
        ints = (lat * 1e7, lon * 1e7, (o.alt_m - e[2]) * 1000, -e[2] * 1000)
        if not all(math.isfinite(x) and -_I32 <= x < _I32 for x in ints):
            self.saturated += 1
        lat_i, lon_i, alt_i, rel_i = (_i(x, -_I32, _I32 - 1) for x in ints)
        return (
            (ms, e[3], e[4], e[5], v[3], v[4], v[5]),
            (ms, e[0], e[1], e[2], v[0], v[1], v[2]),
            (ms, lat_i, lon_i, alt_i, rel_i, _cm(v[0]), _cm(v[1]), _cm(v[2]), hdg),
        )


_I32 = 2**31
_F32_MAX = float(np.finfo(np.float32).max)


def _carried(x: float) -> bool:
    """Whether a float32 field carries ``x`` (NaN and inf it does, as IEEE values; a finite value past float32's
    range it cannot: struct raises)."""
    return not math.isfinite(x) or abs(x) <= _F32_MAX


def _f32(x: float) -> float:
    return max(-_F32_MAX, min(_F32_MAX, x)) if math.isfinite(x) else x


def _i(x: float, lo: int, hi: int) -> int:
    """``x`` as an integer field of range [lo, hi]: saturated, NaN as 0."""
    if math.isnan(x):
        return 0
    return int(max(lo, min(hi, x)))


def _cm(x: float) -> int:
    return _i(round(x * 100) if math.isfinite(x) else (0 if math.isnan(x) else x), -32768, 32767)


_ODO = mavlink2.MAVLink_odometry_message
_ATT, _LPN, _GPI = (
    mavlink2.MAVLink_attitude_message,
    mavlink2.MAVLink_local_position_ned_message,
    mavlink2.MAVLink_global_position_int_message,
)
if not all(c.ordered_fieldnames == c.fieldnames for c in (_ATT, _LPN, _GPI)):  # _gcs_fields gives wire order
    raise ImportError("pymavlink's ground-station messages changed their field order")
_GCS_PLENS = np.array([c.unpacker.size for c in (_ATT, _LPN, _GPI)], dtype=np.int64)
_GCS_IDS = np.array([c.id for c in (_ATT, _LPN, _GPI)], dtype=np.int64)
_GCS_CRC = np.array([c.crc_extra for c in (_ATT, _LPN, _GPI)], dtype=np.int64)
CRC_EXTRA = np.frombuffer(bytes([_ODO.crc_extra, mavlink2.MAVLink_heartbeat_message.crc_extra]), dtype=np.uint8)
FAST_DECODE = sys.byteorder == "little"  # the compiled decoder reads float32 in host order

# rejection reasons of the compiled decoder's codes (vehicle.framing); OK, OTHER and OWN are none
REASONS = {
    framing.BAD_CRC: "bad_frame",
    framing.WRONG_FRAME: "wrong_frame",
    framing.NON_FINITE: "non_finite",
    framing.BAD_QUATERNION: "bad_quaternion",
    framing.SINGULAR: "bad_quaternion",
    framing.SYSID_MISMATCH: "sysid_mismatch",
    framing.UNKNOWN_SENDER: "unknown_sender",
    framing.OLD: "duplicate_or_old",
    framing.FROM_FUTURE: "from_future",
    framing.OVERSIZE: "oversize",
    framing.FLOOD: "flood",
}


class Decoder:
    """Parses frames from any number of senders.

    Unsigned MAVLink 2 ODOMETRY, the bulk of the traffic, takes a compiled fast path
    (``vehicle.framing.odometry_k``), a whole poll at a time: the header is read, the CRC (with the
    message's crc_extra) checked and the fields checked, ~0.6 us a frame instead of ~12 us through
    ``parse_buffer``.  Everything else (HEARTBEAT, signed frames, MAVLink 1, garbage) goes through
    pymavlink's robust parser (``decode_other``); test_wire holds the two to the same answers.
    """

    def __init__(self) -> None:
        self.mav = mavlink2.MAVLink(None)
        self.mav.robust_parsing = True

    def decode_batch(self, frames: list[bytes]):
        """(code, sysid, seq, time_usec, fields) arrays for the frames, as ``framing.odometry_k``; code
        OTHER marks those for ``decode_other``."""
        m = len(frames)
        lens = np.fromiter(map(len, frames), dtype=np.int64, count=m)
        if not FAST_DECODE:
            z = np.zeros(m, dtype=np.int64)
            return np.full(m, framing.OTHER, dtype=np.int64), z, z.copy(), z.copy(), np.zeros((m, 13))
        starts = np.zeros(m, dtype=np.int64)
        np.cumsum(lens[:-1], out=starts[1:])
        return framing.odometry_k(np.frombuffer(b"".join(frames), dtype=np.uint8), starts, lens, CRC_EXTRA)

    def decode(self, data: bytes) -> list[Heard | Heartbeat | Rejected]:
        """Everything one payload holds, as Heard, Heartbeat or Rejected."""
        code, sysid, seq, tus, fields = self.decode_batch([data])
        if code[0] == framing.OK:
            return [Heard(int(sysid[0]), int(seq[0]), int(tus[0]), tuple(fields[0].tolist()), len(data))]
        if code[0] == framing.HEARTBEAT:
            return [Heartbeat(int(sysid[0]), len(data))]
        return self.decode_other(data)  # rejections too: pymavlink's parser says why in detail

    def decode_other(self, data: bytes) -> list[Heard | Heartbeat | Rejected]:
        """pymavlink's robust parser, for what the fast path does not take.  Each payload is parsed on its
        own: nothing of one payload is kept for the next (a frame is never assembled from two keys or
        two sources), and what is left over of a frame cut short is one ``truncated``."""
        out: list[Heard | Heartbeat | Rejected] = []
        mav = self.mav
        mav.buf, mav.buf_index = bytearray(), 0
        try:
            msgs = mav.parse_buffer(data) or []
        except (struct.error, mavlink2.MAVError, ValueError, IndexError) as e:
            msgs, out = [], [Rejected("malformed", None, len(data), str(e))]
        for msg in msgs:
            out.append(self._one(msg))
        left = len(mav.buf) - mav.buf_index
        if left > 0:
            out.append(Rejected("truncated", None, left, f"{left} bytes of a frame cut short"))
        mav.buf, mav.buf_index = bytearray(), 0
        return out

    def _check(
        self,
        sysid: int,
        seq: int,
        time_usec: int,
        frame_id: int,
        child_frame_id: int,
        fields: tuple[float, ...],
        nbytes: int,
    ) -> Heard | Rejected:
        if time_usec >= 1 << 63:  # ahead of any receiver's clock (and of an int64)
            return Rejected("from_future", sysid, nbytes, f"time_usec {time_usec}")
        if frame_id != mavlink2.MAV_FRAME_LOCAL_NED or child_frame_id != mavlink2.MAV_FRAME_BODY_FRD:
            return Rejected("wrong_frame", sysid, nbytes, f"frame_id {frame_id}, child_frame_id {child_frame_id}")
        if not math.isfinite(sum(fields)):  # float32 values: 13 of them cannot overflow a double; NaN/inf propagate
            return Rejected("non_finite", sysid, nbytes, "NaN or inf in a state field")
        w, x, y, z = fields[3:7]
        qn = math.sqrt(w * w + x * x + y * y + z * z)
        if abs(qn - 1.0) > 1e-3:
            return Rejected("bad_quaternion", sysid, nbytes, f"|q| = {qn:.6g}")
        if abs(2.0 * (w * y - z * x)) / (qn * qn) >= math.sin(math.radians(89.9)):
            return Rejected("bad_quaternion", sysid, nbytes, "pitch at the Euler singularity")
        return Heard(sysid, seq, int(time_usec), fields, nbytes)

    def _one(self, msg) -> Heard | Heartbeat | Rejected:
        nbytes = len(msg.get_msgbuf())
        sysid = msg.get_srcSystem()
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            return Rejected("bad_frame", None, nbytes, str(getattr(msg, "reason", "")))
        if mtype == "HEARTBEAT":
            return Heartbeat(sysid, nbytes)
        if mtype != "ODOMETRY":
            return Rejected("unexpected_message", sysid, nbytes, mtype)
        fields = (msg.x, msg.y, msg.z, *msg.q, msg.vx, msg.vy, msg.vz, msg.rollspeed, msg.pitchspeed, msg.yawspeed)
        return self._check(sysid, msg.get_seq(), msg.time_usec, msg.frame_id, msg.child_frame_id, fields, nbytes)

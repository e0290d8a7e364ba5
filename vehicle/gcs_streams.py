"""What a vehicle streams to ground stations, how often, and the messages they may ask for by id.

    Streams         each streamed message's interval in steps (MAV_CMD_SET_MESSAGE_INTERVAL and
                    GET_MESSAGE_INTERVAL), within MIN_RATE_HZ .. min(MAX_RATE_HZ, the control rate)
    Builders        the messages themselves, packed on the ground-station link's own encoder (its own
                    sequence): SYS_STATUS, EXTENDED_SYS_STATE, GPS_RAW_INT, VFR_HUD, HOME_POSITION,
                    AUTOPILOT_VERSION, PROTOCOL_VERSION; ATTITUDE, LOCAL_POSITION_NED and
                    GLOBAL_POSITION_INT come from the codec (compiled when all three go together)

Defaults are what ArduPilot streams a ground station that asks for nothing (SR*_ rates): the
vehicle's state at 4 Hz, health at 1 Hz, home every 10 s (and whenever a ground station's link
comes up, so it never has to poll for it).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink2

if TYPE_CHECKING:
    from vehicle.codec import Encoder
    from vehicle.node import Node

__all__ = ["Streams", "Builders", "PROTOCOL_VERSION_ID", "DEFAULT_RATE_HZ", "VIEW", "MAX_RATE_HZ", "MIN_RATE_HZ"]

M = mavlink2
VIEW = (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
DEFAULT_RATE_HZ = {
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 4.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 4.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 4.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.1,
}
PROTOCOL_VERSION_ID = 300  # PROTOCOL_VERSION: in the MAVLink standard, not in pymavlink's dialects (packed here)
_PROTOCOL_VERSION_CRC_EXTRA = 217
MAX_RATE_HZ = 50.0  # the most a ground station may ask for, per message (and never more than the control rate)
MIN_RATE_HZ = 1.0 / 60.0


class Streams:
    """Which streamed messages are due at a step; their intervals, as a ground station set them."""

    def __init__(self, rate_hz: float):
        self.rate_hz = rate_hz
        self.hz = dict(DEFAULT_RATE_HZ)  # msgid -> Hz; 0: off

    def due(self, k: int) -> list[int]:
        """The message ids due at step k: each as often as its rate says on average (4 Hz at 50 Hz steps is
        4 a second, every 12 or 13 steps), the first at step 0."""
        r = self.rate_hz
        return [m for m, hz in self.hz.items() if hz and (k * hz) // r != ((k - 1) * hz) // r]

    def set_interval(self, msgid: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 off, 0 the default, else that interval (held to the bounds);
        False for a message that is not streamed (the command is then DENIED)."""
        if msgid not in DEFAULT_RATE_HZ or not math.isfinite(interval_us):
            return False
        if interval_us < 0:
            hz = 0.0
        elif interval_us == 0:
            hz = DEFAULT_RATE_HZ[msgid]
        else:
            hz = min(max(1e6 / interval_us, MIN_RATE_HZ), MAX_RATE_HZ, self.rate_hz)
        self.hz[msgid] = hz
        return True

    def interval_us(self, msgid: int) -> int:
        """MESSAGE_INTERVAL's interval_us: -1 off, 0 not available, else the interval in force."""
        if msgid not in self.hz:
            return 0
        hz = self.hz[msgid]
        return -1 if not hz else int(round(1e6 / hz))


class Builders:
    """The ground-station messages of vehicle ``node``, packed by ``enc`` (the ground-station link's)."""

    def __init__(self, node: "Node", enc: "Encoder", version: tuple[int, int, int]):
        self.node, self.enc, self.version = node, enc, version

    def pack(self, msg, mavlink1: bool = False) -> bytes:
        return self.enc._pack(msg, mavlink1)

    def heartbeat(self, mavlink1: bool = False) -> bytes:
        n = self.node
        return self.enc.heartbeat(active=n.started or n.k > 0, mavlink1=mavlink1)

    def build(self, msgid: int, mavlink1: bool = False) -> list[bytes]:
        """The frames of one message id (the view's from the codec); [] for one not built here."""
        n, mav = self.node, self.enc.mav
        if msgid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return [self.heartbeat(mavlink1)]
        if msgid == M.MAVLINK_MSG_ID_ODOMETRY:
            return [self.enc.odometry(n.usec() * 1e-6, n.eta, n.eta_dot)]
        if msgid in VIEW:
            att, lpn, gpi = self.enc._gcs_fields(n.t, n.eta, n.eta_dot)
            m = {
                VIEW[0]: mav.attitude_encode(*att),
                VIEW[1]: mav.local_position_ned_encode(*lpn),
                VIEW[2]: mav.global_position_int_encode(*gpi),
            }[msgid]
            return [self.pack(m, mavlink1)]
        make = {
            M.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._ext_state,
            M.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw,
            M.MAVLINK_MSG_ID_VFR_HUD: self._vfr_hud,
            M.MAVLINK_MSG_ID_HOME_POSITION: self._home,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._version,
        }.get(msgid)
        if msgid == PROTOCOL_VERSION_ID:
            return [self._protocol()]
        return [] if make is None else [self.pack(make(), mavlink1)]

    def view(self) -> list[bytes]:
        """ATTITUDE, LOCAL_POSITION_NED and GLOBAL_POSITION_INT together, compiled (the usual 4 Hz case)."""
        n = self.node
        return self.enc.ground_station(n.t, n.eta, n.eta_dot)

    def _sys_status(self):
        # the sensors a vehicle of the emulator has: gyro, accelerometer and an absolute position; no fence,
        # no geofence, no pre-arm checks claimed (MAVProxy reads a missing bit as "disabled", a present
        # unhealthy one as a failure)
        have = (
            M.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | M.MAV_SYS_STATUS_SENSOR_GPS
            | M.MAV_SYS_STATUS_AHRS
            | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        )
        return self.enc.mav.sys_status_encode(have, have, have, 0, 12000, -1, -1, 0, 0, 0, 0, 0, 0)

    def _ext_state(self):
        return self.enc.mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, M.MAV_LANDED_STATE_IN_AIR)

    def _gps_raw(self):
        gpi = self.enc._gcs_fields(self.node.t, self.node.eta, self.node.eta_dot)[2]
        speed_cms = min(65534, int(math.hypot(gpi[5], gpi[6])))
        cog = gpi[8]
        return self.enc.mav.gps_raw_int_encode(
            self.node.usec(), M.GPS_FIX_TYPE_3D_FIX, gpi[1], gpi[2], gpi[3], 100, 100, speed_cms, cog, 12
        )

    def _vfr_hud(self):
        n = self.node
        speed = float(math.sqrt(sum(float(x) ** 2 for x in n.eta_dot[:3])))
        heading = int(math.degrees(float(n.eta[5])) % 360) if math.isfinite(float(n.eta[5])) else 0
        climb = -float(n.eta_dot[2])
        alt = self.enc.origin.alt_m - float(n.eta[2])
        vals = [v if math.isfinite(v) and abs(v) < 3e38 else 0.0 for v in (speed, speed, alt, climb)]
        return self.enc.mav.vfr_hud_encode(vals[0], vals[1], heading, 0, vals[2], vals[3])

    def _home(self):
        o = self.enc.origin
        return self.enc.mav.home_position_encode(
            int(o.lat_deg * 1e7),
            int(o.lon_deg * 1e7),
            int(o.alt_m * 1000),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            self.node.usec(),
        )

    def _version(self):
        # parameters bytewise (an INT32's four bytes in the float field), as the parameter protocol has it for
        # an autopilot that is not ArduPilot, and as MAVSDK and QGroundControl read a generic one
        caps = (
            M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        )
        major, minor, patch = self.version
        version = (major << 24) | (minor << 16) | (patch << 8) | 0xFF  # FIRMWARE_VERSION_TYPE_OFFICIAL
        return self.enc.mav.autopilot_version_encode(
            caps, version, 0, 0, 0, b"\0" * 8, b"\0" * 8, b"\0" * 8, 0, 0, self.node.vid
        )

    def _protocol(self) -> bytes:
        """PROTOCOL_VERSION (MAVLink 2 only, by definition): version 2.0, from 1.0 to 2.0, hashes unknown (0)."""
        from pymavlink.generator.mavcrc import x25crc

        payload = (200).to_bytes(2, "little") + (100).to_bytes(2, "little") + (200).to_bytes(2, "little")
        mav = self.enc.mav
        header = bytes(
            [0xFD, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent]
        ) + PROTOCOL_VERSION_ID.to_bytes(3, "little")
        mav.seq = (mav.seq + 1) % 256
        crc = x25crc(header[1:] + payload)
        crc.accumulate(bytes([_PROTOCOL_VERSION_CRC_EXTRA]))
        return header + payload + crc.crc.to_bytes(2, "little")

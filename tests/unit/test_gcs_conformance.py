"""The vehicles' MAVLink face, held to the protocols ground stations and SDKs speak (one test per gap a
real client tripped on), on the ground-station side alone (vehicle.ground with a recording wire)."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from tests.unit.test_ground import GCS, Wire, _node, gcs
from vehicle.ground import GroundStation


@pytest.fixture
def g():
    node, wire = _node(), Wire()
    return GroundStation(node, GCS, wire, control="open"), node, wire


def _types(wire):
    return [m.get_type() for m in wire.messages()]


def _hb():
    return gcs(lambda m: m.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0))


def test_the_ground_station_link_has_its_own_consecutive_sequence(g):
    station, node, wire = g
    swarm_seq = [node.encoder.mav.seq]
    for k in range(200):
        node.k = k
        for f in station.stream(k):
            station._emit(f, [GCS])
        if k % 50 == 0:
            station.send_heartbeat()
            node.frame()  # a state frame on the swarm link between them
    station.handle(
        [
            (gcs(lambda m: m.param_request_list_encode(3, 1)), GCS),
            (
                gcs(
                    lambda m: m.command_long_encode(
                        3, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0
                    )
                ),
                GCS,
            ),
        ],
        5.0,
    )
    seqs = [m.get_seq() for m in wire.messages()]
    assert len(seqs) >= 90
    assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:])), "a gap: a ground station counts it lost"
    assert node.encoder.mav.seq != swarm_seq[0]  # (the swarm link's own counter moved on its own)


def test_an_answer_follows_its_ack_in_the_sequence(g):
    station, _, wire = g
    station.handle(
        [
            (
                gcs(
                    lambda m: m.command_long_encode(
                        3, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0
                    )
                ),
                GCS,
            )
        ],
        0.0,
    )
    ack, home = wire.messages()
    assert (ack.get_type(), home.get_type()) == ("COMMAND_ACK", "HOME_POSITION")
    assert (home.get_seq() - ack.get_seq()) % 256 == 1


@pytest.mark.parametrize(
    "request_type,builder,result",
    [
        ("count", lambda m: m.mission_count_encode(3, 1, 1, M.MAV_MISSION_TYPE_MISSION), M.MAV_MISSION_UNSUPPORTED),
        ("clear", lambda m: m.mission_clear_all_encode(3, 1, M.MAV_MISSION_TYPE_FENCE), M.MAV_MISSION_ACCEPTED),
        (
            "item",
            lambda m: m.mission_request_int_encode(3, 1, 0, M.MAV_MISSION_TYPE_RALLY),
            M.MAV_MISSION_INVALID_SEQUENCE,
        ),
    ],
)
def test_the_mission_protocol_is_answered_with_the_requests_mission_type(g, request_type, builder, result):
    station, _, wire = g
    station.handle([(gcs(builder), GCS)], 0.0)
    (ack,) = [m for m in wire.messages() if m.get_type() == "MISSION_ACK"]
    assert ack.type == result and ack.target_system == 255 and ack.target_component == 190
    sent_type = {
        "count": M.MAV_MISSION_TYPE_MISSION,
        "clear": M.MAV_MISSION_TYPE_FENCE,
        "item": M.MAV_MISSION_TYPE_RALLY,
    }[request_type]
    assert ack.mission_type == sent_type
    station.handle([(gcs(lambda m: m.mission_request_list_encode(3, 1, M.MAV_MISSION_TYPE_FENCE)), GCS)], 1.0)
    (count,) = [m for m in wire.messages() if m.get_type() == "MISSION_COUNT"]
    assert count.count == 0 and count.mission_type == M.MAV_MISSION_TYPE_FENCE


def test_home_is_answered_and_sent_when_a_link_comes_up_and_at_a_low_rate(g):
    station, node, wire = g
    station.handle([(_hb(), GCS)], 0.0)
    assert _types(wire) == ["HOME_POSITION"]  # unasked, as the link came up
    station.handle(
        [(gcs(lambda m: m.command_long_encode(3, 1, M.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0)), GCS)], 0.1
    )
    assert _types(wire)[1:] == ["COMMAND_ACK", "HOME_POSITION"] and wire.messages()[1].result == M.MAV_RESULT_ACCEPTED
    home = wire.messages()[-1]
    assert (home.latitude, home.longitude) == (int(36.07 * 1e7), int(120.38 * 1e7))
    rate = 1.0 / node.cfg.h_s
    streamed = [m for k in range(int(30 * rate)) for m in station.stream(k)]
    homes = [f for f in streamed if f[7] == M.MAVLINK_MSG_ID_HOME_POSITION]
    assert len(homes) == 3  # every 10 s


def test_the_heartbeat_says_guided_to_ardusubs_table_and_is_armed(g):
    from pymavlink import mavutil

    station, _, _ = g
    (hb,) = M.MAVLink(None).parse_buffer(station.heartbeat())
    assert hb.type == M.MAV_TYPE_SUBMARINE and hb.autopilot == M.MAV_AUTOPILOT_GENERIC
    assert mavutil.mode_string_v10(hb) == "GUIDED"  # (custom_mode 0 read as STABILIZE)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


def test_extended_sys_state_gps_and_hud_are_streamed_and_requestable(g):
    station, node, wire = g
    rate = 1.0 / node.cfg.h_s
    ids = [f[7] for k in range(int(rate)) for f in station.stream(k)]
    for msgid, per_s in (
        (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 1),
        (M.MAVLINK_MSG_ID_GPS_RAW_INT, 1),
        (M.MAVLINK_MSG_ID_VFR_HUD, 4),
        (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 4),
        (M.MAVLINK_MSG_ID_SYS_STATUS, 1),
    ):
        assert ids.count(msgid) == per_s, msgid
    for msgid in (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, M.MAVLINK_MSG_ID_GPS_RAW_INT, M.MAVLINK_MSG_ID_VFR_HUD):
        wire.sent.clear()
        station.handle(
            [
                (
                    gcs(
                        lambda m, msgid=msgid: m.command_long_encode(
                            3, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, msgid, 0, 0, 0, 0, 0, 0
                        )
                    ),
                    GCS,
                )
            ],
            0.0,
        )
        ack, msg = wire.messages()
        assert ack.result == M.MAV_RESULT_ACCEPTED and msg.get_msgId() == msgid
    ext = [
        m for f in station.stream(0) for m in M.MAVLink(None).parse_buffer(f) if m.get_type() == "EXTENDED_SYS_STATE"
    ]
    assert ext[0].landed_state == M.MAV_LANDED_STATE_IN_AIR
    gps = M.MAVLink(None).parse_buffer(station.build.build(M.MAVLINK_MSG_ID_GPS_RAW_INT)[0])[0]
    assert gps.fix_type == M.GPS_FIX_TYPE_3D_FIX and gps.lat == int(36.07 * 1e7)


def test_message_intervals_are_set_read_and_bounded(g):
    station, node, wire = g
    gpi = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT

    def cmd(command, p1, p2=0.0):
        wire.sent.clear()
        station.handle([(gcs(lambda m: m.command_long_encode(3, 1, command, 0, p1, p2, 0, 0, 0, 0, 0)), GCS)], 0.0)
        return wire.messages()

    (ack,) = cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 100_000)  # 10 Hz
    assert ack.result == M.MAV_RESULT_ACCEPTED
    ack, interval = cmd(M.MAV_CMD_GET_MESSAGE_INTERVAL, gpi)
    assert interval.message_id == gpi and interval.interval_us == 100_000
    rate = 1.0 / node.cfg.h_s
    assert [f[7] for k in range(int(rate)) for f in station.stream(k)].count(gpi) == 10
    cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 1)  # a microsecond: held to the control rate
    assert [f[7] for k in range(int(rate)) for f in station.stream(k)].count(gpi) == int(rate)
    cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, -1)
    assert gpi not in [f[7] for k in range(int(rate)) for f in station.stream(k)]
    assert cmd(M.MAV_CMD_GET_MESSAGE_INTERVAL, gpi)[1].interval_us == -1
    cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 0)  # the default again
    assert [f[7] for k in range(int(rate)) for f in station.stream(k)].count(gpi) == 4
    (ack,) = cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_DEBUG, 100_000)  # not streamed
    assert ack.result == M.MAV_RESULT_DENIED


def test_commands_for_another_component_are_not_answered(g):
    station, _, wire = g
    station.handle(
        [
            (
                gcs(
                    lambda m: m.command_long_encode(
                        3, 100, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0
                    )
                ),
                GCS,
            ),
            (gcs(lambda m: m.param_request_list_encode(3, 154)), GCS),
        ],
        0.0,
    )
    assert wire.sent == []
    station.handle(
        [
            (
                gcs(
                    lambda m: m.command_long_encode(
                        3, 0, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0
                    )
                ),
                GCS,
            )
        ],
        0.0,
    )
    assert _types(wire) == ["COMMAND_ACK", "AUTOPILOT_VERSION"]


def test_protocol_version_and_a_mavlink1_peer_is_answered_in_mavlink1(g):
    station, _, wire = g
    station.handle(
        [(gcs(lambda m: m.command_long_encode(3, 1, M.MAV_CMD_REQUEST_PROTOCOL_VERSION, 0, 1, 0, 0, 0, 0, 0, 0)), GCS)],
        0.0,
    )
    ack, unknown = wire.messages()  # (pymavlink's dialects lack PROTOCOL_VERSION: it sees an UNKNOWN_300)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    pv = wire.sent[-1][1]
    assert pv[0] == 0xFD and int.from_bytes(pv[7:10], "little") == 300 and pv[4] == (ack.get_seq() + 1) % 256
    from pymavlink.generator.mavcrc import x25crc

    crc = x25crc(pv[1:-2])
    crc.accumulate(bytes([217]))
    assert crc.crc == int.from_bytes(pv[-2:], "little")  # the standard's CRC_EXTRA for PROTOCOL_VERSION
    plen = pv[1]
    fields = pv[10 : 10 + plen] + bytes(22 - plen)
    assert [int.from_bytes(fields[i : i + 2], "little") for i in (0, 2, 4)] == [200, 100, 200]
    wire.sent.clear()
    v1 = M.MAVLink(None, srcSystem=255, srcComponent=190)
    hb = v1.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(v1, force_mavlink1=True)
    req = v1.param_request_read_encode(3, 1, b"FORM_A", -1).pack(v1, force_mavlink1=True)
    ask = v1.command_long_encode(
        3, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_SYS_STATUS, 0, 0, 0, 0, 0, 0
    ).pack(v1, force_mavlink1=True)
    station.handle([(hb, GCS), (req, GCS), (ask, GCS)], 0.0)
    frames = [f for a, f in wire.sent if a == GCS]
    answers = [f for f in frames if f[0] == 0xFE]
    assert len(answers) >= 2 and all(f[0] == 0xFE for f in frames[1:]), [f[0] for f in frames]


def test_timesync_ping_and_ftp_are_answered_at_once(g):
    station, _, wire = g
    station.handle(
        [
            (gcs(lambda m: m.timesync_encode(0, 123456789)), GCS),
            (gcs(lambda m: m.ping_encode(42, 7, 0, 0)), GCS),
            (gcs(lambda m: m.file_transfer_protocol_encode(0, 3, 1, [5, 0, 1, 4] + [0] * 247)), GCS),
        ],
        0.0,
    )
    ts, ping, ftp = wire.messages()
    assert ts.get_type() == "TIMESYNC" and ts.ts1 == 123456789 and ts.tc1 > 0
    assert (ping.time_usec, ping.seq, ping.target_system) == (42, 7, 255)
    payload = bytes(ftp.payload)
    assert payload[3] == 129 and payload[5] == 4 and payload[12] == 10  # NAK of OpenFileRO: FileNotFound
    assert int.from_bytes(payload[0:2], "little") == 6


def test_sysid_is_an_integer_parameter(g):
    station, _, wire = g
    station.handle(
        [
            (gcs(lambda m: m.param_request_read_encode(3, 1, b"SYSID_THISMAV", -1)), GCS),
            (gcs(lambda m: m.param_request_read_encode(3, 1, b"FORM_A", -1)), GCS),
        ],
        0.0,
    )
    sysid, form_a = wire.messages()
    import struct

    assert sysid.param_type == M.MAV_PARAM_TYPE_INT32  # bytewise, as AUTOPILOT_VERSION's capabilities say
    assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == 3
    assert form_a.param_type == M.MAV_PARAM_TYPE_REAL32


def test_sys_status_claims_no_fence_and_no_failing_sensor(g):
    station, _, _ = g
    (st,) = M.MAVLink(None).parse_buffer(station.build.build(M.MAVLINK_MSG_ID_SYS_STATUS)[0])
    assert not st.onboard_control_sensors_present & M.MAV_SYS_STATUS_GEOFENCE
    assert st.onboard_control_sensors_enabled == st.onboard_control_sensors_health == st.onboard_control_sensors_present
    assert not st.onboard_control_sensors_present & M.MAV_SYS_STATUS_PREARM_CHECK  # (no "Arming checks disabled")


def test_a_refused_param_set_says_why(g):
    station, node, wire = g
    station.handle([(gcs(lambda m: m.param_set_encode(3, 1, b"FORM_CHI_X", 1.5, M.MAV_PARAM_TYPE_REAL32)), GCS)], 0.0)
    types = _types(wire)
    assert types == ["PARAM_VALUE", "STATUSTEXT"]
    assert "FORM_CHI_X" in wire.messages()[1].text


def test_a_float32_parameter_is_recorded_as_the_user_meant_it(g):
    station, node, _ = g
    station.handle(
        [(gcs(lambda m: m.param_set_encode(3, 1, b"LIM_SPEED_MPS", 0.05, M.MAV_PARAM_TYPE_REAL32)), GCS)], 0.0
    )
    (e,) = [e for e in station.events if e["event"] == "param_set"]
    assert e["value"] == 0.05 and node.cfg.limits.max_speed_mps == 0.05  # not 0.05000000074505806
    assert np.float32(e["value"]) == np.float32(0.05000000074505806)

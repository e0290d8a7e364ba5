"""The wire: pymavlink frames decode to exactly what the simulator's wire_view shows receivers;
bad frames are rejected with a reason, never handed to the law."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from vehicle.codec import Decoder, Encoder, Heard, Heartbeat, Rejected, states
from vehicle.wire import wire_view


def random_states(n, seed=0):
    rng = np.random.default_rng(seed)
    eta = np.column_stack(
        [
            rng.uniform(-500, 500, (n, 3)),
            rng.uniform(-3.1, 3.1, n),
            rng.uniform(-1.4, 1.4, n),
            rng.uniform(-3.1, 3.1, n),
        ]
    )
    return eta, rng.normal(size=(n, 6))


def test_codec_equals_wire_view_bit_for_bit():
    eta, eta_dot = random_states(300)
    ew, edw = wire_view(eta, eta_dot)
    dec = Decoder()
    heard = []
    for i in range(300):
        (h,) = dec.decode(Encoder(i % 250 + 1).odometry(i * 0.02, eta[i], eta_dot[i]))
        assert isinstance(h, Heard) and h.time_usec == round(i * 0.02 * 1e6)
        heard.append(h)
    e2, ed2 = states(heard)
    assert np.array_equal(e2, ew) and np.array_equal(ed2, edw)


def test_fast_path_agrees_with_pymavlink_parser():
    eta, eta_dot = random_states(20, seed=1)
    enc = Encoder(7)
    for i in range(20):
        frame = enc.odometry(1.0, eta[i], eta_dot[i])
        fast = Decoder().decode(frame)[0]
        mav = mavlink2.MAVLink(None)
        slow = Decoder()._one(mav.parse_buffer(frame)[0])
        assert fast == slow
        assert fast.sysid == 7 and fast.seq == i


def test_frames_are_real_mavlink2():
    frame = Encoder(3).odometry(0.5, np.zeros(6), np.zeros(6))
    assert frame[0] == 0xFD  # MAVLink 2 magic
    msg = mavlink2.MAVLink(None).parse_buffer(frame)[0]
    assert msg.get_type() == "ODOMETRY" and msg.frame_id == mavlink2.MAV_FRAME_LOCAL_NED
    assert msg.child_frame_id == mavlink2.MAV_FRAME_BODY_FRD and msg.get_srcSystem() == 3
    hb = mavlink2.MAVLink(None).parse_buffer(Encoder(3).heartbeat())[0]
    assert hb.type == mavlink2.MAV_TYPE_SUBMARINE
    assert isinstance(Decoder().decode(Encoder(3).heartbeat())[0], Heartbeat)


def _raw_odometry(sysid, x=1.0, q=(1.0, 0.0, 0.0, 0.0), vx=0.0, frame_id=mavlink2.MAV_FRAME_LOCAL_NED):
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return mav.odometry_encode(
        0,
        frame_id,
        mavlink2.MAV_FRAME_BODY_FRD,
        x,
        0,
        0,
        list(q),
        vx,
        0,
        0,
        0,
        0,
        0,
        [math.nan] + [0] * 20,
        [math.nan] + [0] * 20,
    ).pack(mav)


@pytest.mark.parametrize(
    "frame,reason",
    [
        (lambda: _raw_odometry(2, x=math.nan), "non_finite"),
        (lambda: _raw_odometry(2, vx=math.inf), "non_finite"),
        (lambda: _raw_odometry(2, q=(0.5, 0.0, 0.0, 0.0)), "bad_quaternion"),
        (lambda: _raw_odometry(2, frame_id=mavlink2.MAV_FRAME_GLOBAL), "wrong_frame"),
        (lambda: _raw_odometry(2)[:30] + b"\xff" + _raw_odometry(2)[31:], "bad_frame"),
    ],
)
def test_bad_frames_are_rejected_with_a_reason(frame, reason):
    out = Decoder().decode(frame())
    assert [o.reason for o in out] == [reason] and all(isinstance(o, Rejected) for o in out)


def test_a_frame_cut_short_is_counted_as_truncated_and_never_completed_by_the_next_payload():
    """An incomplete frame is one ``truncated``; what follows in another payload (another key, another
    source) is judged on its own: a frame split in two is never assembled."""
    assert [r.reason for r in Decoder().decode(b"\xfd\x05garbage")] == ["truncated"]
    frame = Encoder(2).odometry(0.0, np.zeros(6), np.zeros(6))
    dec = Decoder()
    first, second = dec.decode(frame[:100]), dec.decode(frame[100:])
    assert [r.reason for r in first] == ["truncated"] and not any(isinstance(r, Heard) for r in second)
    node = _node()
    assert node.receive_batch([frame[:100], frame[100:]], [2, 3]) == [] and node.rx_n.sum() == 0
    assert node.rejected["truncated"] == 1


def test_garbage_never_crashes_a_receiver_and_never_becomes_a_state():
    node = _node()
    data = bytes(range(256)) * 4  # every byte value, start bytes of both MAVLink versions included
    assert node.receive_batch([data, data[:7], b"", data[::-1]], [2, 2, 2, 2], keep=True) == []
    assert node.rx_n.sum() == 0 and node.rejected  # counted, not admitted


def test_ground_station_messages_put_the_vehicle_on_the_map():
    from vehicle.codec import GeoOrigin

    enc = Encoder(4, origin=GeoOrigin(lat_deg=36.0, lon_deg=120.0, alt_m=0.0))
    eta = np.array([1113.2, 0.0, 25.0, 0.1, -0.2, math.radians(90)])  # ~0.01 deg north, 25 m deep
    eta_dot = np.array([1.0, -0.5, 0.2, 0.0, 0.0, 0.0])
    msgs = [mavlink2.MAVLink(None).parse_buffer(f)[0] for f in enc.ground_station(2.5, eta, eta_dot)]
    att, lpos, gpos = msgs
    assert att.get_type() == "ATTITUDE" and att.roll == pytest.approx(0.1) and att.time_boot_ms == 2500
    assert lpos.get_type() == "LOCAL_POSITION_NED" and lpos.z == pytest.approx(25.0)
    assert gpos.lat / 1e7 == pytest.approx(36.01, abs=1e-4) and gpos.lon / 1e7 == pytest.approx(120.0)
    assert gpos.relative_alt == -25000 and gpos.hdg == 9000 and gpos.vx == 100


def _node(vid=1, n=3):
    from swarm_emu.scenario import initial_states, load_scenario
    from swarm_emu.scenario.vehicles import node_config
    from tests.conftest import SCENARIOS
    from vehicle.node import Node

    sc = load_scenario(SCENARIOS / "line-five.yaml")
    eta0, eta_dot0 = initial_states(sc)
    return Node(node_config(sc, vid), eta0[vid - 1], eta_dot0[vid - 1])


@pytest.mark.parametrize(
    "frame,reason",
    [
        (lambda: _raw_odometry(2, x=math.nan), "non_finite"),
        (lambda: _raw_odometry(2, vx=math.inf), "non_finite"),
        (lambda: _raw_odometry(2, q=(0.5, 0.0, 0.0, 0.0)), "bad_quaternion"),
        (lambda: _raw_odometry(2, q=(math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0)), "bad_quaternion"),  # pitch 90 deg
        (lambda: _raw_odometry(2, frame_id=mavlink2.MAV_FRAME_GLOBAL), "wrong_frame"),
        (lambda: _raw_odometry(2)[:30] + b"\xff" + _raw_odometry(2)[31:], "bad_frame"),
        (lambda: Encoder(2).heartbeat()[:12] + b"\xaa" + Encoder(2).heartbeat()[13:], "bad_frame"),
    ],
)
def test_compiled_decoder_rejects_what_pymavlink_rejects(frame, reason):
    f = frame()
    assert [o.reason for o in Decoder().decode_other(f)] == [reason]  # pymavlink's parser
    node = _node()
    assert node.receive_batch([f], [2], keep=True) == []  # the compiled path
    assert node.rejected == {reason: 1} and node.rx_n.sum() == 0


def test_truncated_payload_decodes_as_pymavlink_does():
    # MAVLink 2 drops trailing zero bytes: with quality, estimator_type and reset_counter 0 the payload
    # ends at child_frame_id, three bytes short; the missing bytes read as zero
    mav = mavlink2.MAVLink(None, srcSystem=4, srcComponent=1)
    frame = mav.odometry_encode(
        123456,
        mavlink2.MAV_FRAME_LOCAL_NED,
        mavlink2.MAV_FRAME_BODY_FRD,
        1.5,
        -2.0,
        3.0,
        [1.0, 0.0, 0.0, 0.0],
        0.1,
        0.2,
        0.3,
        0.01,
        0.02,
        0.03,
        [math.nan] + [0] * 20,
        [math.nan] + [0] * 20,
        0,
        0,
        0,
    ).pack(mav)
    assert frame[1] < mavlink2.MAVLink_odometry_message.unpacker.size
    fast = Decoder().decode(frame)[0]
    slow = Decoder()._one(mavlink2.MAVLink(None).parse_buffer(frame)[0])
    assert isinstance(fast, Heard) and fast == slow


def test_encoder_frames_are_byte_for_byte_pymavlink():
    from vehicle.kernels import to_wire_k

    eta, eta_dot = random_states(10, seed=4)
    enc = Encoder(9)
    ref = mavlink2.MAVLink(None, srcSystem=9, srcComponent=1)
    for i in range(10):
        v = to_wire_k(eta[i : i + 1], eta_dot[i : i + 1])[0].tolist()
        want = ref.odometry_encode(
            int(round(0.02 * i * 1e6)),
            mavlink2.MAV_FRAME_LOCAL_NED,
            mavlink2.MAV_FRAME_BODY_FRD,
            v[0],
            v[1],
            v[2],
            v[3:7],
            *v[7:13],
            [math.nan] + [0.0] * 20,
            [math.nan] + [0.0] * 20,
            0,
            mavlink2.MAV_ESTIMATOR_TYPE_NAIVE,
            100,
        ).pack(ref)
        ref.seq = (ref.seq + 1) % 256
        assert enc.odometry(0.02 * i, eta[i], eta_dot[i]) == want


def test_compiled_packer_equals_pymavlinks_through_sequence_wrap():
    eta, eta_dot = random_states(300, seed=6)
    a, b = Encoder(250), Encoder(250)
    for i in range(300):  # past seq 255
        t = 1e-6 * int(np.random.default_rng(i).integers(0, 2**40))
        assert a.odometry(t, eta[i], eta_dot[i]) == b.odometry_pymavlink(t, eta[i], eta_dot[i])
        if i % 7 == 0:  # heartbeats (through pymavlink) share the sequence
            assert a.heartbeat() == b.heartbeat()


def test_ground_station_frames_are_pymavlinks_and_share_the_sequence():
    eta, eta_dot = random_states(100, seed=8)
    eta[:, 2] = np.linspace(-50, 20, 100)  # below and above the origin's altitude
    eta_dot[:, :3] *= 400  # past the int16 cm/s range of GLOBAL_POSITION_INT: clamped alike
    a, b = Encoder(17), Encoder(17)
    dec = mavlink2.MAVLink(None)
    dec.robust_parsing = True
    for i in range(100):  # 300 frames and 100 ODOMETRY: the sequence wraps
        t = 0.25 * i + 1e-3 * i
        got = a.ground_station(t, eta[i], eta_dot[i])
        assert got == b.ground_station_pymavlink(t, eta[i], eta_dot[i]), i
        assert [dec.parse_char(f).get_type() for f in got] == ["ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"]
        assert a.odometry(t, eta[i], eta_dot[i]) == b.odometry_pymavlink(t, eta[i], eta_dot[i])


def test_crc_kernel_is_mavlinks_x25():
    from pymavlink.generator.mavcrc import x25crc

    from vehicle.framing import _crc_x25

    rng = np.random.default_rng(5)
    for n in [0, 1, 2, 7, 8, 9, 15, 16, 17, 241, 280]:
        data = rng.integers(0, 256, n).astype(np.uint8)
        assert _crc_x25(data, 0, n, 0xFFFF) == x25crc(bytes(data)).crc


@pytest.mark.parametrize("value", [1e30, -1e30, 1e300, math.nan, math.inf, -math.inf, 3e38, 2.2e9])
def test_a_runaway_state_is_saturated_in_telemetry_counted_and_never_ends_the_vehicle(value):
    """A state no field can carry (a gain of 1e30 once made it) gives frames still, each field at its range."""
    enc = Encoder(5)
    rng = np.random.default_rng(0)
    for _ in range(20):
        eta = np.where(rng.random(6) < 0.5, value, rng.normal(size=6))
        frames = enc.ground_station(1.0, eta, eta * 2)
        assert [f[10:-2] for f in frames] == [f[10:-2] for f in enc.ground_station_pymavlink(1.0, eta, eta * 2)]
        msgs = [m for f in frames for m in mavlink2.MAVLink(None).parse_buffer(f)]
        assert [m.get_type() for m in msgs] == ["ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"]
        gpi = msgs[2]
        assert -(2**31) <= gpi.lat < 2**31 and -(2**31) <= gpi.alt < 2**31 and 0 <= gpi.hdg < 36000
    assert enc.saturated > 0
    calm = Encoder(6)
    calm.ground_station(1.0, np.ones(6), np.ones(6))
    assert calm.saturated == 0

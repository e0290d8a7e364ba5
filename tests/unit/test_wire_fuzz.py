"""The compiled MAVLink decoder against pymavlink's parser, on valid frames bit-flipped, truncated and
padded (hypothesis); signed frames are decoded alike, MAVLink 1 frames fall through to pymavlink.

The compiled path (``vehicle.framing.odometry_k``, through ``Decoder.decode_batch``) either decides a
frame (ODOMETRY accepted, HEARTBEAT, or rejected with a reason) or hands it to pymavlink (OTHER).
Whenever it decides, pymavlink must agree: it never accepts what pymavlink rejects, accepts the same
fields, and rejects for the same reason.
"""

import math

import numpy as np
from hypothesis import (  # noqa: E402
    HealthCheck,
    given,
    settings,
    strategies as st,  # noqa: E402
)
from pymavlink.dialects.v10 import common as mavlink1
from pymavlink.dialects.v20 import common as mavlink2

from vehicle import framing
from vehicle.codec import REASONS, Decoder, Encoder, Heard, Heartbeat, Rejected

# examples per property: the profile's (tests/conftest.py: 100 in the unit loop, 400 in CI)
SETTINGS = settings(deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


def _valid_frames() -> list[bytes]:
    rng = np.random.default_rng(8)
    enc = Encoder(3)
    frames = [enc.heartbeat()]
    for i in range(6):
        eta = np.r_[rng.uniform(-100, 100, 3), rng.uniform(-1, 1, 3)]
        frames.append(enc.odometry(0.02 * i, eta, rng.normal(size=6)))
    return frames


VALID = _valid_frames()


def compiled(frame: bytes) -> tuple[int, object]:
    """The compiled path's decision: (code, Heard | Heartbeat | None)."""
    code, sysid, seq, tus, fields = Decoder().decode_batch([frame])
    c = int(code[0])
    if c == framing.OK:
        return c, Heard(int(sysid[0]), int(seq[0]), int(tus[0]), tuple(fields[0].tolist()), len(frame))
    if c == framing.HEARTBEAT:
        return c, Heartbeat(int(sysid[0]), len(frame))
    return c, None


def reference(frame: bytes) -> list:
    return Decoder().decode_other(frame)  # a fresh parser: nothing carried over from another frame


def agree(frame: bytes) -> None:
    code, item = compiled(frame)
    ref = reference(frame)
    if code == framing.OTHER:
        return  # not decided here: pymavlink's answer is the answer
    if code in (framing.OK, framing.HEARTBEAT):
        assert ref == [item], (frame.hex(), ref, item)
        return
    assert not any(isinstance(r, (Heard, Heartbeat)) for r in ref), (frame.hex(), code, ref)
    reasons = [r.reason for r in ref if isinstance(r, Rejected)]
    assert reasons == [REASONS[code]], (frame.hex(), code, reasons)


@SETTINGS
@given(st.sampled_from(VALID), st.lists(st.integers(0, 8 * 300 - 1), min_size=1, max_size=3))
def test_bit_flips_are_decided_as_pymavlink_decides_them(frame, bits):
    b = bytearray(frame)
    for bit in bits:
        if bit // 8 < len(b):
            b[bit // 8] ^= 1 << (bit % 8)
    agree(bytes(b))


@SETTINGS
@given(st.sampled_from(VALID), st.data())
def test_truncated_frames_are_never_accepted(frame, data):
    cut = data.draw(st.integers(0, len(frame) - 1))
    short = frame[:cut]
    agree(short)
    code, _ = compiled(short)
    assert code not in (framing.OK, framing.HEARTBEAT)  # a frame missing its CRC is never a state


@SETTINGS
@given(st.sampled_from(VALID), st.binary(min_size=1, max_size=40))
def test_frames_with_trailing_bytes_are_decided_as_pymavlink_decides_them(frame, tail):
    agree(frame + tail)


@SETTINGS
@given(st.binary(min_size=0, max_size=300))
def test_random_bytes_are_never_a_state(data):
    agree(data)
    assert compiled(data)[0] != framing.OK


def test_the_unmutated_frames_are_accepted_by_both():
    for f in VALID:
        code, item = compiled(f)
        assert code in (framing.OK, framing.HEARTBEAT) and reference(f) == [item]


def test_signed_frames_are_decoded_as_pymavlink_decodes_them():
    """A signed frame takes the compiled path too (its signature is vehicle.signing's to check first)."""
    mav = mavlink2.MAVLink(None, srcSystem=4, srcComponent=1)
    mav.signing.secret_key = bytes(range(32))
    mav.signing.link_id = 1
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = 1
    f = mav.odometry_encode(
        20000,
        mavlink2.MAV_FRAME_LOCAL_NED,
        mavlink2.MAV_FRAME_BODY_FRD,
        1.0,
        2.0,
        3.0,
        [1.0, 0.0, 0.0, 0.0],
        0.1,
        0.2,
        0.3,
        0.0,
        0.0,
        0.0,
        [math.nan] + [0] * 20,
        [math.nan] + [0] * 20,
        0,
        0,
        0,
    ).pack(mav)
    assert f[2] & 0x01  # the signed flag
    code, item = compiled(f)
    assert code == framing.OK
    (h,) = reference(f)
    assert isinstance(h, Heard) and h.sysid == 4 and h.time_usec == 20000 and h.fields[:3] == (1.0, 2.0, 3.0)
    assert item == h
    cut = f[:-1]  # a signed frame one byte short is no frame of the fast path
    assert compiled(cut)[0] == framing.OTHER


def test_mavlink1_frames_fall_through_to_pymavlink():
    mav = mavlink1.MAVLink(None, srcSystem=6, srcComponent=1)
    f = mav.heartbeat_encode(mavlink1.MAV_TYPE_SUBMARINE, mavlink1.MAV_AUTOPILOT_GENERIC, 0, 0, 0).pack(mav)
    assert f[0] == 0xFE  # MAVLink 1 magic
    assert compiled(f)[0] == framing.OTHER
    assert reference(f) == [Heartbeat(6, len(f))]


def _with_crc(frame: bytearray) -> bytes:
    """A MAVLink 2 frame with its CRC made right again for what its bytes now say."""
    from pymavlink.generator.mavcrc import x25crc

    n = frame[1]
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    extra = mavlink2.mavlink_map[msgid].crc_extra if msgid in mavlink2.mavlink_map else 0
    crc = x25crc(bytes(frame[1 : 10 + n]))
    crc.accumulate(bytes([extra]))
    frame[10 + n : 12 + n] = crc.crc.to_bytes(2, "little")
    return bytes(frame[: 12 + n])


_SPECIAL = [b"\x00\x00\xc0\x7f", b"\x00\x00\x80\x7f", b"\x00\x00\x80\xff", b"\xff\xff\x7f\x7f"]  # NaN, +-inf, max


def _edit(b: bytearray, pos: int, value: int, field: int | None, special: int) -> None:
    """One byte set, or (field given) one of the 13 state floats set to NaN, inf or the largest float32."""
    if field is not None:
        at = 10 + 8 + 4 * field  # after the header and time_usec
        b[at : at + 4] = _SPECIAL[special]
    elif pos < 10 + b[1]:
        b[pos] = value


EDITS = st.lists(
    st.tuples(
        st.integers(10, 240), st.integers(0, 255), st.none() | st.integers(0, 12), st.integers(0, len(_SPECIAL) - 1)
    ),
    min_size=1,
    max_size=4,
)


@SETTINGS
@given(st.sampled_from(VALID[1:]), EDITS)
def test_payload_changes_with_a_valid_crc_are_decided_as_pymavlink_decides_them(frame, edits):
    """Garbage fields behind a good CRC: the field checks (finite, frames, quaternion) are exercised."""
    b = bytearray(frame)
    for e in edits:
        _edit(b, *e)
    agree(_with_crc(b))


def test_the_crc_fixing_strategy_reaches_every_decision():
    import collections

    rng = np.random.default_rng(1)
    seen = collections.Counter()
    for _ in range(3000):
        b = bytearray(VALID[1 + rng.integers(len(VALID) - 1)])
        for _ in range(rng.integers(1, 3)):
            field = int(rng.integers(13)) if rng.random() < 0.2 else None
            _edit(b, int(rng.integers(10, 10 + b[1])), int(rng.integers(256)), field, int(rng.integers(4)))
        seen[compiled(_with_crc(b))[0]] += 1
    for code in (framing.OK, framing.NON_FINITE, framing.WRONG_FRAME, framing.BAD_QUATERNION):
        assert seen[code] > 0, seen


def test_a_stamp_past_int64_is_from_the_future_for_both_decoders():
    """Found by the payload strategy: time_usec is a uint64; 2^63 us and more read as negative in int64."""
    mav = mavlink2.MAVLink(None, srcSystem=2, srcComponent=1)
    f = mav.odometry_encode(
        (1 << 63) + 5,
        mavlink2.MAV_FRAME_LOCAL_NED,
        mavlink2.MAV_FRAME_BODY_FRD,
        1.0,
        2.0,
        3.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        [math.nan] + [0] * 20,
        [math.nan] + [0] * 20,
        0,
        0,
        0,
    ).pack(mav)
    assert compiled(f)[0] == framing.FROM_FUTURE
    assert [r.reason for r in reference(f)] == ["from_future"]

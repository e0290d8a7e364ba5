"""MAVLink 2 message signing (vehicle.signing): what pymavlink accepts, what the Verifier refuses and why,
and the pymavlink pitfalls it does not share."""

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from vehicle.codec import Encoder
from vehicle.consensus import Gains
from vehicle.dynamics import Limits
from vehicle.node import Node, NodeConfig
from vehicle.signing import Signer, Verifier, signing_timestamp

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


class Clock:
    def __init__(self, t=1.8e9):
        self.t = t

    def __call__(self):
        return self.t


def odometry(sysid=2, t_s=0.5):
    return Encoder(sysid).odometry(t_s, np.array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3]), np.zeros(6))


def pymavlink_receiver(key, now_ts):
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    mav.signing.secret_key = key
    mav.signing.timestamp = now_ts
    return mav


def test_pymavlink_accepts_what_the_signer_signs():
    clock = Clock()
    s = Signer(KEY, link_id=7, clock=clock)
    for frame in (odometry(), Encoder(2).heartbeat()):
        signed = s.sign(frame)
        assert (
            signed[2] & 1 and len(signed) == len(frame) + 13 and signed[len(frame)] == 7
        )  # the link id, first of the 13
        mav = pymavlink_receiver(KEY, signing_timestamp(clock.t) - 10)
        (msg,) = mav.parse_buffer(signed)
        assert msg.get_type() != "BAD_DATA" and msg.get_signed() and msg.get_link_id() == 7
        # and with the wrong key pymavlink refuses it
        assert mav_refuses(OTHER_KEY, signed, clock)


def mav_refuses(key, frame, clock):
    mav = pymavlink_receiver(key, signing_timestamp(clock.t) - 10)
    msgs = mav.parse_buffer(frame) or []
    return all(m.get_type() == "BAD_DATA" for m in msgs)


def test_each_attack_is_refused_with_its_reason():
    clock = Clock()
    s, v = Signer(KEY, clock=clock), Verifier(KEY, clock=clock)
    good = s.sign(odometry())
    assert v.check(good) is None
    assert v.check(good) == "replayed"  # the same frame again
    assert v.check(odometry()) == "unsigned"
    assert v.check(Signer(OTHER_KEY, clock=clock).sign(odometry())) == "bad_signature"  # forged
    corrupt = bytearray(s.sign(odometry()))
    corrupt[20] ^= 0x40
    assert v.check(bytes(corrupt)) == "bad_signature"
    assert v.check(s.sign(odometry())[:-1]) == "bad_signature"  # cut short
    stale = Signer(KEY, link_id=9, clock=Clock(clock.t - 120)).sign(odometry())  # two minutes old, a new stream
    assert v.check(stale) == "timestamp_window"
    ahead = Signer(KEY, link_id=4, clock=Clock(clock.t + 3600)).sign(odometry())  # a key holder's clock an hour ahead
    assert v.check(ahead) == "timestamp_window"
    assert v.check(s.sign(odometry())) is None  # and the real sender goes on


def test_unsigned_frames_pass_only_when_not_required():
    clock = Clock()
    v = Verifier(KEY, require=False, clock=clock)
    assert v.check(odometry()) is None
    assert v.check(Signer(OTHER_KEY, clock=clock).sign(odometry())) == "bad_signature"  # signed: checked all the same


def test_a_forged_huge_timestamp_jams_pymavlink_but_not_the_verifier():
    """pymavlink records a stream's timestamp before it checks the signature: one forged frame stamped far
    ahead makes every real frame of that stream look old.  The Verifier checks the signature first."""
    clock = Clock()
    real = Signer(KEY, link_id=0, clock=clock)
    first = real.sign(odometry())
    forged = bytearray(real.sign(odometry()))
    n = len(forged)
    forged[n - 12 : n - 6] = (signing_timestamp(clock.t) + 10**12).to_bytes(6, "little")  # signature now wrong
    later = real.sign(odometry())

    mav = pymavlink_receiver(KEY, signing_timestamp(clock.t) - 10)
    assert mav.parse_buffer(first)[0].get_type() == "ODOMETRY"
    assert mav.parse_buffer(bytes(forged))[0].get_type() == "BAD_DATA"
    assert mav.parse_buffer(later)[0].get_type() == "BAD_DATA"  # the real sender is silenced: the pitfall

    v = Verifier(KEY, clock=clock)
    assert v.check(first) is None
    assert v.check(bytes(forged)) == "bad_signature"
    assert v.check(later) is None


def test_timestamps_are_checked_across_links():
    """One Verifier serves every link of a vehicle: a frame taken off one link and replayed onto another
    (UDP, then Zenoh) is refused; a sender's new link may not start behind what it sent on another."""
    clock = Clock()
    v = Verifier(KEY, clock=clock)
    s0 = Signer(KEY, link_id=0, clock=clock)
    f = s0.sign(odometry())
    assert v.check(f) is None  # as it came over UDP
    assert v.check(f) == "replayed"  # the same bytes, as they came over Zenoh
    behind = Signer(KEY, link_id=1, clock=Clock(clock.t - 5)).sign(odometry())  # link 1 starts 5 s behind link 0
    assert v.check(behind) == "replayed"
    near = Signer(KEY, link_id=2, clock=Clock(clock.t - 0.5)).sign(odometry())  # within the links' skew
    assert v.check(near) is None


def test_pymavlink_with_no_key_accepts_garbage_signatures():
    """The pitfall that makes a Verifier exist only with a key: pymavlink with no key takes any signature."""
    clock = Clock()
    forged = Signer(OTHER_KEY, clock=clock).sign(odometry())
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    assert mav.parse_buffer(forged)[0].get_type() == "ODOMETRY"
    assert Verifier(KEY, clock=clock).check(forged) == "bad_signature"


@pytest.fixture
def node_pair():
    cfg = NodeConfig(
        vid=1,
        h_s=0.02,
        steps=100,
        offsets_m={1: (0, 0, 0), 2: (5, 0, 0)},
        gains=Gains(1.0, 1.0, 0.3, 0.3),
        limits=Limits(),
        stale_s=1.0,
    )
    return cfg


def test_a_node_with_a_verifier_takes_only_signed_frames_and_counts_the_rest(node_pair):
    clock = Clock()
    me = Node(node_pair, np.zeros(6), np.zeros(6), verifier=Verifier(KEY, clock=clock))
    s = Signer(KEY, link_id=2, clock=clock)
    enc = Encoder(2)
    eta = np.array([1.0, 2.0, 3.0, 0.0, 0.0, 0.0])
    good = [s.sign(enc.odometry(0.0, eta, np.zeros(6)))]
    bad = [
        enc.odometry(0.0, eta, np.zeros(6)),
        Signer(OTHER_KEY, clock=clock).sign(enc.odometry(0.0, eta, np.zeros(6))),
        good[0],
    ]
    heard = me.receive_batch(good + bad, [2] * 4, keep=True)
    assert len(heard) == 1 and heard[0].sysid == 2 and heard[0].position == (1.0, 2.0, 3.0)
    assert me.rejected == {"unsigned": 1, "bad_signature": 1, "replayed": 1}

"""MAVLink frames out of a byte stream (link/stream.py): split anywhere, merged, with noise between,
every real frame comes out once and in order, as pymavlink's own parser finds them."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st

from link.stream import FrameStream
from vehicle.codec import Encoder


def _frames(n: int, seed: int) -> list[bytes]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        enc = Encoder(1 + k % 7)
        if k % 3 == 2:
            out.append(enc.heartbeat(mavlink1=bool(k % 2)))
        else:
            out.append(enc.odometry(0.02 * k, rng.normal(size=6), rng.normal(size=6)))
    return out


def _feed(stream: FrameStream, data: bytes, cuts: list[int]) -> list[bytes]:
    got, last = [], 0
    for c in sorted(set(min(c, len(data)) for c in cuts)) + [len(data)]:
        got += stream.feed(data[last:c])
        last = c
    return got


@settings(deadline=None)  # (examples: the profile's, tests/conftest.py)
@given(
    n=st.integers(1, 12),
    seed=st.integers(0, 10_000),
    noise=st.lists(st.binary(max_size=40), min_size=13, max_size=13),
    cuts=st.lists(st.integers(0, 4000), max_size=30),
)
def test_every_frame_comes_out_once_in_order_whatever_the_reads_and_the_noise(n, seed, noise, cuts):
    frames = _frames(n, seed)
    data = b"".join(noise[k] + f for k, f in enumerate(frames)) + noise[-1]
    s = FrameStream()
    got = _feed(s, data, cuts)
    assert got == frames
    assert s.frames == n
    assert s.noise_bytes + s.pending == sum(map(len, noise[:n])) + len(noise[-1])


@settings(deadline=None)
@given(
    n=st.integers(1, 10), seed=st.integers(0, 10_000), noise=st.lists(st.binary(max_size=30), min_size=11, max_size=11)
)
def test_it_finds_every_frame_pymavlink_parses_from_the_same_bytes_and_those_a_false_start_hid_from_it(n, seed, noise):
    from pymavlink.dialects.v20 import common as mavlink2

    frames = _frames(n, seed)
    data = b"".join(noise[k] + f for k, f in enumerate(frames))
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    # (pymavlink hands on a message id it does not know, uncheckable, as UNKNOWN_<id>: a stream cannot tell
    # such a "frame" from noise, so it is not one here)
    theirs = [
        bytes(m.get_msgbuf())
        for m in (mav.parse_buffer(data) or [])
        if m.get_type() != "BAD_DATA" and not m.get_type().startswith("UNKNOWN")
    ]
    ours = FrameStream().feed(data)
    assert ours == frames
    it = iter(ours)
    assert all(any(t == o for o in it) for t in theirs), "pymavlink's frames, in order, are among ours"
    if not any(b in (0xFD, 0xFE) for chunk in noise for b in chunk):
        assert theirs == ours, "with no false start in the noise, the same frames"


def test_a_frame_hidden_behind_a_false_start_is_still_found_and_the_false_start_counted():
    (f,) = _frames(1, 3)
    fake = bytes([0xFD, 200, 0, 0, 0, 1, 1, 0x4B, 0x01, 0x00])  # claims 212 bytes: swallows the real frame
    s = FrameStream()
    assert s.feed(fake + f + bytes(300)) == [f]
    assert s.bad_frames == 1 and s.noise_bytes == len(fake) + 300


def test_a_signed_frame_is_handed_on_whole_and_a_corrupted_one_is_not():
    import os

    from vehicle.signing import Signer

    (f,) = _frames(1, 5)
    signed = Signer(os.urandom(32), link_id=1).sign(f)
    assert len(signed) == len(f) + 13
    s = FrameStream()
    assert s.feed(signed[:100]) == [] and s.feed(signed[100:] + f) == [signed, f]
    bad = bytearray(f)
    bad[20] ^= 0xFF
    assert s.feed(bytes(bad)) == [] and s.bad_frames == 1

"""A byte stream's send side held to its line (link/pacing.py): throughput, drops, ArduPilot's back-off."""

from __future__ import annotations

import pytest

from link.pacing import SLOWDOWN_MAX_MS, Pacer, bytes_per_s, load_line

FRAME = bytes(245)  # an ODOMETRY frame's length


def _run(p: Pacer, seconds: float, offer_hz: float, step_s: float = 0.001) -> list[float]:
    """Offer a frame every 1/offer_hz s and poll every step_s; the send times."""
    sent, t, next_offer = [], 0.0, 0.0
    while t < seconds:
        if t >= next_offer:
            p.offer(FRAME, t)
            next_offer += 1.0 / offer_hz
        sent += [t for _ in p.due(t)]
        t += step_s
    return sent


def test_a_57600_baud_line_carries_what_its_bytes_allow_and_the_rest_is_dropped_and_counted():
    p = Pacer(bytes_per_s(57600), queue_frames=4)
    sent = _run(p, 10.0, 50.0)
    capacity = 5760 / 245 * 10  # frames in 10 s
    assert capacity - 2 <= len(sent) <= capacity + 1
    bytes_by = [(t, 245 * (k + 1)) for k, t in enumerate(sent)]
    assert all(b <= 5760 * t + 2 * 245 for t, b in bytes_by), "never more on the line than it carried (+ a buffer)"
    c = p.counts
    assert 500 <= c.offered <= 501 and c.sent == len(sent) and c.offered == c.sent + c.dropped + p.queued
    assert c.bytes_sent == 245 * len(sent)


def test_a_send_rate_of_its_own_is_kept_under_the_line_s():
    p = Pacer(bytes_per_s(115200), queue_frames=2, tx_rate_hz=10.0)
    sent = _run(p, 10.0, 50.0)
    assert 99 <= len(sent) <= 101
    assert p.counts.dropped == p.counts.offered - len(sent) - p.queued


def test_a_full_queue_drops_its_oldest_frame():
    p = Pacer(100.0, queue_frames=2)
    for k in range(5):
        p.offer(bytes([k]) * 10, 0.0)
    assert p.due(0.0) == [bytes([3]) * 10] and p.counts.dropped == 3
    assert p.due(0.05) == [] and p.due(0.1) == [bytes([4]) * 10]


def test_radio_status_backs_off_and_recovers_as_ardupilot_does():
    p = Pacer(bytes_per_s(57600))
    for _ in range(40):
        p.on_radio_status(10)
    assert p.slowdown_ms == 2040, "+60 a report while under 2 s: the last step passes it, as in ArduPilot"
    p.on_radio_status(30)
    assert p.slowdown_ms == 2040
    p.slowdown_ms = 100
    p.on_radio_status(30)
    assert p.slowdown_ms == 120
    p.on_radio_status(60)
    assert p.slowdown_ms == 120, "between 50 and 90: unchanged"
    p.on_radio_status(99)
    assert p.slowdown_ms == 100, "> 95 but not over 200 ms: the > 90 branch, -20"
    p.slowdown_ms = 1000
    p.on_radio_status(99)
    assert p.slowdown_ms == 960
    p.slowdown_ms = 10
    p.on_radio_status(92)
    assert p.slowdown_ms == 0
    assert p.counts.radio_status == 46 and p.counts.slowdown_max_ms == 2040 and SLOWDOWN_MAX_MS == 2000


def test_a_slowed_line_sends_less():
    fast, slow = Pacer(bytes_per_s(57600)), Pacer(bytes_per_s(57600))
    slow.slowdown_ms = 200
    assert len(_run(slow, 5.0, 50.0)) < len(_run(fast, 5.0, 50.0)) / 3


def test_the_load_line_says_when_the_swarm_offers_more_than_the_line_carries():
    line = load_line(7, 50.0, 245, bytes_per_s(57600))
    assert "85,750 B/s" in line and "5,760 B/s" in line and "14.9x" in line and "3.4 frames a second" in line
    assert load_line(1, 10.0, 245, bytes_per_s(57600), shared=False) is None
    assert load_line(7, 50.0, 245, bytes_per_s(57600), tx_rate_hz=0.5) is None


@pytest.mark.parametrize(
    "kw", [{"bytes_per_s": 0}, {"bytes_per_s": 10, "queue_frames": 0}, {"bytes_per_s": 10, "tx_rate_hz": -1}]
)
def test_bad_settings_are_refused(kw):
    with pytest.raises(ValueError):
        Pacer(**kw)

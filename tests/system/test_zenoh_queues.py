"""What a Zenoh session is sent once it is done reading, and what one full receiver costs the others.

Real sessions on a real router on loopback, multicast scouting off.
"""

import time

import zenoh

from link.endpoint import free_port
from link.transport import Keys
from link.zenoh_transport import ZenohTransport, open_router

KEYS = Keys("queues")


def _until(cond, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def test_a_closed_run_queue_is_no_longer_routed_to():
    """``subscribe_run`` then ``close``: the router stops routing the run's samples to the session (the
    publisher sees no subscriber left), though the session is still open, as a lockstep vehicle's is
    while it writes its files after its last step."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    vehicle = other = None
    try:
        vehicle, other = ZenohTransport(connect=endpoint), ZenohTransport(connect=endpoint)
        queue = vehicle.subscribe_run(KEYS)
        status = other.prepare(KEYS.status(2))
        assert _until(lambda: status.matching_status.matching), "the run queue never matched"
        other.put(KEYS.status(2), b"ready")
        got: list = []
        assert _until(lambda: bool(got.extend(queue.poll()) or got))
        assert got == [(KEYS.status(2), b"ready")]  # (over Zenoh the run queue holds the run's every key)
        queue.close()
        assert _until(lambda: not status.matching_status.matching), "still routed to after close"
        queue.close()  # (twice is no error)
    finally:
        for t in (vehicle, other):
            if t is not None:
                t.close()
        router.close()


def test_the_clock_is_put_droppable_and_everything_else_blocking():
    """The orchestrator's clock (repeated every second) may be dropped at a receiver whose queue stays
    full; under BLOCK one put to forty waits for the slowest, up to 5 s for one about to exit."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    try:
        t = ZenohTransport(session=router, droppable=frozenset({KEYS.clock}))
        assert t.prepare(KEYS.clock).congestion_control == zenoh.CongestionControl.DROP
        assert t.prepare(KEYS.control).congestion_control == zenoh.CongestionControl.BLOCK
        assert t.prepare(KEYS.frames(1)).congestion_control == zenoh.CongestionControl.BLOCK
        t.close()
    finally:
        router.close()


def test_declared_keys_are_declared_once_and_their_samples_still_reach_a_wildcard_queue(monkeypatch):
    """``declare_keys`` (each key once, at most MAX_DECLARED_KEYS, nothing once closed): a sample put on
    a declared key, by a publisher that declared it too, still reaches a subscription on a wildcard."""
    import link.zenoh_transport as zt

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    vehicle = other = None
    try:
        vehicle, other = ZenohTransport(connect=endpoint), ZenohTransport(connect=endpoint)
        queue = vehicle.subscribe_polled(KEYS.all_frames)
        vehicle.declare_keys([KEYS.frames(v) for v in (1, 2, 2, 3)])
        assert sorted(vehicle._declared) == [KEYS.frames(v) for v in (1, 2, 3)]
        monkeypatch.setattr(zt, "MAX_DECLARED_KEYS", 4)
        vehicle.declare_keys([KEYS.frames(v) for v in (4, 5, 6)])
        assert len(vehicle._declared) == 4  # (the cap: a flood of new keys declares no more)
        pub = other.prepare(KEYS.frames(2))
        assert _until(lambda: pub.matching_status.matching), "the wildcard queue never matched"
        got: list = []
        for i in range(3):
            other.put(KEYS.frames(2), b"f%d" % i)
        assert _until(lambda: bool(got.extend(queue.poll())) or len(got) >= 3)
        assert got == [(KEYS.frames(2), b"f%d" % i) for i in range(3)]
        vehicle.close()
        vehicle.declare_keys([KEYS.frames(9)])  # (after close: nothing, no error)
        assert KEYS.frames(9) not in vehicle._declared
    finally:
        for t in (vehicle, other):
            if t is not None:
                t.close()
        router.close()

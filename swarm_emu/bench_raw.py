"""The ceiling for ``bench up``: the same message pattern over bare zenoh-python.

``python -m swarm_emu.bench_raw ENDPOINT RUN ID N RATE_HZ DURATION_S``: one
client that publishes a 245-byte payload (an ODOMETRY frame's size) at
RATE_HZ on absolute deadlines and counts what it hears from the others; prints
one JSON line (received, latency p50/p99 in ms, CPU s, max RSS MB).
"""

from __future__ import annotations

import json
import resource
import struct
import sys
import time

import os

import numpy as np

EXPRESS = os.environ.get("SWARM_EMU_EXPRESS", "0") == "1"  # batching, as the transport does


def main(argv: list[str]) -> int:
    endpoint, run, vid, rate_hz, duration_s = argv[0], argv[1], int(argv[2]), float(argv[4]), float(argv[5])
    import zenoh

    from link.zenoh_transport import zenoh_config

    lat: list[float] = []
    count = [0]

    def on(sample):
        data = sample.payload.to_bytes()
        (sent,) = struct.unpack_from("<d", data)
        lat.append(time.time() - sent)
        count[0] += 1

    with zenoh.open(zenoh_config("client", connect=[endpoint])) as s:
        s.declare_subscriber(f"bench/{run}/*", on, allowed_origin=zenoh.Locality.REMOTE)
        pub = s.declare_publisher(f"bench/{run}/{vid}", congestion_control=zenoh.CongestionControl.BLOCK, express=EXPRESS)
        start = float(sys.stdin.readline())  # a common wall-clock origin from the driver
        origin = time.monotonic() + (start - time.time())
        pad = bytes(237)
        k = 0
        while k * (1 / rate_hz) < duration_s:
            dt = origin + k / rate_hz - time.monotonic()
            if dt > 0:
                time.sleep(dt)
            pub.put(struct.pack("<d", time.time()) + pad)
            k += 1
        time.sleep(0.5)
    own = lat
    ru = resource.getrusage(resource.RUSAGE_SELF)
    print(json.dumps({"id": vid, "sent": k, "received": count[0], "lat_p50_ms": 1e3 * float(np.percentile(own, 50)) if own else None,
                      "lat_p99_ms": 1e3 * float(np.percentile(own, 99)) if own else None,
                      "cpu_s": ru.ru_utime + ru.ru_stime, "maxrss_mb": ru.ru_maxrss / 1024}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""The ceiling for ``bench up``: the same message patterns over bare zenoh-python.

``python -m swarm_emu.bench.raw ENDPOINT RUN ID N RATE_HZ DURATION_S``: one
client that publishes a 245-byte payload (an ODOMETRY frame's size) at
RATE_HZ on absolute deadlines and counts what it hears from the others; prints
one JSON line (received, latency p50/p99 in ms, CPU s, max RSS MB).

``python -m swarm_emu.bench.raw lockstep N STEPS``: lockstep's pattern, placed
and threaded as ``up`` does it (a router in this process, N pinned clients):
each client publishes its step-k payload and waits for the N - 1 others' before
step k + 1; prints one JSON line (rounds per second).
"""

from __future__ import annotations

import json
import os
import resource
import struct
import subprocess
import sys
import time

import numpy as np

EXPRESS = os.environ.get("SWARM_EMU_EXPRESS", "0") == "1"  # batching, as the transport does


def main(argv: list[str]) -> int:
    from swarm_emu.up.procinfo import peak_rss_mb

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
        pub = s.declare_publisher(
            f"bench/{run}/{vid}", congestion_control=zenoh.CongestionControl.BLOCK, express=EXPRESS
        )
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
    print(
        json.dumps(
            {
                "id": vid,
                "sent": k,
                "received": count[0],
                "lat_p50_ms": 1e3 * float(np.percentile(own, 50)) if own else None,
                "lat_p99_ms": 1e3 * float(np.percentile(own, 99)) if own else None,
                "cpu_s": ru.ru_utime + ru.ru_stime,
                "maxrss_mb": peak_rss_mb(),
            }
        )
    )
    return 0


def lockstep_client(endpoint: str, vid: int, n: int, steps: int) -> int:
    import zenoh

    from link.zenoh_transport import zenoh_config

    with zenoh.open(zenoh_config("client", connect=[endpoint])) as s:
        pub = s.declare_publisher(f"bench/ls/{vid}", congestion_control=zenoh.CongestionControl.BLOCK)
        sub = s.declare_subscriber(
            "bench/ls/*", zenoh.handlers.FifoChannel(10_000), allowed_origin=zenoh.Locality.REMOTE
        )
        print("ready", flush=True)
        sys.stdin.readline()  # go
        pad = bytes(241)
        have: dict[int, int] = {}
        t0 = time.monotonic()
        for k in range(steps):
            pub.put(struct.pack("<i", k) + pad)
            while have.get(k, 0) < n - 1:
                (kk,) = struct.unpack_from("<i", sub.recv().payload.to_bytes())
                have[kk] = have.get(kk, 0) + 1
            del have[k]
        loop_s = time.monotonic() - t0
        time.sleep(0.3)  # the last frames reach the slower ones
    print(json.dumps({"id": vid, "loop_s": loop_s}), flush=True)
    return 0


def lockstep(n: int, steps: int) -> int:
    """Router here (Zenoh on one thread, as ``up`` runs lockstep), n clients pinned as ``up`` pins them."""
    from link.zenoh_transport import open_router
    from swarm_emu.up.orchestrator import free_port
    from swarm_emu.up.placement import Environ, PinnedSelf, pin, plan, zenoh_runtime_env

    placement = plan(list(range(1, n + 1)), embedded_router=True)
    env = zenoh_runtime_env(True, placement is not None)  # (lockstep's choice)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with PinnedSelf(placement.router_cpu if placement else None) as me, Environ(env):
        router = open_router(endpoint)
        me.again()
        procs = []
        try:
            for vid in range(1, n + 1):
                p = subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "swarm_emu.bench.raw",
                        "lockstep-client",
                        endpoint,
                        str(vid),
                        str(n),
                        str(steps),
                    ],
                    stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE,
                    text=True,
                    env=dict(os.environ, **env),
                )
                if placement:
                    pin(p.pid, placement.vehicle_cpus[vid])
                procs.append(p)
            for p in procs:
                assert p.stdin is not None and p.stdout is not None  # (PIPE)
                p.stdout.readline()
            time.sleep(1.0)  # every subscription known to the router
            for p in procs:
                assert p.stdin is not None  # (PIPE)
                p.stdin.write("go\n")
                p.stdin.flush()
            loops = [json.loads(p.communicate(timeout=300)[0].strip().splitlines()[-1])["loop_s"] for p in procs]
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
            router.close()
    print(json.dumps({"n": n, "steps": steps, "loop_s": max(loops), "rounds_per_s": steps / max(loops)}))
    return 0


if __name__ == "__main__":
    if sys.argv[1:2] == ["lockstep"]:
        sys.exit(lockstep(int(sys.argv[2]), int(sys.argv[3])))
    if sys.argv[1:2] == ["lockstep-client"]:
        sys.exit(lockstep_client(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])))
    sys.exit(main(sys.argv[1:]))

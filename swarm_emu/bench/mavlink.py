"""``swarm-emu bench up --transport mavlink``: the `up` benchmark over both transports side by side, signing's
cost, the ground station's books, and the codec per frame against pymavlink's generic parser.

    realtime    N = 7 and 40 at 50 Hz (every vehicle in range of every other), over Zenoh and over
                MAVLink/UDP, unsigned; over MAVLink/UDP signed as well: deadline misses, state age
                p50/p99, CPU per vehicle while running, and the frames a ground-station socket on the
                GCS port received against those the vehicles say they sent it
    codec       encode and decode, microseconds per ODOMETRY frame, unsigned and signed: the compiled
                packer and decoder (a batch of 40, as a vehicle takes a poll) against pymavlink's
                encoder and generic parser (``parse_buffer``)

    view        a real ground station's view (swarm_emu.bench.gcs_view): MAVProxy on the GCS port at 7 and 40
                vehicles, the loss it reports, its CPU, the vehicles' misses with it and without it

Figures only; nothing passes or fails (targets: 40 x 50 Hz over UDP under 1% misses and state age
p99 under 2 periods; the ground station loses nothing; signing adds at most 20% to a vehicle's CPU).
"""

from __future__ import annotations

import socket
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from swarm_emu.bench.figures import figure
from swarm_emu.scenario import parse_scenario
from swarm_emu.scenario.keyfile import write_key
from swarm_emu.up.orchestrator import run_up

__all__ = ["bench_mavlink"]


def _scenario(
    n: int, rate_hz: float, duration_s: float, transport: str, gcs_port: int, key: str | None, fanout: str = "multicast"
):
    return parse_scenario(
        {
            "name": f"mav{n}x{int(rate_hz)}",
            "seed": n,
            "duration_s": duration_s,
            "rate_hz": rate_hz,
            "clock": "realtime",
            "vehicles": {"count": n, "initial": {"box_m": [[-20, -20, 0], [20, 20, 20]], "speed_mps": 0.5}},
            "formation": {"shape": "grid", "unit_m": 5},
            "link": {"range_m": 1000},
            "transport": transport,
            "mavlink": {"gcs": f"udpout:127.0.0.1:{gcs_port}", "fanout": fanout},
            **({"signing": {"key_file": key}} if key else {}),
        }
    )


class _GcsCounter:
    """A socket on the GCS port that counts what arrives, per sysid."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.by_sysid: Counter = Counter()
        self.stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop:
            try:
                data, _ = self.sock.recvfrom(65535)
            except OSError:
                continue
            if len(data) >= 10 and data[0] == 0xFD:
                self.by_sysid[data[5]] += 1

    def close(self) -> int:
        time.sleep(0.5)
        self.stop = True
        self.thread.join()
        self.sock.close()
        return sum(self.by_sysid.values())


def _realtime(quick: bool, tmp: Path) -> list[dict[str, Any]]:
    key = str(write_key(tmp / "bench.key"))
    sizes = (7,) if quick else (7, 40)
    duration = 5.0 if quick else 10.0
    rows = []
    for n in sizes:
        for transport, fanout, signed in (
            ("zenoh", "", False),
            ("mavlink", "unicast", False),
            ("mavlink", "multicast", False),
            ("mavlink", "multicast", True),
        ):
            gcs = _GcsCounter()
            sc = _scenario(n, 50.0, duration, transport, gcs.port, key if signed else None, fanout or "multicast")
            s = run_up(
                sc,
                out=tmp / f"{transport}{fanout}{n}{'s' if signed else ''}",
                quiet=True,
                plots=False,
                ready_timeout_s=120,
            )
            got = gcs.close()
            det = s["vehicles_detail"]
            cpu = 100 * float(np.mean([(d["loop_cpu_s"] or 0) / (d["loop_s"] or 1) for d in det]))
            row = {
                "n": n,
                "rate_hz": 50.0,
                "transport": transport,
                "fanout": fanout or None,
                "signed": signed,
                "deadline_miss_rate": s["deadline_miss_rate"],
                "state_age_p50_ms": s["state_age_p50_ms"],
                "state_age_p99_ms": s["state_age_p99_ms"],
                "cpu_pct_per_vehicle": cpu,
                "gcs_sent": s["ground_station"]["frames_sent"],
                "gcs_received": got,
                "frames_rejected": s["frames_rejected"],
                "startup_s": s["startup_s"],
            }
            rows.append(row)
            what = f"{transport} {fanout}{' signed' if signed else ''}"
            print(
                f"  realtime N = {n:3d} at 50 Hz over {what:25s}: misses "
                f"{100 * row['deadline_miss_rate']:5.2f}%  state age p50 {figure(row['state_age_p50_ms'])} ms p99 "
                f"{figure(row['state_age_p99_ms'])} ms (period 20 ms)  CPU {cpu:.1f}%/vehicle  ground station "
                f"{got}/{row['gcs_sent']} frames received/sent",
                flush=True,
            )
    for n in sizes:
        plain = next(r for r in rows if r["n"] == n and r["fanout"] == "multicast" and not r["signed"])
        with_signing = next(r for r in rows if r["n"] == n and r["fanout"] == "multicast" and r["signed"])
        extra = 100 * (with_signing["cpu_pct_per_vehicle"] / plain["cpu_pct_per_vehicle"] - 1)
        with_signing["signing_cpu_extra_pct"] = extra
        print(f"  signing at N = {n}: {extra:+.1f}% CPU per vehicle (target at most +20%)", flush=True)
    return rows


def _per_frame_us(fn, reps: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t0) / reps * 1e6


def _codec(quick: bool) -> dict[str, float]:
    from pymavlink.dialects.v20 import common as mavlink2

    from vehicle.codec import Decoder, Encoder
    from vehicle.signing import Signer, Verifier

    reps = 200 if quick else 2000
    key = bytes(range(32))
    eta, eta_dot = np.array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3]), np.array([0.5, 0.1, 0.0, 0.0, 0.0, 0.01])
    enc = Encoder(3)
    signer = Signer(key, link_id=3)
    frames = [Encoder(v % 250 + 1).odometry(0.02 * v, eta, eta_dot) for v in range(40)]
    signed = [Signer(key, link_id=i).sign(f) for i, f in enumerate(frames)]
    dec = Decoder()

    def verify_and_decode():
        Verifier(key).check_batch(signed)  # a fresh one each time: the same frames are not replays
        dec.decode_batch(signed)

    def pymavlink_parse(batch, mav):
        mav.buf, mav.buf_index = bytearray(), 0
        for f in batch:
            mav.parse_buffer(f)

    plain_mav = mavlink2.MAVLink(None)
    signed_mav = mavlink2.MAVLink(None)
    signed_mav.signing.secret_key = key

    def parse_signed():
        signed_mav.signing.stream_timestamps.clear()  # (else every repetition is a replay to it)
        pymavlink_parse(signed, signed_mav)

    out = {
        "encode_us": _per_frame_us(lambda: enc.odometry(0.5, eta, eta_dot), reps),
        "encode_signed_us": _per_frame_us(lambda: signer.sign(enc.odometry(0.5, eta, eta_dot)), reps),
        "encode_pymavlink_us": _per_frame_us(lambda: enc.odometry_pymavlink(0.5, eta, eta_dot), reps),
        "decode_us": _per_frame_us(lambda: dec.decode_batch(frames), reps // 10) / 40,
        "decode_signed_us": _per_frame_us(verify_and_decode, reps // 10) / 40,
        "decode_pymavlink_us": _per_frame_us(lambda: pymavlink_parse(frames, plain_mav), reps // 10) / 40,
        "decode_signed_pymavlink_us": _per_frame_us(parse_signed, reps // 10) / 40,
    }
    print(
        f"  codec per ODOMETRY frame: encode {out['encode_us']:.2f} us (signed {out['encode_signed_us']:.2f}, "
        f"pymavlink {out['encode_pymavlink_us']:.2f}); decode in a batch of 40 {out['decode_us']:.2f} us (signed, "
        f"signature checked {out['decode_signed_us']:.2f}), pymavlink parse_buffer {out['decode_pymavlink_us']:.2f} "
        f"us (signed {out['decode_signed_pymavlink_us']:.2f})",
        flush=True,
    )
    return out


def bench_mavlink(quick: bool = False) -> dict[str, Any]:
    codec = _codec(quick)
    with tempfile.TemporaryDirectory() as tmp:
        rows = _realtime(quick, Path(tmp))
    from swarm_emu.bench.gcs_view import bench_gcs_view

    return {"codec": codec, "realtime": rows, "ground_station_view": bench_gcs_view(quick)}

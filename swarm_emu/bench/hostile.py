"""``swarm-emu bench hostile``: seven vehicles at 50 Hz in real time, each run under one attack.

The experiment lets the attacker in on purpose (``--allow-publish */mavlink``: with the default access
an outsider's puts never reach a vehicle), and a real zenoh-python client, with the run's own external
credentials, sends:

    none        nothing (the baseline)
    flood       20 kHz of 64-byte random payloads on vehicle 3's key
    big         five 1 MB payloads (the router drops them: over its message size)
    future      ODOMETRY of sysid 3 on its key, stamped with the wall clock in us, at 50 Hz
    truncated   valid ODOMETRY frames cut short at random, at 1 kHz

Printed per attack: deadline misses, state-age p99, the vehicles' peak RSS against the baseline, what
was sent, and the share of the attack counted by the vehicles by reason (each attack frame reaches all
seven; those that decode as vehicle 3's are judged by the six others).  A share over 100% means the
attack also cost legitimate frames: a flood on vehicle 3's key empties vehicle 3's budget, so its own
frames are dropped with the flood (that is the budget's price: the others keep their deadlines).
Then the ground-station rows (``swarm_emu.bench.hostile_gcs``): MAVLink floods at vehicle 3's UDP port.
Figures, not pass/fail.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from swarm_emu.bench.figures import figure
from swarm_emu.scenario import shipped

__all__ = ["bench_hostile", "ATTACKS", "pymavlink_odometry"]

RECEIVERS = 7
# frames that decode as sysid 3's reach vehicle 3 as its own, and it ignores them (a vehicle never hears
# itself): six vehicles judge them
JUDGES = {"future": 6}
ATTACK_REASONS = ("flood", "oversize", "from_future", "truncated", "bad_frame", "duplicate_or_old", "sysid_mismatch")


def pymavlink_odometry(sysid: int, time_usec: int) -> bytes:
    """A well-formed ODOMETRY frame from ``sysid``, built by pymavlink (not by our codec): what an outside
    sender puts on a vehicle's key."""
    from pymavlink.dialects.v20 import common as mavlink2

    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return mav.odometry_encode(
        time_usec,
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
        [0.0] * 21,
        [0.0] * 21,
    ).pack(mav)


def _paced(put: Callable[[], None], rate_hz: float, seconds: float, stop: threading.Event) -> int:
    """put() at rate_hz for seconds, in bursts every 10 ms; returns how many were sent."""
    sent, t0 = 0, time.monotonic()
    while not stop.is_set() and (now := time.monotonic() - t0) < seconds:
        due = int(now * rate_hz) - sent
        for _ in range(max(0, due)):
            put()
            sent += 1
        time.sleep(0.01)
    return sent


def _flood(s, key: str, seconds: float, stop: threading.Event) -> int:
    rng = np.random.default_rng(1)
    blobs = [rng.integers(0, 256, 64, dtype=np.uint8).tobytes() for _ in range(256)]
    i = [0]

    def put():
        s.put(key, blobs[i[0] & 255])
        i[0] += 1

    return _paced(put, 20_000, seconds, stop)


def _big(s, key: str, seconds: float, stop: threading.Event) -> int:
    blob = bytes(1 << 20)
    for _ in range(5):
        s.put(key, blob)
        time.sleep(0.2)
    return 5


def _future(s, key: str, seconds: float, stop: threading.Event) -> int:
    return _paced(lambda: s.put(key, pymavlink_odometry(3, int(time.time() * 1e6))), 50, seconds, stop)


def _truncated(s, key: str, seconds: float, stop: threading.Event) -> int:
    rng = np.random.default_rng(2)
    frame = pymavlink_odometry(3, 0)
    return _paced(lambda: s.put(key, frame[: int(rng.integers(1, len(frame)))]), 1000, seconds, stop)


ATTACKS: dict[str, Callable | None] = {
    "none": None,
    "flood": _flood,
    "big": _big,
    "future": _future,
    "truncated": _truncated,
}


def wait_started(proc: subprocess.Popen, out: Path, what: str, timeout_s: float = 60.0) -> None:
    """Until the `up` in ``proc`` has written run_start to ``out``; RuntimeError if it exits or times out first."""
    deadline = time.monotonic() + timeout_s
    while not (out / "events.jsonl").exists() or '"run_start"' not in (out / "events.jsonl").read_text():
        if proc.poll() is not None or time.monotonic() > deadline:
            err = proc.stderr.read().decode() if proc.stderr is not None else ""
            raise RuntimeError(f"{what} did not start: {err[-500:]}")
        time.sleep(0.05)


def _run(name: str, attack: Callable | None, tmp: Path, duration_s: float, attack_s: float) -> dict[str, Any]:
    import zenoh

    from swarm_emu.up.orchestrator import free_port

    out = tmp / name
    port = free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "swarm_emu",
            "up",
            str(shipped("seven.yaml")),
            "--out",
            str(out),
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--duration-s",
            str(duration_s),
            "-q",
            "--no-plots",
            "--allow-publish",
            "*/mavlink",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    wait_started(proc, out, f"the run under attack {name}")
    sent = 0
    if attack is not None:
        with zenoh.open(zenoh.Config.from_file(str(out / "private" / "zenoh-external.json5"))) as s:
            time.sleep(1.0)  # into the run
            sent = attack(s, "swarm/seven/3/mavlink", attack_s, threading.Event())
    proc.wait(timeout=120)
    sm = json.loads((out / "summary.json").read_text())
    rej = sm.get("frames_rejected") or {}
    counted = {k: rej[k] for k in ATTACK_REASONS if rej.get(k)}
    det = sm["vehicles_detail"]
    return {
        "attack": name,
        "sent": sent,
        "deadline_miss_rate": sm.get("deadline_miss_rate"),
        "state_age_p99_ms": sm.get("state_age_p99_ms"),
        "rss_mb": float(np.mean([d["maxrss_mb"] or 0 for d in det])),
        "queue_dropped": sum(d.get("queue_dropped") or 0 for d in det),
        "counted": counted,
        "counted_share": (sum(counted.values()) / (JUDGES.get(name, RECEIVERS) * sent)) if sent else None,
        "unfinished": sm.get("unfinished", []),
        "books_balanced": sm["link_accounting"]["balanced"],
    }


def bench_hostile(quick: bool = False) -> list[dict[str, Any]]:
    duration_s, attack_s = (6.0, 3.0) if quick else (12.0, 8.0)
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="swarm-emu-hostile-") as tmp:
        for name, attack in ATTACKS.items():
            r = _run(name, attack, Path(tmp), duration_s, attack_s)
            base = rows[0]["rss_mb"] if rows else r["rss_mb"]
            r["rss_growth_mb"] = r["rss_mb"] - base
            rows.append(r)
            share = "-" if r["counted_share"] is None else f"{100 * r['counted_share']:.1f}%"
            print(
                f"  {name:9s}: misses {100 * (r['deadline_miss_rate'] or 0):5.2f}%  state age p99 "
                f"{figure(r['state_age_p99_ms'])} ms  RSS {r['rss_mb']:.0f} MB/vehicle ({r['rss_growth_mb']:+.1f})  "
                f"sent {r['sent']}  counted {share} {r['counted'] or ''}  queue drops {r['queue_dropped']}"
                f"{'  UNFINISHED ' + '; '.join(r['unfinished']) if r['unfinished'] else ''}",
                flush=True,
            )
    return rows

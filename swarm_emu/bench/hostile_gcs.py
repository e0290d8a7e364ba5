"""``swarm-emu bench hostile``'s ground-station rows: seven vehicles at 50 Hz in real time while one
local client floods vehicle 3's MAVLink port, as an ordinary UDP sender with no HEARTBEAT.

    inject      MAV_CMD_INJECT_FAILURE (MOTOR off and OK, in turn) at 3 kHz
    param_list  PARAM_REQUEST_LIST at 1 kHz (each would be 13 PARAM_VALUE out)
    param_set   PARAM_SET FORM_A at 1 kHz, a new value each time

each for ATTACK_S, unsigned (the default run: the port is read only) and signed with the run's key
(a client that holds the key: its changes are taken, within the per-source budget).  Printed per row:
the attacked vehicle's deadline misses and lateness p99, RSS per vehicle, the run folder's size against
the baseline's (target: at most + 1 MB), and what the vehicle counted of what was sent (answered,
refused, over budget).  Figures, not pass/fail.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from swarm_emu.scenario import shipped

__all__ = ["bench_hostile_gcs", "GCS_ATTACKS"]

VICTIM = 3


def _builders() -> dict[str, tuple[float, Callable[[Any, int], Any]]]:
    from pymavlink.dialects.v20 import common as mavlink2

    def inject(mav, i):
        return mav.command_long_encode(
            VICTIM,
            1,
            mavlink2.MAV_CMD_INJECT_FAILURE,
            0,
            mavlink2.FAILURE_UNIT_SYSTEM_MOTOR,
            mavlink2.FAILURE_TYPE_OFF if i % 2 == 0 else mavlink2.FAILURE_TYPE_OK,
            0,
            0,
            0,
            0,
            0,
        )

    def param_list(mav, i):
        return mav.param_request_list_encode(VICTIM, 1)

    def param_set(mav, i):
        return mav.param_set_encode(VICTIM, 1, b"FORM_A", 1.0 + (i % 100) / 1000, mavlink2.MAV_PARAM_TYPE_REAL32)

    return {"inject": (3000.0, inject), "param_list": (1000.0, param_list), "param_set": (1000.0, param_set)}


GCS_ATTACKS = ("none", "inject", "param_list", "param_set")


def _free_udp() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _folder_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def _run(name: str, tmp: Path, key: Path | None, duration_s: float, attack_s: float) -> dict[str, Any]:
    from pymavlink.dialects.v20 import common as mavlink2

    from swarm_emu.bench.hostile import _paced, wait_started  # (the same pacing and start as the Zenoh attacks)
    from vehicle.signing import Signer

    out = tmp / f"gcs-{name}-{'signed' if key else 'unsigned'}"
    args = [
        sys.executable,
        "-m",
        "swarm_emu",
        "up",
        str(shipped("seven.yaml")),
        "--out",
        str(out),
        "--duration-s",
        str(duration_s),
        "-q",
        "--no-plots",
        "--gcs",
        f"udpout:127.0.0.1:{_free_udp()}",
    ]
    if key is not None:
        args += ["--signing-key", str(key)]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    wait_started(proc, out, f"the run under {name}")
    sent = 0
    if name != "none":
        ep = json.loads((out / "endpoints.json").read_text())["mavlink"]
        host, port = ep["vehicles"][str(VICTIM)].rsplit(":", 1)
        rate_hz, build = _builders()[name]
        mav = mavlink2.MAVLink(None, srcSystem=200, srcComponent=190)
        signer = Signer(bytes.fromhex(key.read_text().strip()), link_id=9) if key is not None else None
        count = [0]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:

            def put():
                frame = build(mav, count[0]).pack(mav)
                count[0] += 1
                try:
                    s.sendto(signer.sign(frame) if signer else frame, (host, int(port)))
                except OSError:
                    pass

            time.sleep(1.0)
            sent = _paced(put, rate_hz, attack_s, threading.Event())
    proc.wait(timeout=120)
    sm = json.loads((out / "summary.json").read_text())
    det = {d["id"]: d for d in sm["vehicles_detail"]}
    v = det[VICTIM]
    ground = v.get("ground") or {}
    rej = v.get("rejected") or {}
    return {
        "attack": name,
        "signed": key is not None,
        "sent": sent,
        "victim_miss_rate": (v["misses"] or 0) / max(1, v["steps"] or 1),
        "victim_lateness_p99_ms": v.get("lateness_p99_ms"),
        "rss_mb": float(np.mean([d["maxrss_mb"] or 0 for d in det.values()])),
        "folder_bytes": _folder_bytes(out),
        "counted": {
            "received": ground.get("received", 0),
            "answered": ground.get("answered", 0),
            "control_refused": ground.get("control_refused", 0),
            "flood": rej.get("flood", 0),
            "unsigned": rej.get("unsigned", 0),
            "socket_queue_dropped": (v.get("udp") or {}).get("side_dropped", 0),
        },
        "events": sum(1 for _ in (out / "events.jsonl").open()),
        "replay": sm.get("replay"),
        "replay_error": sm.get("replay_error"),
    }


def bench_hostile_gcs(quick: bool = False) -> list[dict[str, Any]]:
    from swarm_emu.scenario.keyfile import write_key

    duration_s, attack_s = (6.0, 3.0) if quick else (14.0, 10.0)
    rows = []
    with tempfile.TemporaryDirectory(prefix="swarm-emu-hostile-gcs-") as tmp:
        key = write_key(Path(tmp) / "run.key")
        for signed in (False, True):
            base = None
            for name in GCS_ATTACKS:
                r = _run(name, Path(tmp), key if signed else None, duration_s, attack_s)
                base = r["folder_bytes"] if base is None else base
                r["folder_growth_mb"] = (r["folder_bytes"] - base) / 1e6
                rows.append(r)
                c = r["counted"]
                print(
                    f"  gcs {name:10s} {'signed  ' if signed else 'unsigned'}: vehicle {VICTIM} misses "
                    f"{100 * r['victim_miss_rate']:5.2f}%  lateness p99 {r['victim_lateness_p99_ms']} ms  RSS "
                    f"{r['rss_mb']:.0f} MB/vehicle  folder {r['folder_growth_mb']:+.2f} MB  sent {r['sent']}  "
                    f"counted: received {c['received']}, answered {c['answered']}, refused {c['control_refused']}"
                    f", over budget {c['flood']}, queue drops {c['socket_queue_dropped']}  replay {r['replay'] or r['replay_error'] or '-'}",
                    flush=True,
                )
    return rows

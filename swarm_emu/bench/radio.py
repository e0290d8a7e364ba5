"""``swarm-emu bench radio``: swarms on serial telemetry radios, through ``swarm-emu radio``.

    7 and 20 vehicles at 50 Hz, real time, each on its own pty at 57,600 and 115,200 baud, joined by one
    shared radio channel (one talker at a time, as a SiK network) reporting RADIO_STATUS, with a link of
    20 ms + N(0, 2 ms) and no loss past the air: every vehicle offers 50 states a second, far more than
    its line carries.  Per case: the frames a second each vehicle gets out (against what its baud
    carries), the share dropped at the sender's queue, the RADIO_STATUS back-off, the radios' buffer
    overflows, the delay measured from outside (p50 / p99) against the model's 20 ms plus the air time,
    the delivered share, the vehicles' deadline misses, and the radio process's CPU.  Then 7 at 57,600
    with each radio its own air (``--channel pairs``): the delay with no one to wait for.

Figures only; nothing passes or fails.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

from swarm_emu.up.orchestrator import run_up

__all__ = ["bench_radio"]

FRAME_BYTES = 245  # an ODOMETRY frame


def _files(tmp: Path, n: int, baud: int, duration_s: float) -> tuple[Path, Path, Path]:
    ports = tmp / f"ports-{n}-{baud}"
    ports.mkdir()
    common = {
        "seed": n,
        "duration_s": duration_s,
        "rate_hz": 50.0,
        "vehicles": {"count": n, "initial": {"box_m": [[-20, -20, 0], [20, 20, 20]], "speed_mps": 0.5}},
        "formation": {"shape": "grid", "unit_m": 5},
    }
    run = {
        "name": f"radio{n}-{baud}",
        **common,
        "clock": "realtime",
        "transport": "mavlink",
        "mavlink": {"gcs": "none", "swarm_link": {"endpoint": f"serial:{ports}/{{id}}:{baud}"}},
        "link": {"range_m": 1000, "external": {"swarm_link": True}},
    }
    model = {
        "name": f"radiomodel{n}",
        **common,
        "link": {"range_m": 1000, "delay": {"base_ms": 20.0, "jitter_ms": 2.0, "distribution": "normal"}},
    }
    a, b = tmp / f"run{n}-{baud}.yaml", tmp / f"model{n}-{baud}.yaml"
    a.write_text(yaml.safe_dump(run))
    b.write_text(yaml.safe_dump(model))
    return a, b, ports


def _case(tmp: Path, n: int, baud: int, duration_s: float, channel: str = "shared") -> dict[str, Any]:
    from swarm_emu.scenario import load_scenario

    os.sync()
    time.sleep(2.0)
    base = tmp / channel
    base.mkdir(exist_ok=True)
    run, model, ports = _files(base, n, baud, duration_s)
    radio = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "swarm_emu",
            "radio",
            str(run),
            "--model",
            str(model),
            "--channel",
            channel,
            "--radio-status",
            "--quiet",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        give_up = time.monotonic() + 30
        while not (ports / "endpoints.json").exists() and time.monotonic() < give_up and radio.poll() is None:
            time.sleep(0.05)
        t0 = time.monotonic()
        s = run_up(load_scenario(run), out=tmp / f"out{n}-{baud}-{channel}", quiet=True, plots=False, force=True)
        wall = time.monotonic() - t0
    finally:
        radio.terminate()
        out, err = radio.communicate(timeout=30)
    r = json.loads(out or "{}")
    line, st = s["swarm_link"], s["stack"]
    line_hz = baud / 10 / FRAME_BYTES
    return {
        "n": n,
        "baud": baud,
        "channel": channel,
        "line_hz": line_hz,
        "sent_hz_per_vehicle": line["sent_hz_per_vehicle"],
        "dropped_share": line["dropped_share"],
        "slowdown_max_ms": line["slowdown_max_ms"],
        "radio_status": line["radio_status"],
        "overflow": sum(p["overflow"] for p in r.get("ports", {}).values()),
        "air_share": r.get("air_s", 0.0) / wall / (n if channel == "pairs" else 1),  # (pairs: per radio)
        "delay_p50_ms": st["delay_p50_ms"],
        "delay_p99_ms": st["delay_p99_ms"],
        "model_ms": 20.0 + FRAME_BYTES * 10 / baud * 1e3,
        "delivered_share": st["delivery_ratio"],
        "miss_rate": s["deadline_miss_rate"],
        "radio_cpu_share": r.get("cpu_s", 0.0) / wall,
        "converged": s["converged"],
    }


def bench_radio(quick: bool = False) -> dict[str, Any]:
    rows = []
    duration_s = 8.0 if quick else 20.0
    cases = (
        [(7, 57600, "shared")]
        if quick
        else [
            (7, 57600, "shared"),
            (7, 115200, "shared"),
            (20, 57600, "shared"),
            (20, 115200, "shared"),
            (7, 57600, "pairs"),
        ]
    )
    with tempfile.TemporaryDirectory(prefix="swarm-emu-bench-radio-") as tmp:
        for n, baud, channel in cases:
            c = _case(Path(tmp), n, baud, duration_s, channel)
            rows.append(c)

            def f(x, d=1):
                return "-" if x is None else f"{x:.{d}f}"

            print(
                f"  {n} x 50 Hz on {baud:,}-baud radios ({channel} channel, RADIO_STATUS): each vehicle gets "
                f"{c['sent_hz_per_vehicle']:.1f} frames/s out (its line carries {c['line_hz']:.1f} ODOMETRY and a "
                "HEARTBEAT), "
                f"{100 * c['dropped_share']:.0f}% dropped at the sender, back-off up to {c['slowdown_max_ms']} ms, "
                f"{c['overflow']} radio overflows, air {100 * c['air_share']:.0f}% busy; delay p50 "
                f"{f(c['delay_p50_ms'])} / p99 {f(c['delay_p99_ms'])} ms (model + air time {c['model_ms']:.1f} ms), "
                f"{100 * (c['delivered_share'] or 0):.1f}% delivered; misses {100 * c['miss_rate']:.2f}%; radio CPU "
                f"{100 * c['radio_cpu_share']:.1f}% of a core; converged {c['converged']}",
                flush=True,
            )
    return {"cases": rows}

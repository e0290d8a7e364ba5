"""``swarm-emu bench mavlink``'s ground station's view: a real-time swarm at 50 Hz with MAVProxy listening
on its ground-station port, against the same swarm with nobody listening, in turn.

    N = 7 and 40 (quick: 7), 20 s each (quick: 8 s): the loss MAVProxy's ``link`` reports, the vehicles
    it detected, its CPU share over the run, and the vehicles' deadline misses with it and without it.

MAVProxy is the interop extra's (``pip install 'swarm-emu[interop]'``); without it the rows say so.
Figures, not pass/fail (target: under 5% loss reported, and no more misses with MAVProxy than without
beyond the machine's own noise).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import yaml

__all__ = ["bench_gcs_view"]


def _mavproxy() -> list[str] | None:
    exe = Path(sys.executable).parent / "mavproxy.py"
    if exe.exists():
        return [sys.executable, str(exe)]
    found = shutil.which("mavproxy.py")
    return [found] if found else None


def _free_udp() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cpu_s(pid: int) -> float:
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def _scenario(tmp: Path, n: int, duration_s: float) -> Path:
    data = {
        "name": f"view{n}",
        "seed": n,
        "duration_s": duration_s,
        "rate_hz": 50,
        "clock": "realtime",
        "vehicles": {"count": n, "initial": {"box_m": [[-20, -20, 0], [20, 20, 20]], "speed_mps": 0.5}},
        "formation": {"shape": "grid", "unit_m": 5},
        "link": {"range_m": 1000},
    }
    p = tmp / f"view{n}.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def _run(tmp: Path, n: int, duration_s: float, with_mavproxy: bool, mavproxy: list[str]) -> dict[str, Any]:
    import pty

    port = _free_udp()
    out = tmp / f"view{n}-{'mavproxy' if with_mavproxy else 'alone'}-{time.monotonic_ns()}"
    mp, master = None, -1
    if with_mavproxy:  # (started first: it is listening when the vehicles begin)
        master, slave = pty.openpty()
        mp = subprocess.Popen(
            [
                *mavproxy,
                f"--master=udpin:127.0.0.1:{port}",
                "--mav20",
                "--default-modules=link,param,wp,mode,misc",
                "--state-basedir",
                str(tmp),
            ],
            stdin=slave,
            stdout=slave,
            stderr=slave,
            cwd=tmp,
            start_new_session=True,
        )
        os.close(slave)
    chunks: list[str] = []

    def drain() -> None:  # blocks in read: no periodic wake-ups (a parent polling 20 times a second was
        while True:  # measured to cost a 40-vehicle swarm a third of its deadlines on 2 cores)
            try:
                data = os.read(master, 65536)
            except OSError:
                return
            if not data:
                return
            chunks.append(data.decode(errors="replace"))

    reader = threading.Thread(target=drain, daemon=True) if mp else None
    ask = threading.Timer(duration_s * 0.8, lambda: os.write(master, b"link\n")) if mp else None
    try:
        if reader is not None and ask is not None:
            reader.start()
            ask.start()
        cpu0 = _cpu_s(mp.pid) if mp else 0.0
        t0 = time.monotonic()
        up = subprocess.run(
            [
                sys.executable,
                "-m",
                "swarm_emu",
                "up",
                str(_scenario(tmp, n, duration_s)),
                "--gcs",
                f"udpout:127.0.0.1:{port}",
                "--out",
                str(out),
                "-q",
                "--no-plots",
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        if not (out / "summary.json").exists():
            raise RuntimeError(f"the run of {n} vehicles failed: {up.stderr.decode()[-500:]}")
        cpu = (_cpu_s(mp.pid) - cpu0) / max(1e-9, time.monotonic() - t0) if mp else None
        time.sleep(0.5 if mp else 0)  # (the link line printed)
    finally:
        if ask is not None:
            ask.cancel()
        if mp is not None:
            try:
                os.killpg(mp.pid, signal.SIGTERM)
                mp.wait(timeout=10)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                os.killpg(mp.pid, signal.SIGKILL)
                mp.wait()
            os.close(master)
    text = "".join(chunks)
    sm = json.loads((out / "summary.json").read_text())
    loss = re.findall(r"(\d+(?:\.\d+)?)% loss", text)
    return {
        "n": n,
        "mavproxy": with_mavproxy,
        "deadline_miss_rate": sm.get("deadline_miss_rate"),
        "mavproxy_loss_pct": float(loss[-1]) if loss else None,
        "detected": len(set(re.findall(r"Detected vehicle (\d+):1", text))) if mp else None,
        "mavproxy_cpu_share": cpu,
    }


def bench_gcs_view(quick: bool = False) -> list[dict[str, Any]]:
    mavproxy = _mavproxy()
    if mavproxy is None:
        print("  ground station's view: MAVProxy is not installed (pip install 'swarm-emu[interop]'): skipped")
        return []
    rows = []
    duration_s = 8.0 if quick else 20.0
    with tempfile.TemporaryDirectory(prefix="swarm-emu-gcs-view-") as tmp:
        for n in (7,) if quick else (7, 40):
            for with_mp in (True, False):  # in turn: the machine's drift falls on both
                r = _run(Path(tmp), n, duration_s, with_mp, mavproxy)
                rows.append(r)
                extra = (
                    f"  MAVProxy: loss {r['mavproxy_loss_pct']}%, {r['detected']} vehicles detected, CPU "
                    f"{100 * r['mavproxy_cpu_share']:.0f}%"
                    if with_mp
                    else "  (nobody on the ground-station port)"
                )
                print(
                    f"  ground station's view, {n:2d} x 50 Hz: misses {100 * (r['deadline_miss_rate'] or 0):5.2f}%"
                    f"{extra}",
                    flush=True,
                )
    return rows

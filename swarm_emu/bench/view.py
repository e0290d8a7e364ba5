"""``swarm-emu bench view``: what a live Foxglove viewer costs a swarm in real time.

40 vehicles at 50 Hz (``--quick``: 20, shorter), every vehicle in range of every other, over Zenoh, the
whole ``swarm-emu up`` command each time: alone, and with ``swarm-emu view`` beside it and a WebSocket
client subscribed to every vehicle's pose and the scene, the two interleaved round after round.  Per
case: the swarm's deadline misses and state-age p99 (its summary.json), and, with the viewer, the poses
the client received and the viewer's CPU.  Figures only; nothing passes or fails.
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from swarm_emu.bench.figures import figure

__all__ = ["bench_view"]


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
        "expect": {},
    }
    p = tmp / f"view{n}.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def _client(port: int, n: int, stop: threading.Event, got: list[int]) -> None:
    from websockets.sync.client import connect
    from websockets.typing import Subprotocol

    with connect(f"ws://127.0.0.1:{port}", subprotocols=[Subprotocol("foxglove.sdk.v1")], open_timeout=30) as ws:
        channels: dict[str, int] = {}
        want = {f"/vehicle/{v}/pose" for v in range(1, n + 1)} | {"/scene"}
        while not want <= set(channels) and not stop.is_set():
            m = ws.recv(timeout=30)
            if isinstance(m, str) and json.loads(m).get("op") == "advertise":
                channels.update({c["topic"]: c["id"] for c in json.loads(m)["channels"]})
        ws.send(
            json.dumps(
                {
                    "op": "subscribe",
                    "subscriptions": [{"id": i, "channelId": channels[t]} for i, t in enumerate(sorted(want), 1)],
                }
            )
        )
        while not stop.is_set():
            try:
                m = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            if isinstance(m, bytes) and m[0] == 0x01:
                got[0] += 1
                struct.unpack_from("<IQ", m, 1)


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _one(sc: Path, out: Path, with_view: bool, n: int) -> dict[str, Any]:
    up = subprocess.Popen(
        [sys.executable, "-m", "swarm_emu", "up", str(sc), "--out", str(out), "-q", "--no-plots", "--no-mcap"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    row: dict[str, Any] = {"view": with_view}
    viewer = None
    stop, got = threading.Event(), [0]
    try:
        if with_view:
            viewer = subprocess.Popen(
                [sys.executable, "-m", "swarm_emu", "view", str(out), "--port", "0", "--wait-s", "120"],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            assert viewer.stdout is not None
            port = int(viewer.stdout.readline().split()[1].rsplit(":", 1)[1])
            client = threading.Thread(target=_client, args=(port, n, stop, got), daemon=True)
            client.start()
        up.wait()
    finally:
        stop.set()
        if viewer is not None:
            cpu = _cpu_s(viewer.pid) if viewer.poll() is None else None
            try:
                served = json.loads((viewer.communicate(timeout=30)[0] or "{}").strip().splitlines()[-1])
            except (subprocess.TimeoutExpired, IndexError, ValueError):
                viewer.kill()
                served = {}
            row.update(client_messages=got[0], viewer_frames=served.get("frames"), viewer_cpu_s=cpu)
    s = json.loads((out / "summary.json").read_text())
    row.update(misses_pct=100 * s["deadline_miss_rate"], age_p99_ms=s["state_age_p99_ms"], wall_s=s["wall_time_s"])
    return row


def bench_view(quick: bool = False) -> dict[str, Any]:
    n, duration_s, rounds = (20, 10.0, 1) if quick else (40, 20.0, 2)
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="swarm-emu-bench-view-") as tmp_name:
        tmp = Path(tmp_name)
        sc = _scenario(tmp, n, duration_s)
        for r in range(rounds):
            for with_view in (False, True):
                row = _one(sc, tmp / f"r{r}-{'view' if with_view else 'alone'}", with_view, n)
                rows.append(row)
                extra = (
                    f"; the client got {row['client_messages']:,} messages, the viewer took "
                    f"{figure(row['viewer_cpu_s'])} s of CPU"
                    if with_view
                    else ""
                )
                print(
                    f"  {n} x 50 Hz {'with a viewer' if with_view else 'alone':14s}: misses {row['misses_pct']:.2f}%, "
                    f"state age p99 {figure(row['age_p99_ms'])} ms{extra}",
                    flush=True,
                )
    med = {case: float(np.median([r["misses_pct"] for r in rows if r["view"] == case])) for case in (False, True)}
    print(f"  median misses: {med[False]:.2f}% alone, {med[True]:.2f}% with a viewer and a client", flush=True)
    return {
        "n": n,
        "duration_s": duration_s,
        "runs": rows,
        "misses_pct_median": {"alone": med[False], "with_view": med[True]},
    }

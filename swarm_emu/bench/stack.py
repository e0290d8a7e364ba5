"""``swarm-emu bench stack``: a comms stack in the loop, measured.

    swarm       N = 7, 20 and 40 at 50 Hz, real time, through ``swarm-emu channel`` (its own process) with
                an ideal link of unlimited range: deadline misses and state age, the stack's delay, and the
                channel's counts (it decides N (N - 1) rate_hz frames a second, compiled, and sends them,
                those due together for one vehicle packed in a datagram); and 40 with --pack-bytes 0 (one
                frame a datagram, 78,000 sends a second), what the packing is there for; then 40 over UDP
                with no stack at all (what the machine misses at that moment without one)
    accuracy    7 vehicles through the channel with a fixed 20 ms delay and nothing else: per frame, the
                delay swarm-emu measured against how long the channel really held it (``--log``: its own
                receive and send times), p50 / p99 / max: what the measurement adds (two loopback hops, the
                time stamps); and how far the channel itself was off its 20 ms
    fit         ``fit-link`` on the frames of a 10-minute, 7-vehicle run (1.26 M frame-receiver rows,
                drawn from a known link): its wall time, and what it recovers

Figures only; nothing passes or fails (targets: under 1% misses; delay-measurement error p99 under 0.5 ms).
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

import numpy as np
import yaml

from swarm_emu.up.orchestrator import run_up

__all__ = ["bench_stack"]


def _pair(tmp: Path, n: int, duration_s: float, delay: dict, base_port: int) -> tuple[Path, Path]:
    common = {
        "seed": n,
        "duration_s": duration_s,
        "rate_hz": 50.0,
        "vehicles": {"count": n, "initial": {"box_m": [[-20, -20, 0], [20, 20, 20]], "speed_mps": 0.5}},
        "formation": {"shape": "grid", "unit_m": 5},
    }
    run = {
        "name": f"stack{n}",
        **common,
        "clock": "realtime",
        "transport": "mavlink",
        "mavlink": {"base_port": base_port, "gcs": "none"},
        "link": {
            "range_m": 1000,
            "external": {"send_to": f"127.0.0.1:{base_port + 100}", "truth_to": f"127.0.0.1:{base_port + 101}"},
        },
    }
    model = {"name": f"model{n}", **common, "link": {"range_m": 1000, "delay": delay}}
    a, b = tmp / f"run{n}.yaml", tmp / f"model{n}.yaml"
    a.write_text(yaml.safe_dump(run))
    b.write_text(yaml.safe_dump(model))
    return a, b


def _through_channel(
    tmp: Path, n: int, duration_s: float, delay: dict, base_port: int, pack_bytes: int | None = None
) -> dict[str, Any]:
    from swarm_emu.scenario import load_scenario

    _settle()
    run, model = _pair(tmp, n, duration_s, delay, base_port)
    pack = [] if pack_bytes is None else ["--pack-bytes", str(pack_bytes)]
    ch = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "swarm_emu",
            "channel",
            str(run),
            "--model",
            str(model),
            "--log",
            str(tmp / f"channel{n}-{len(delay)}.npy"),
            *pack,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        time.sleep(1.5)
        s = run_up(load_scenario(run), out=tmp / f"out{n}-{len(delay)}", quiet=True, plots=False, force=True)
    finally:
        ch.terminate()
        counts = json.loads(ch.communicate(timeout=20)[0] or "{}").get("counts", {})
    return {
        "summary": s,
        "channel": counts,
        "folder": tmp / f"out{n}-{len(delay)}",
        "log": tmp / f"channel{n}-{len(delay)}.npy",
    }


def _settle() -> None:
    """Start a case on a settled machine: the last case's files written out, its processes gone."""
    os.sync()
    time.sleep(2.0)


def _direct(tmp: Path, n: int, duration_s: float, base_port: int) -> dict[str, Any]:
    """The bench's swarm over UDP without a stack: every vehicle sends to every other itself."""
    from swarm_emu.scenario import load_scenario

    _settle()
    run, _ = _pair(tmp, n, duration_s, {}, base_port)
    data = yaml.safe_load(run.read_text())
    data["link"].pop("external")
    run.write_text(yaml.safe_dump(data))
    return run_up(load_scenario(run), out=tmp / f"direct{n}", quiet=True, plots=False, force=True)


def _accuracy(folder: Path, log: Path, fixed_ms: float) -> dict[str, float]:
    """Per frame and receiver, the delay swarm-emu measured against how long the channel really held it
    (its own receive and send times): what the measurement adds (two loopback hops and the time stamps);
    and how far the channel itself was from its fixed delay (Python's timers on a loaded machine)."""
    with np.load(folder / "stack_frames.npz") as z:
        ok = z["delivered"].astype(bool)
        src, dst, tus, dl = z["src"][ok], z["dst"][ok], np.round(z["t"][ok] * 1e6).astype(np.int64), z["delay_s"][ok]
    ch = np.load(log)
    key = {
        (int(a), int(b), int(t)): (o - i)
        for a, b, t, i, o in zip(ch["src"], ch["dst"], ch["tus"], ch["t_in"], ch["t_out"])
    }
    err, held = [], []
    for a, b, t, d in zip(src.tolist(), dst.tolist(), tus.tolist(), dl.tolist()):
        h = key.get((a, b, t))
        if h is not None:
            err.append((d - h) * 1e3)
            held.append(h * 1e3 - fixed_ms)
    e, hd = np.array(err), np.array(held)
    return {
        "p50_ms": float(np.percentile(e, 50)),
        "p99_ms": float(np.percentile(e, 99)),
        "max_ms": float(e.max()),
        "n": int(e.size),
        "channel_off_p50_ms": float(np.percentile(hd, 50)),
        "channel_off_p99_ms": float(np.percentile(hd, 99)),
    }


def _fit_timing() -> dict[str, Any]:
    """fit-link on a 10-minute run's worth of frames drawn from a known link (7 vehicles, 50 Hz)."""
    from swarm_emu.stack.fit import fit_link

    rng = np.random.default_rng(1)
    steps, ids = 30_000, range(1, 8)
    src, dst, t, ok, delay, dist = [], [], [], [], [], []
    for s in ids:
        for d in ids:
            if s == d:
                continue
            bad, flags = False, np.empty(steps, dtype=bool)
            u = rng.random((steps, 2))
            for k in range(steps):  # Gilbert: p 0.03, r 0.3
                bad = (u[k, 0] >= 0.3) if bad else (u[k, 0] < 0.03)
                flags[k] = not bad
            src.append(np.full(steps, s))
            dst.append(np.full(steps, d))
            t.append(np.arange(steps) * 0.02)
            ok.append(flags)
            delay.append(np.where(flags, 0.040 + rng.normal(0, 0.005, steps), np.nan))
            dist.append(rng.uniform(5, 25, steps))
    frames = {
        "src": np.concatenate(src),
        "dst": np.concatenate(dst),
        "t": np.concatenate(t),
        "delivered": np.concatenate(ok),
        "delay_s": np.concatenate(delay),
        "distance_m": np.concatenate(dist),
    }
    t0 = time.perf_counter()
    out = fit_link(frames)
    return {"rows": int(frames["t"].size), "wall_s": time.perf_counter() - t0, "link": out["link"]}


def bench_stack(quick: bool = False) -> dict[str, Any]:
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="swarm-emu-bench-stack-") as tmp_name:
        tmp = Path(tmp_name)
        rows = []
        cases = [(7, None)] if quick else [(7, None), (20, None), (40, None), (40, 0)]
        for n, pack_bytes in cases:
            r = _through_channel(
                tmp, n, 8.0 if quick else 20.0, {}, 24_000 + 200 * n + (0 if pack_bytes is None else 100), pack_bytes
            )
            s = r["summary"]
            rows.append(
                {
                    "n": n,
                    "pack_bytes": pack_bytes,
                    "miss_rate": s["deadline_miss_rate"],
                    "age_p99_ms": s["state_age_p99_ms"],
                    "stack_delay_p50_ms": s["stack"]["delay_p50_ms"],
                    "stack_delay_p99_ms": s["stack"]["delay_p99_ms"],
                    "delivery_ratio": s["stack"]["delivery_ratio"],
                    "channel": r["channel"],
                }
            )
            st = s["stack"]

            def f(x):
                return "-" if x is None else f"{x:.2f}"

            c = r["channel"]
            per = c.get("sent", 0) / max(1, c.get("datagrams", 1))
            how = "one frame a datagram" if pack_bytes == 0 else f"{per:.1f} frames a datagram"
            print(
                f"  {n} x 50 Hz through the channel (ideal link; {n * 50 * (n - 1):,} deliveries/s asked of it, {how}): "
                f"misses {100 * s['deadline_miss_rate']:.2f}%, state age p99 {s['state_age_p99_ms']} ms, stack delay "
                f"p50 {f(st['delay_p50_ms'])} / p99 {f(st['delay_p99_ms'])} ms, delivered "
                f"{100 * (st['delivery_ratio'] or 0):.2f}% (in time or late)",
                flush=True,
            )
        out["swarm"] = rows
        if not quick:  # the same swarm with no stack at all, straight after: the machine's own misses now
            s = _direct(tmp, 40, 20.0, 33_000)
            out["direct"] = {"n": 40, "miss_rate": s["deadline_miss_rate"], "age_p99_ms": s["state_age_p99_ms"]}
            print(
                f"  40 x 50 Hz over UDP with no stack (each vehicle sends to every other itself): misses "
                f"{100 * s['deadline_miss_rate']:.2f}%, state age p99 {s['state_age_p99_ms']} ms: what this machine "
                f"misses at the moment without any stack",
                flush=True,
            )
        r = _through_channel(tmp, 7, 8.0 if quick else 20.0, {"base_ms": 20.0}, 27_000)
        acc = _accuracy(r["folder"], r["log"], 20.0)
        out["accuracy"] = acc
        print(
            f"  delay measured against what a 20 ms channel really held each frame: error p50 {acc['p50_ms']:.3f} "
            f"ms, p99 {acc['p99_ms']:.3f} ms, max {acc['max_ms']:.3f} ms over {acc['n']} frames (target p99 < 0.5 "
            f"ms); the channel itself off its 20 ms by p50 {acc['channel_off_p50_ms']:.3f} / p99 "
            f"{acc['channel_off_p99_ms']:.3f} ms",
            flush=True,
        )
    fit = _fit_timing()
    out["fit"] = fit
    print(
        f"  fit-link on a 10-minute run ({fit['rows']:,} rows): {fit['wall_s']:.2f} s; found {fit['link']}", flush=True
    )
    return out

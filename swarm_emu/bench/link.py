"""``swarm-emu bench link``: the cost of a link decision, and delivery timing in real time.

Pure model: decisions per second per core for the ideal link, Bernoulli loss, and
the acoustic bundle (Gilbert-Elliott, normal jitter, sound speed, a 4800 bit/s modem).
Real time: four vehicles over Zenoh on loopback with 5 ms, 100 ms and 1 s of link
delay; for every frame delivered, the time the vehicle used it minus the modelled
delivery time.  Vehicles take deliveries at their control steps, so that error
is bounded by one period plus the step's lateness.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from link.model import Delay, LinkParams, LinkReceiver, LinkSpec, Loss
from swarm_emu.scenario import parse_scenario
from swarm_emu.up.orchestrator import run_up

__all__ = ["bench_link"]

MODELS = {
    "ideal": LinkParams(range_m=100.0),
    "bernoulli": LinkParams(range_m=100.0, loss=Loss(model="bernoulli", p=0.1)),
    "acoustic": LinkParams(
        range_m=100.0,
        delay=Delay(base_ms=50, jitter_ms=10, distribution="normal", sound_speed_mps=1500.0),
        loss=Loss(model="gilbert-elliott", p=0.05, r=0.5, loss_bad=0.9, loss_good=0.01),
        bit_rate_bps=4800.0,
        queue_frames=1000000,
    ),
}


def _decision_cost(n: int) -> dict[str, float]:
    out = {}
    rng = np.random.default_rng(0)
    pos = [tuple(p) for p in rng.uniform(-50, 50, size=(n, 3))]
    origin = (0.0, 0.0, 0.0)
    for name, prm in MODELS.items():
        rx = LinkReceiver(LinkSpec(default=prm, seed=1), dst=0)
        senders = [1 + (k % 16) for k in range(n)]
        t0 = time.perf_counter()
        for k in range(n):
            rx.decide(senders[k], k & 255, k * 0.5, 245, pos[k], origin)
        dt = time.perf_counter() - t0
        out[name] = n / dt
        print(
            f"  decision cost, {name:9s}: {1e6 * dt / n:6.2f} us/decision ({n / dt:,.0f} decisions/s on one core)",
            flush=True,
        )
    return out


def _realtime(delay_ms: float, duration_s: float) -> dict[str, Any]:
    sc = parse_scenario(
        {
            "name": f"linkbench{int(delay_ms)}",
            "seed": 1,
            "duration_s": duration_s,
            "rate_hz": 50,
            "clock": "realtime",
            "vehicles": {"count": 4, "initial": {"box_m": [[-5, -5, 0], [5, 5, 5]], "speed_mps": 0.3}},
            "formation": {"shape": "line", "unit_m": 3},
            "link": {"range_m": 100, "delay": {"base_ms": delay_ms}},
        }
    )
    with tempfile.TemporaryDirectory() as tmp:
        s = run_up(sc, out=Path(tmp) / "r", quiet=True, plots=False)
    det = s["vehicles_detail"]
    return {
        "delay_ms": delay_ms,
        "p50_ms": float(np.median([d["delivery_err_p50_ms"] for d in det])),
        "p99_ms": max(d["delivery_err_p99_ms"] for d in det),
        "max_ms": max(d["delivery_err_max_ms"] for d in det),
        "period_ms": 1e3 / sc.rate_hz,
    }


def bench_link(quick: bool = False) -> dict[str, Any]:
    cost = _decision_cost(20000 if quick else 200000)
    rt = []
    for delay in (5.0, 100.0, 1000.0):
        r = _realtime(delay, 4.0 if quick else 10.0)
        rt.append(r)
        print(
            f"  real time, {delay:6.0f} ms link delay: used - modelled delivery time p50 {r['p50_ms']:.2f} ms, "
            f"p99 {r['p99_ms']:.2f} ms, max {r['max_ms']:.2f} ms (control period {r['period_ms']:.0f} ms)",
            flush=True,
        )
    return {"decisions_per_s": cost, "realtime_delivery_error": rt}

"""``swarm-emu bench scale``: realistic links at swarm scale in real time, each beside the ideal link.

For 40 vehicles at 50 Hz (``--quick``: 20 at 50 Hz, shorter), every vehicle in range of every other,
each modelled link against the ideal link of the same size and transport, the two interleaved round
after round (these machines drift over minutes; a pair run back to back shares the drift):

    lossy       20 ms + N(0, 2 ms) delay, 5 % Bernoulli loss, over Zenoh and over MAVLink/UDP
    acoustic    seven-acoustic.yaml's link: acoustic delay, jitter, a 4,800 bit/s modem, Gilbert loss
    faults      the lossy link with a loss_burst and a delay_spike fault over the middle of the run
    insecure    the ideal link on one open router (--insecure) beside the default's two authenticated
                routers (swarm_emu.up.access): what access control costs the vehicles

Per case and round: deadline misses, state-age p99, CPU per vehicle per step (the whole process,
Zenoh's threads included, over the loop), the link's books (balanced or not) and how many decisions
were recorded; then medians and spreads over the rounds.
A state's age is held to two bounds: the modelled delay's p99 + 2 periods, and the model's own state-age
p99 + 1 period, from ``sim`` of the same scenario (no processes, no clock: what the link and the faults
alone give; a real-time vehicle acts up to a period off its neighbour's phase).  The second is the one a
loss burst needs: at 50 % loss the newest state heard is often several periods old in the model too.
Then the whole lockstep command a user waits for, ``swarm-emu up scenarios/seven.yaml --clock lockstep
--no-plots --gcs none``, over either transport, beside ``sim`` of the same (median of 5, from the shell;
with PYTHONDONTWRITEBYTECODE set, also with the bytecode cached, as an installed package has it).
Figures only; nothing passes or fails.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from swarm_emu.bench.figures import figure
from swarm_emu.scenario import load_scenario, parse_scenario, shipped
from swarm_emu.up.hostcpu import STEAL_NOTABLE_PCT
from swarm_emu.up.orchestrator import run_up

__all__ = ["bench_scale", "LINKS"]

LOSSY = {
    "range_m": 1000,
    "delay": {"base_ms": 20, "jitter_ms": 2, "distribution": "normal"},
    "loss": {"model": "bernoulli", "p": 0.05},
}


def _acoustic() -> dict[str, Any]:
    link = load_scenario(shipped("seven-acoustic.yaml")).link
    loss: Any = link.loss  # (gilbert-elliott, in that scenario)
    return {
        "range_m": 1000,
        "delay": {
            "base_ms": link.delay.base_ms,
            "jitter_ms": link.delay.jitter_ms,
            "distribution": link.delay.distribution,
            "acoustic": True,
            "sound_speed_mps": link.delay.sound_speed_mps,
        },
        "bit_rate_bps": link.bit_rate_bps,
        "queue_frames": link.queue_frames,
        "loss": {
            "model": "gilbert-elliott",
            "p": loss.p,
            "r": loss.r,
            "loss_bad": loss.loss_bad,
            "loss_good": loss.loss_good,
        },
    }


# case -> (its link, its faults, the modelled delay's p99 (ms; N(0, 2 ms) jitter: 2.33 sigma), the transports)
LINKS: dict[str, tuple] = {
    "lossy": (lambda: LOSSY, lambda d: [], 20.0 + 2.33 * 2, ("zenoh", "mavlink")),
    "acoustic": (_acoustic, lambda d: [], None, ("zenoh",)),
    "faults": (
        lambda: LOSSY,
        lambda d: [
            {"type": "loss_burst", "at_s": d / 4, "duration_s": d / 4, "loss": 0.5},
            {"type": "delay_spike", "at_s": d / 2, "duration_s": d / 4, "extra_delay_ms": 40},
        ],
        60.0 + 2.33 * 2,
        ("zenoh",),
    ),
    # the ideal link on one open router (--insecure), beside the default: what access control costs
    "insecure": (lambda: {"range_m": 1000}, lambda d: [], 0.0, ("zenoh",)),
}


def _scenario(n: int, rate_hz: float, duration_s: float, transport: str, link: dict, faults: list):
    return parse_scenario(
        {
            "name": f"scale{n}x{int(rate_hz)}",
            "seed": n,
            "duration_s": duration_s,
            "rate_hz": rate_hz,
            "clock": "realtime",
            "transport": transport,
            "vehicles": {"count": n, "initial": {"box_m": [[-20, -20, 0], [20, 20, 20]], "speed_mps": 0.5}},
            "formation": {"shape": "grid", "unit_m": 5},
            "link": link,
            "faults": faults,
            **({"mavlink": {"gcs": "none"}} if transport == "mavlink" else {}),
        }
    )


def _run(sc, out: Path, insecure: bool = False) -> dict[str, Any]:
    s = run_up(sc, out=out, quiet=True, plots=False, ready_timeout_s=120, insecure=insecure)
    det = s["vehicles_detail"]
    cpu = float(np.mean([(d["loop_cpu_s"] or 0) / (d["loop_s"] or 1) for d in det]))
    return {
        "misses_pct": 100 * s["deadline_miss_rate"],
        "age_p99_ms": s["state_age_p99_ms"],
        "cpu_ms_per_step": 1e3 * cpu / sc.rate_hz,
        "balanced": s["link_accounting"]["balanced"],
        "not_heard": s["link_accounting"]["totals"].get("not_heard", 0),
        "pss_mb_per_vehicle": (s["memory"]["pss_mb"] or {}).get("mean"),
        "rss_mb_per_vehicle": (s["memory"]["rss_mb"] or {}).get("mean"),
        "machine_available_mb": s["memory"]["machine_available_mb"],
        "decisions": (s.get("link") or {}).get("frames") or 0,
        # state frames a vehicle heard a step (every other's, without range-limited delivery)
        "heard_per_step": sum(d.get("rx") or 0 for d in det) / max(1, len(det) * round(sc.duration_s * sc.rate_hz)),
        # the share of the machine's CPU its hypervisor took during the run (swarm_emu.up.hostcpu): a run
        # that lost its cores misses deadlines no change to the code could keep
        "steal_pct": (s.get("host_cpu") or {}).get("steal_pct"),
    }


def _model_age_p99_ms(sc) -> float | None:
    """The state-age p99 (ms) that the model alone gives ``sc``: ``sim`` of it (scenario time)."""
    from swarm_emu.sim.runner import sim_summary

    return sim_summary(sc).get("state_age_p99_ms")


def _bounds(case: str, model_ms: float | None, rate_hz: float) -> dict[str, float | None]:
    """A case's two state-age bounds (ms): the modelled delay's p99 + 2 periods (None where no delay is
    given), the model's own p99 + 1 period (None without it)."""
    h_ms = 1e3 / rate_hz
    delay = LINKS[case][2]
    return {
        "model_p99_ms": model_ms,
        "delay_plus_2_periods_ms": None if delay is None else delay + 2 * h_ms,
        "model_plus_1_period_ms": None if model_ms is None else model_ms + h_ms,
    }


def _bound_note(b: dict[str, float | None]) -> str:
    parts = []
    if b["delay_plus_2_periods_ms"] is not None:
        parts.append(f"modelled delay p99 + 2 periods = {b['delay_plus_2_periods_ms']:.0f} ms")
    if b["model_plus_1_period_ms"] is not None:
        parts.append(
            f"the model's own p99 (sim) {b['model_p99_ms']:.0f} + 1 period = {b['model_plus_1_period_ms']:.0f} ms"
        )
    return f"  (age bounds: {'; '.join(parts)})" if parts else ""


def _spread(rows: list[dict[str, Any]], key: str) -> dict[str, float | None]:
    v = [r[key] for r in rows if r[key] is not None]
    return {"median": float(np.median(v)) if v else None, "min": min(v) if v else None, "max": max(v) if v else None}


def _line(name: str, rows: list[dict[str, Any]]) -> str:
    m, a, c = _spread(rows, "misses_pct"), _spread(rows, "age_p99_ms"), _spread(rows, "cpu_ms_per_step")
    return (
        f"{name:34s} misses {m['median']:6.2f}% [{m['min']:.2f}-{m['max']:.2f}]  age p99 {figure(a['median'])} ms "
        f"[{figure(a['min'])}-{figure(a['max'])}]  CPU {c['median']:.2f} ms/step  "
        f"books {'balanced' if all(r['balanced'] for r in rows) else 'UNBALANCED'}  "
        f"not heard {sum(r['not_heard'] for r in rows):,}  decisions {sum(r['decisions'] for r in rows):,}"
        + _stolen(rows)
    )


def _stolen(rows: list[dict[str, Any]]) -> str:
    """'  CPU stolen up to X%' when the machine's host took a share of its CPU worth saying in some round."""
    worst = max((r.get("steal_pct") or 0.0 for r in rows), default=0.0)
    return f"  CPU stolen up to {worst:.1f}%" if worst >= STEAL_NOTABLE_PCT else ""


def _lockstep_variants(cached: dict[str, str] | None) -> dict[str, tuple[list[str], dict[str, str] | None]]:
    """name -> (arguments, environment or None for this one's): ``sim``, then the target command over each
    transport, and with ``cached`` (an environment that caches bytecode) those again in it."""
    seven = str(shipped("seven.yaml"))
    up = ["up", seven, "--clock", "lockstep", "--no-plots", "--gcs", "none", "-q"]
    variants: dict[str, tuple[list[str], dict[str, str] | None]] = {
        "sim": (["sim", seven, "--no-plots", "-q"], None),
        "up zenoh": (up, None),
        "up mavlink": ([*up, "--transport", "mavlink"], None),
    }
    if cached is not None:
        for t in ("zenoh", "mavlink"):
            variants[f"up {t}, bytecode cached"] = (variants[f"up {t}"][0], cached)
    return variants


def _lockstep_command(runs: int) -> dict[str, Any]:
    """The whole command, from the shell, as a user waits for it.  Where this environment keeps Python
    from writing bytecode (PYTHONDONTWRITEBYTECODE), every command compiles swarm-emu's own modules from
    source, in the command and again in the fork server: then each ``up`` is timed that way and also
    with its bytecode cached (a cache of its own, filled by one run first), as an installed package, or
    a checkout run once without that setting, has it."""
    import os

    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        cached = None
        if sys.flags.dont_write_bytecode:
            cached = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
            cached["PYTHONPYCACHEPREFIX"] = f"{tmp}/pycache"
            print("  PYTHONDONTWRITEBYTECODE is set here: `up` timed as it is and with its bytecode cached", flush=True)
        variants = _lockstep_variants(cached)

        def once(name: str, i: int) -> float:
            argv, env = variants[name]
            t0 = time.monotonic()
            code = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "swarm_emu",
                    *argv,
                    "--out",
                    f"{tmp}/{name}{i}".replace(" ", "-").replace(",", ""),
                ],
                timeout=600,
                env=env,
            ).returncode
            if code not in (0, 1):
                raise RuntimeError(f"swarm-emu {' '.join(argv)} exited with status {code}")
            return time.monotonic() - t0

        for name in variants:
            if name.endswith("cached"):
                once(name, -1)  # (fills the cache)
        walls: dict[str, list[float]] = {k: [] for k in variants}
        for i in range(runs):  # interleaved
            for name in variants:
                walls[name].append(once(name, i))
        for name, w in walls.items():
            out[name] = {"median_s": float(np.median(w)), "min_s": min(w), "max_s": max(w)}
            print(
                f"  whole command, seven.yaml {name:28s}: median {np.median(w):.2f} s [{min(w):.2f}-{max(w):.2f}] "
                f"of {runs}",
                flush=True,
            )
    return out


def bench_scale(quick: bool = False) -> dict[str, Any]:
    n, rate = (20, 50.0) if quick else (40, 50.0)
    duration = 8.0 if quick else 20.0
    rounds = 1 if quick else 3
    results: dict[str, Any] = {"n": n, "rate_hz": rate, "duration_s": duration, "rounds": rounds, "cases": {}}
    pairs = [(case, transport) for case, (_, _, _, transports) in LINKS.items() for transport in transports]
    rows: dict[str, list[dict[str, Any]]] = {}
    bounds: dict[str, dict[str, float | None]] = {}
    for case, transport in pairs:  # (in this process, before any real-time run: deterministic, run once)
        if case not in bounds:
            link, faults, _, _ = LINKS[case]
            model = _model_age_p99_ms(_scenario(n, rate, duration, transport, link(), faults(duration)))
            bounds[case] = _bounds(case, model, rate)
            if model is not None:  # (an ideal link: the simulator's vectorised path keeps no ages)
                print(f"  the model's own state-age p99 (sim), {case}: {figure(model)} ms", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(rounds):
            for case, transport in pairs:
                link, faults, _, _ = LINKS[case]
                for name, sc in (
                    (f"ideal {transport}", _scenario(n, rate, duration, transport, {"range_m": 1000}, [])),
                    (f"{case} {transport}", _scenario(n, rate, duration, transport, link(), faults(duration))),
                ):
                    if name.startswith("ideal") and len(rows.get(name, [])) > r:
                        continue  # (one ideal run a round and transport: the cases of a round share it)
                    row = _run(sc, Path(tmp) / f"{name.replace(' ', '-')}-{r}", insecure=name.startswith("insecure"))
                    rows.setdefault(name, []).append(row)
                    print(
                        f"  round {r + 1}/{rounds} {n} x {rate:.0f} Hz {name:18s}: misses {row['misses_pct']:6.2f}%  "
                        f"age p99 {figure(row['age_p99_ms'])} ms  CPU {row['cpu_ms_per_step']:.2f} ms/step",
                        flush=True,
                    )
    print(f"  {n} vehicles x {rate:.0f} Hz, {duration:.0f} s, {rounds} round(s), medians [min-max]:")
    for name, rs in rows.items():
        b = bounds.get(name.split()[0]) if not name.startswith("ideal") else None
        print(f"  {_line(name, rs)}" + (_bound_note(b) if b else ""), flush=True)
        results["cases"][name] = {
            "rounds": rs,
            **{k: _spread(rs, k) for k in ("misses_pct", "age_p99_ms", "cpu_ms_per_step")},
            **({"age_bounds": b} if b else {}),
        }
    results["lockstep_command"] = _lockstep_command(2 if quick else 5)
    return results

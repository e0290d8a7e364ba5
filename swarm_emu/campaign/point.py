"""One point of a campaign, run where a worker is: the function Dask sends (it imports nothing it does not use).

    run_point(task) -> result   never raises for a point's own failure: the row says what went wrong

A ``sim`` point runs in the worker's process (warm: imports and compiled kernels are paid once per worker).
A ``lockstep`` or ``realtime`` point runs ``swarm-emu up`` as a child process (its vehicles are processes
of their own); the child gets SIGTERM if the worker dies (PR_SET_PDEATHSIG), so it closes its run folder
and ends its vehicles, and nothing outlives the worker.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path
from typing import Any

__all__ = ["run_point", "run_points", "up_timeout_s"]

_TAIL = 1200  # characters of a failed child's stderr kept in its row


def up_timeout_s(scenario: dict[str, Any]) -> float:
    """How long an ``up`` point may take before it is ended and recorded as failed: its duration at a
    tenth of real time (lockstep on a loaded host) plus a minute to start and close."""
    return 60.0 + 10.0 * float(scenario.get("duration_s", 60.0))


def run_points(tasks: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Run several points (a chunk of a large sim campaign: one task, one round trip).  Consecutive sim
    points that differ only in their seed and gains, over an ideal link, run as one batch (sim.engine.simulate_batch:
    the same rows, a fraction of the time); the rest one after the other."""
    out: list[dict[str, Any]] = []
    i = 0
    while i < len(tasks):
        j = i + 1
        while j < len(tasks) and _one_swarm(tasks[i], tasks[j]):
            j += 1
        out.extend(_batch(tasks[i:j]) if j - i > 1 else [run_point(tasks[i])])
        i = j
    return out


_BATCH_FREE = ("seed", "control")  # what points of one batch may differ in (sim.engine.simulate_batch)


def _one_swarm(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Whether points a and b may share a batch: sim points, summaries only, the same scenario but for
    its seed and gains."""
    if not (a["mode"] == b["mode"] == "sim" and a["keep"] == b["keep"] == "summary" and a.get("batch", True)):
        return False
    sa, sb = a["scenario"], b["scenario"]
    return sa.keys() == sb.keys() and all(sa[k] == sb[k] for k in sa if k not in _BATCH_FREE)


def _batch(tasks: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Points of one batch, each with its own row; if any cannot be batched (a node-path link, a swarm
    too large, a seed whose draw fails), each runs alone, so each row says its own error."""
    t0 = time.perf_counter()
    try:
        from swarm_emu.sim.engine import batchable
        from swarm_emu.sim.runner import sim_summaries

        scs = [_scenario(t) for t in tasks]
        if not all(batchable(sc) for sc in scs):
            return [run_point(t) for t in tasks]
        summaries = sim_summaries(scs)
    except Exception:
        return [run_point(t) for t in tasks]
    wall = (time.perf_counter() - t0) / len(tasks)
    worker = f"{socket.gethostname()}:{os.getpid()}"
    return [
        {
            "index": t["index"],
            "key": t["key"],
            "status": "ok",
            "error": None,
            "summary": s,
            "worker": worker,
            "wall_time_s": wall,
        }
        for t, s in zip(tasks, summaries)
    ]


def run_point(task: dict[str, Any]) -> dict[str, Any]:
    """Run one point.  ``task``: index, key, mode (sim|lockstep|realtime), scenario (the resolved scenario
    as plain data), keep (summary|all), folder (where the point's run folder goes with keep: all)."""
    t0 = time.perf_counter()
    out: dict[str, Any] = {
        "index": task["index"],
        "key": task["key"],
        "status": "ok",
        "error": None,
        "summary": None,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
    }
    try:
        if task["mode"] == "sim":
            out["summary"] = _sim(task)
        else:
            out["summary"] = _up(task)
    except Exception as e:  # a point's failure is its row's, never the campaign's
        out["status"] = "error"
        out["error"] = _why(e)
    out["wall_time_s"] = time.perf_counter() - t0
    return out


def _why(e: BaseException) -> str:
    from swarm_emu.errors import SwarmEmuError

    if isinstance(e, SwarmEmuError):
        return f"{type(e).__name__}: {e}"
    tb = traceback.extract_tb(e.__traceback__)[-3:]
    where = "; ".join(f"{Path(f.filename).name}:{f.lineno} in {f.name}" for f in tb)
    return f"{type(e).__name__}: {e} (at {where})"


def _scenario(task: dict[str, Any]):
    from swarm_emu.scenario import parse_scenario
    from swarm_emu.scenario.yamlsrc import Source

    return parse_scenario(task["scenario"], Source(f"point {task['index']} ({task['key']})"))


def _sim(task: dict[str, Any]) -> dict[str, Any]:
    sc = _scenario(task)
    if task["keep"] == "all":
        from swarm_emu.sim.runner import run_sim

        return run_sim(sc, out=task["folder"], quiet=True, plots=False, force=True)
    from swarm_emu.sim.runner import sim_summary

    return sim_summary(sc)


def _pdeathsig() -> None:  # in the child, before exec: SIGTERM when the worker that started it dies
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def _up(task: dict[str, Any]) -> dict[str, Any]:
    from swarm_emu.errors import EXIT_FAILED, EXIT_OK, RunError
    from swarm_emu.scenario import scenario_yaml

    sc = _scenario(task)
    work = Path(tempfile.mkdtemp(prefix=f"swarm-emu-point-{task['key']}-"))
    try:
        scn = work / "scenario.yaml"
        scn.write_text(scenario_yaml(sc), encoding="utf-8")
        folder = Path(task["folder"]) if task["keep"] == "all" else work / "run"
        cmd = [
            sys.executable,
            "-m",
            "swarm_emu",
            "up",
            str(scn),
            "--out",
            str(folder),
            "--quiet",
            "--no-plots",
            "--force",
            *(() if task["keep"] == "all" else ("--no-mcap",)),
        ]  # (a kept folder has its run.mcap)
        timeout = up_timeout_s(task["scenario"])
        with subprocess.Popen(
            cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, preexec_fn=_pdeathsig
        ) as p:
            try:
                _, err = p.communicate(timeout=timeout)
            except subprocess.TimeoutExpired:
                p.send_signal(signal.SIGTERM)  # the run closes its folder, then ends
                try:
                    _, err = p.communicate(timeout=30)
                except subprocess.TimeoutExpired:
                    p.kill()
                    _, err = p.communicate()
                raise RunError(f"`swarm-emu up` did not finish in {timeout:.0f} s") from None
            except BaseException:
                p.send_signal(signal.SIGTERM)
                p.wait(30)
                raise
        if p.returncode not in (EXIT_OK, EXIT_FAILED):
            raise RunError(f"`swarm-emu up` exited {p.returncode}: {(err or '').strip()[-_TAIL:]}")
        return json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    finally:
        shutil.rmtree(work, ignore_errors=True)

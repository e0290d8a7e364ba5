"""``run_campaign``: a campaign's points on Dask, its rows as they come, its table, figures and verdict.

    DIR/
        campaign.yaml     the campaign file as given; plan.json: every point (index, key, seed, axis values)
        points.jsonl      one row a line, appended the moment a point ends (what --resume reads)
        results.parquet   the table: a row per point in point order (rewritten at the end, and on Ctrl-C)
        runs/<key>/       each point's summary.json and scenario.yaml (keep: all: its whole run folder)
        figures/, report.md, junit.xml, summary.json

The cluster is an embedded one by default: one worker process per core on loopback, its scheduler and
workers speaking TLS with a key made for this campaign (mutual TLS: a local user who is not us cannot send
it work to run as us).  ``scheduler="tls://host:port"`` (or tcp://) sends the points to a running Dask
cluster instead, with the TLS files of Dask's configuration.  A worker that dies mid-point has its point
rerun elsewhere, at most twice (the scheduler's allowed-failures), then recorded as failed with why.
The design (what a point is, why two runs give the same table, who can talk to the cluster):
docs/campaigns.md.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import shutil
import time
from pathlib import Path
from typing import Any, Iterator

from swarm_emu import code_version
from swarm_emu.campaign.expect import judge
from swarm_emu.campaign.load import Plan
from swarm_emu.campaign.point import run_points
from swarm_emu.campaign.table import JOURNAL, TABLE, Journal, row_of, write_table
from swarm_emu.errors import InputError, RunError
from swarm_emu.results.interrupt import Interrupt
from swarm_emu.results.junit import write_junit
from swarm_emu.results.progress import Progress
from swarm_emu.results.runfolder import FOLDER_MODE, MARKER, default_run_dir, prepare_run_dir

__all__ = ["run_campaign", "code_version", "VEHICLES_PER_CORE", "ALLOWED_FAILURES"]

VEHICLES_PER_CORE = 20  # vehicle processes a host may hold per core (40 at 50 Hz on 2 cores: bench scale)
ALLOWED_FAILURES = 2  # reruns of a point whose worker died, before it is recorded as failed
CHUNK_POINTS = 8  # sim points a task may run (Dask's cost per task, ~10 ms of the client's CPU, paid per chunk)
PLAN = "plan.json"


def _prepare(plan: Plan, out: Path, resume: bool, force: bool, mode: int) -> None:
    if resume:
        if force:
            raise InputError("--resume continues a campaign folder and --force replaces one: give one of them")
        if not (out / PLAN).is_file() or not (out / MARKER).is_file():
            raise InputError(
                f"--out {out}: is not a campaign folder (no {PLAN}); --resume continues one that `swarm-emu sweep` made"
            )
    else:
        protect = [Path(plan.file).resolve().parent, plan.scenario_file.resolve().parent]
        if out.is_dir() and (out / PLAN).is_file() and not force:
            raise InputError(f"--out {out}: holds a campaign; --resume continues it, --force replaces it")
        prepare_run_dir(out, force=force, protect=protect, mode=mode)
    (out / "runs").mkdir(exist_ok=True)
    shutil.copyfile(plan.file, out / "campaign.yaml")
    points = [{"index": p.index, "key": p.key, "seed": p.seed, "values": p.values} for p in plan.points]
    (out / PLAN).write_text(
        json.dumps({"name": plan.campaign.name, "mode": plan.mode, "points": points}, default=str) + "\n",
        encoding="utf-8",
    )


def _embedded_workers(plan: Plan, workers: int | None, cores: int) -> tuple[int, int]:
    """(worker processes, vehicles each may hold) of the embedded cluster: one worker a core (or
    ``workers``) for sim; for lockstep as many as the host's VEHICLES_PER_CORE x cores holds of the
    largest point; one for realtime (its point has the host to itself)."""
    n = workers or cores
    if plan.mode == "sim":
        return n, 0
    host = VEHICLES_PER_CORE * cores
    need = max(int(p.scenario["vehicles"]["count"]) for p in plan.points)
    if plan.mode == "realtime":
        return 1, max(need, host)
    n = max(1, min(n, host // need))
    return n, max(need, host // n)


@contextlib.contextmanager
def _cluster(plan: Plan, workers: int | None, scheduler: str | None) -> Iterator[tuple[Any, str]]:
    """(a Dask client, a line saying where it runs) for the campaign."""
    import dask
    from distributed import Client, LocalCluster

    up = plan.mode != "sim"
    cfg = {
        "distributed.scheduler.allowed-failures": ALLOWED_FAILURES,
        "distributed.worker.daemon": False,  # (an up point's child runs vehicles of its own)
        "distributed.admin.system-monitor.gil.enabled": False,
    }
    with dask.config.set(cfg):
        if scheduler:
            try:
                client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError) as e:
                raise RunError(
                    f"--scheduler {scheduler}: cannot reach it ({e}); start one with `dask scheduler` "
                    "and workers with `dask worker ADDRESS` (docs/campaigns.md)"
                ) from None
            try:
                yield client, f"on the Dask cluster at {scheduler}"
            finally:
                client.close()
            return
        cores = os.cpu_count() or 1
        n, per_worker = _embedded_workers(plan, workers, cores)
        import importlib.util

        dash = "127.0.0.1:0" if importlib.util.find_spec("bokeh") else None
        try:
            cluster = LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                security=True,
                host="127.0.0.1",
                dashboard_address=dash,
                silence_logs=logging.CRITICAL,
                resources={"vehicles": per_worker, "host": 1} if up else None,
            )
        except ImportError as e:
            raise RunError(f"the embedded Dask cluster needs TLS ({e}); pip install cryptography") from None
        client = Client(cluster)
        where = f"on an embedded Dask cluster of {n} worker{'s' * (n > 1)} ({cluster.scheduler_address}, TLS)"
        if dash:
            where += f", dashboard {cluster.dashboard_link}"
        try:
            yield client, where
        finally:
            with contextlib.suppress(Exception):
                client.close()
            with contextlib.suppress(Exception):
                cluster.close(timeout=20)


def _resources(plan: Plan, p: Any) -> dict[str, float] | None:
    if plan.mode == "sim":
        return None
    n = int(p.scenario["vehicles"]["count"])
    return {"vehicles": n, "host": 1} if plan.mode == "realtime" else {"vehicles": n}


def _check_workers(client: Any, plan: Plan) -> None:
    """Up-mode points need workers that say how many vehicles they hold; refuse before waiting forever."""
    if plan.mode == "sim":
        return
    need = max(int(p.scenario["vehicles"]["count"]) for p in plan.points)
    info = client.scheduler_info().get("workers", {})
    has = [w.get("resources", {}) for w in info.values()]
    if not any(r.get("vehicles", 0) >= need and (plan.mode != "realtime" or r.get("host", 0) >= 1) for r in has):
        raise RunError(
            f"no worker of the cluster can hold a {need}-vehicle {plan.mode} point: start each host's "
            f'worker with `dask worker ADDRESS --nthreads 1 --resources "vehicles={need},host=1"` '
            "(docs/campaigns.md)"
        )


def run_campaign(
    plan: Plan,
    out: str | Path | None = None,
    *,
    resume: bool = False,
    force: bool = False,
    workers: int | None = None,
    scheduler: str | None = None,
    quiet: bool = False,
    junit: str | Path | None = None,
    plots: bool = True,
    out_mode: int = FOLDER_MODE,
) -> dict[str, Any]:
    """Run every point of ``plan`` that has no row yet (all of them unless ``resume``); write the table,
    figures, report and JUnit; return the campaign's summary."""
    if workers is not None and workers < 1:
        raise InputError(f"--workers {workers}: must be >= 1")
    if scheduler is not None and not re.match(r"^(tcp|tls)://[^\s/]+:\d{1,5}$", scheduler):
        raise InputError(
            f"--scheduler {scheduler}: is not a Dask scheduler address; valid: tls://HOST:PORT or "
            "tcp://HOST:PORT (as `dask scheduler` prints it)"
        )
    if scheduler is not None and workers is not None:
        raise InputError("--workers sizes the embedded cluster; with --scheduler the cluster's workers are its own")
    out = Path(out) if out else default_run_dir(plan.campaign.name)
    _prepare(plan, out, resume, force, out_mode)
    version = code_version()
    journal = Journal(out)
    on_record = journal.read()
    keys = {p.key for p in plan.points}
    done = {k: r for k, r in on_record.items() if k in keys and r.get("status") in ("ok", "error", "failed")}
    todo = [p for p in plan.points if p.key not in done]
    prog = Progress(f"sweep {plan.campaign.name}", quiet=quiet)
    if resume:
        stale = sorted({str(r.get("version")) for r in done.values()} - {version})
        prog.line(
            f"resume: {len(done)} of {len(plan.points)} points have rows, {len(todo)} to run"
            + (f" (rows from other code versions: {', '.join(map(str, stale))})" if stale else "")
        )
    t0 = time.monotonic()
    interrupted = False
    where = "nothing to run"
    failures = 0
    with Journal(out) as jw, Interrupt() as intr:
        if todo:
            from distributed import as_completed

            with _cluster(plan, workers, scheduler) as (client, where):
                prog.line(f"{len(todo)} points {where}")
                _check_workers(client, plan)
                tasks = [
                    {
                        "index": p.index,
                        "key": p.key,
                        "mode": plan.mode,
                        "scenario": p.scenario,
                        "keep": plan.campaign.keep,
                        "batch": plan.campaign.batch,
                        "folder": str((out / "runs" / p.key).resolve()),
                    }
                    for p in todo
                ]
                by_key = {p.key: p for p in todo}
                n_workers = max(1, len(client.scheduler_info().get("workers", {})))
                size = _chunk(plan, len(todo), n_workers)
                chunks = [list(range(i, min(i + size, len(todo)))) for i in range(0, len(todo), size)]
                held: dict[Any, list] = {}  # future -> the points it runs
                for idx in chunks:
                    first = todo[idx[0]]
                    f = client.submit(
                        run_points,
                        [tasks[i] for i in idx],
                        pure=False,
                        key=f"points-{first.key}-{len(idx)}-{os.urandom(4).hex()}",
                        resources=_resources(plan, first),
                    )
                    held[f] = [todo[i] for i in idx]
                pending = set(held)
                ready = as_completed(list(held), with_results=True, raise_errors=False)  # (gathered as they end)
                n_done = 0
                while pending:
                    if intr():
                        interrupted = True
                        prog.line(
                            f"interrupted: {n_done} of {len(todo)} points done this time; writing the table "
                            "(--resume runs the rest)"
                        )
                        for f in pending:
                            f.cancel()
                        break
                    if not ready.has_ready():
                        time.sleep(0.05)
                        continue
                    for f, results in ready.next_batch(block=False):
                        pending.discard(f)
                        if isinstance(results, BaseException) or not isinstance(results, list):
                            results = [_failed(p, results) for p in held[f]]
                        for result in results:
                            p = by_key[result["key"]]
                            _keep(out, plan, p, result)
                            row = row_of(plan, p, result, version)
                            failures += row["status"] != "ok"
                            jw.add(row)
                            done[p.key] = row
                            n_done += 1
                    el = time.monotonic() - t0
                    rate = n_done / el if el > 0 else 0.0
                    eta = (len(todo) - n_done) / rate if rate > 0 else float("nan")
                    speed = f"{rate:.1f} pts/s" if rate >= 0.1 else f"{60 * rate:.1f} pts/min"
                    prog(n_done, len(todo), f"{n_done}/{len(todo)} {speed} {failures} failed ETA {eta:.0f}s")
    rows = [done[p.key] for p in plan.points if p.key in done]
    return _close(
        plan,
        out,
        rows,
        version,
        where=where,
        interrupted=interrupted,
        wall=time.monotonic() - t0,
        junit=junit,
        plots=plots,
        quiet=quiet,
    )


def _failed(p: Any, e: Any) -> dict[str, Any]:
    """The result of point ``p`` whose worker died too often (KilledWorker) or that failed in Dask itself."""
    name = type(e).__name__
    why = (
        f"its worker died {ALLOWED_FAILURES + 1} times running it (KilledWorker)"
        if name == "KilledWorker"
        else f"{name}: {e}"
    )
    return {"key": p.key, "status": "failed", "error": why, "summary": None}


def _chunk(plan: Plan, n: int, workers: int) -> int:
    """Points a task runs: one for up modes and small campaigns (a rerun after a worker's death, and the
    progress line, stay per point); for many sim points up to CHUNK_POINTS, keeping 20 tasks a worker."""
    if plan.mode != "sim":
        return 1
    return max(1, min(CHUNK_POINTS, n // (20 * workers)))


def _keep(out: Path, plan: Plan, p: Any, result: dict[str, Any]) -> None:
    """runs/<key>/: the point's scenario.yaml and summary.json (keep: all: the worker wrote the folder)."""
    folder = out / "runs" / p.key
    folder.mkdir(exist_ok=True)
    from swarm_emu.scenario.load import resolved_yaml

    if not (folder / "scenario.yaml").is_file():  # (the point's data is already the resolved form)
        (folder / "scenario.yaml").write_text(resolved_yaml(p.scenario), encoding="utf-8")
    if result.get("summary") is not None and not (folder / "summary.json").is_file():
        # (one line: json's C encoder, ten times the indented one's speed, which a 1,000-point campaign felt)
        (folder / "summary.json").write_text(json.dumps(result["summary"], default=str) + "\n", encoding="utf-8")


def columns(plan: Plan) -> list[str]:
    return [
        "point",
        *plan.axes,
        "seed",
        *plan.metrics,
        "status",
        "error",
        "wall_time_s",
        "worker",
        "scenario_hash",
        "version",
    ]


def meta_of(plan: Plan, version: str, cases: list[dict[str, Any]]) -> dict[str, Any]:
    c = plan.campaign
    return {
        "name": c.name,
        "description": c.description,
        "scenario": c.scenario,
        "mode": c.mode,
        "axes": list(plan.axes),
        "seeds": c.seeds,
        "metrics": plan.metrics,
        "faults": plan.fault_names,
        "version": version,
        "points": len(plan.points),
        "expectations": cases,
    }


def _close(
    plan: Plan,
    out: Path,
    rows: list[dict[str, Any]],
    version: str,
    *,
    where: str,
    interrupted: bool,
    wall: float,
    junit: Any,
    plots: bool,
    quiet: bool,
) -> dict[str, Any]:
    from swarm_emu.campaign.report import draw_report
    from swarm_emu.campaign.table import read_table

    complete = len(rows) == len(plan.points)
    cases = judge(plan, rows) if complete else []
    meta = meta_of(plan, version, cases)
    write_table(out / TABLE, rows, columns(plan), {"swarm_emu.campaign": json.dumps(meta, default=str)})
    errors = [r for r in rows if r["status"] != "ok"]
    passed = complete and not errors and all(c["passed"] for c in cases)
    summary = {
        "campaign": plan.campaign.name,
        "mode": plan.mode,
        "points": len(plan.points),
        "rows": len(rows),
        "errors": len(errors),
        "points_passed": sum(bool(r.get("passed")) for r in rows),
        "expectations": cases,
        "passed": passed,
        "interrupted": interrupted,
        "complete": complete,
        "wall_time_s": wall,
        "where": where,
        "version": version,
        "folder": str(out),
        "table": str(out / TABLE),
        "journal": str(out / JOURNAL),
    }
    if not complete:
        summary["unfinished"] = [f"{len(plan.points) - len(rows)} points have no row: --resume runs them"]
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n", encoding="utf-8")
    write_junit(out / "junit.xml", summary, plan.campaign.name)
    if junit:
        write_junit(junit, summary, plan.campaign.name)
    cols, _ = read_table(out / TABLE)
    draw_report(out, cols, meta, figures=plots)
    if not quiet:
        print(format_campaign(summary))
    return summary


def format_campaign(s: dict[str, Any]) -> str:
    lines = [
        f"campaign {s['campaign']}: {s['rows']}/{s['points']} points, {s['errors']} could not run, "
        f"{s['points_passed']} passed their scenario ({s['wall_time_s']:.1f} s)"
    ]
    for c in s["expectations"]:
        act = c["actual"]
        if isinstance(act, dict):
            vals = [v for v in act.values() if v is not None]
            act = f"{len(act)} cells, {min(vals):.4g}..{max(vals):.4g}" if vals else "no values"
        elif isinstance(act, float):
            act = f"{act:.4g}"
        lines.append(f"  {'PASS' if c['passed'] else 'FAIL'}  {c['name']}: {act}")
    for u in s.get("unfinished", []):
        lines.append(f"  unfinished: {u}")
    lines.append(f"  table {s['table']}; report {Path(s['folder']) / 'report.md'}")
    lines.append(f"campaign {'PASSED' if s['passed'] else 'FAILED'}")
    return "\n".join(lines)

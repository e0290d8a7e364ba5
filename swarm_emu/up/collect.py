"""What the vehicles of an `up` run leave behind, gathered into its run folder and closed like any run.

close_up_run   per-vehicle CSVs merged into trajectory.csv, link decisions into events.jsonl (in
               time order), each vehicle's final counters, the unfinished (died, stopped short,
               interrupted, stalled), then ``results.close.close_run``
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, cast

import numpy as np

from swarm_emu.results.close import close_run
from swarm_emu.results.linkstats import DecisionLog, LinkStats, aoi_summary, link_accounting, state_age_ms
from swarm_emu.results.metrics import connectivity_from_positions
from swarm_emu.results.runfolder import RunFolder, merge_vehicle_records, read_trajectory
from swarm_emu.scenario import Scenario
from swarm_emu.up.runclock import RUN_CLOCKS

__all__ = ["close_up_run"]


def close_up_run(
    sc: Scenario,
    folder: RunFolder,
    path: Path,
    swarm: Any,
    outcome: dict[str, Any],
    wall_s: float,
    startup_s: float,
    *,
    plots: bool,
    junit,
    quiet: bool,
    prog,
    mcap: bool = True,
) -> dict[str, Any]:
    """The vehicles' files merged into the run folder, then the run closed like any other."""
    ids, children, board = sc.ids, swarm.children, swarm.board
    survivors = [v for v in ids if children[v].exit in (0, None) and board.final(v)]
    # a process a fault of the scenario killed (kill, restart) is not a death of the run
    died = [
        {"id": v, "exit": children[v].exit, "what": children[v].what()}
        for v in ids
        if children[v].exit not in (0, None) and not children[v].expected
    ]
    # a vehicle down for a while (killed, then a new process; frozen) stays where it was meanwhile
    t, got_ids, eta, eta_dot = merge_vehicle_records(
        [path / "vehicles" / f"{v}.csv" for v in ids],
        path / "trajectory.csv",
        ids=survivors or None,
        hold_gaps=_had_process_faults(swarm),
    )
    for v in ids:  # (the CSVs hold the same rows: these were for the close alone)
        (path / "vehicles" / f"{v}.traj.bin").unlink(missing_ok=True)
    link_stats = _merge_link_events(folder, path, ids, sc)
    vehicle_events = _merge_vehicle_events(folder, path, ids)
    replay, replay_error = _write_replay(sc, path, vehicle_events)
    stack = _measure_stack(sc, path, link_stats) if sc.link.external is not None else None
    stats = _vehicle_stats(path, ids, board, children)
    aoi = {d["id"]: a for d in stats if (a := d.pop("aoi"))}
    silence = {
        f"{j}->{d['id']}": round(x, 6) for d in stats for j, x in (d.pop("silence_max_s") or {}).items()
    }  # per-neighbour summaries, kept out of the detail
    books = link_accounting(
        {d["id"]: d.pop("sent") or 0 for d in stats},
        {d["id"]: {int(s): r for s, r in (d.pop("accounting") or {}).items()} for d in stats},
    )
    if not books["balanced"]:
        folder.event("accounting_unbalanced", pairs=books["unbalanced"])
    if books["admitted_over_sent"]:  # frames in a vehicle's name that it never sent: a spoofer, or a stack's copies
        folder.event("admitted_over_sent", pairs=books["admitted_over_sent"])
    extra = {
        "mode": "up",
        "clock": sc.clock,
        "transport": sc.transport,
        "endpoint": swarm.endpoint,
        "seed": sc.seed,
        "wall_time_s": wall_s,
        "startup_s": startup_s,
        "interrupted": outcome["interrupted"],
        "stalled": outcome["stalled"],
        "host_cpu": outcome.get("host_cpu"),  # the machine's cores over the run (swarm_emu.up.hostcpu)
        "died": died,
        "survivors": survivors,
        **({"process_faults": _process_faults(swarm, vehicle_events)} if _had_process_faults(swarm) else {}),
        "vehicles_detail": stats,
        **_aggregate(stats, sc, board),
        "link": link_stats.summary(),
        "age_of_information": aoi_summary(aoi),
        "link_accounting": books,
        "silence_max_s": silence,
        **({"stack": stack} if stack is not None else {}),
        **({"swarm_link": _line_summary(sc, stats)} if sc.mavlink.swarm_link is not None else {}),
        **(
            {"external_vehicles": {str(d["id"]): d["external"] for d in stats if d.get("external")}}
            if sc.vehicles.external
            else {}
        ),
        **({"hosts": swarm.hosts.summary()} if getattr(swarm, "hosts", None) is not None else {}),
        "ground_station": _ground_summary(sc, stats, vehicle_events, swarm.gcs_holder),
        "replay": replay,
        **({"replay_error": replay_error} if replay_error else {}),
        "access": {
            **(
                swarm.access.summary(swarm.external_credentials)
                if swarm.router is not None
                else {"mode": "external-router", "external_publish": [], "external_credentials": None}
            ),
            "mavlink_control": sc.gcs_control,
        },
    }
    got = [int(v) for v in got_ids]
    conn = connectivity_from_positions(t, eta, sc.link_spec, got) if len(t) else None
    # every vehicle's step budget is known here: one that stopped short is an unfinished run, whatever
    # told it to stop (a forged clock message on an open router, say) and whatever the formation did
    # (by the step it reached: a new process of a killed vehicle, or a frozen one, ran fewer of them)
    short = [
        f"vehicle {d['id']} stopped after {_reached(d)} of {sc.steps} steps"
        for d in stats
        if d["exit"] in (0, None) and _reached(d) < sc.steps
    ]
    unfinished = (
        [f"vehicle {d['id']} {d['what']}" for d in died]
        + short
        + ["interrupted"] * outcome["interrupted"]
        + ["stalled"] * outcome["stalled"]
    )
    return close_run(
        folder,
        sc,
        t,
        got,
        eta,
        eta_dot,
        connectivity=conn,
        extra=extra,
        unfinished=unfinished,
        write_trajectory=False,
        figures=plots,
        mcap=mcap,
        link_stats=link_stats,
        junit=junit,
        quiet=quiet,
        before_summary=None if quiet else board.final_table(stats),
    )


def _measure_stack(sc: Scenario, path: Path, link_stats: LinkStats) -> dict[str, Any]:
    """The comms stack under test, measured (swarm_emu.stack.measure): its books in summary.json, its frames
    in stack_frames.npz (what `swarm-emu fit-link` fits), and in the link figures as a modelled link's."""
    from swarm_emu.stack.measure import FRAMES_FILE, link_records, measure

    summary, frames = measure(path, sc, read_trajectory(path / "trajectory.csv"))
    np.savez_compressed(path / FRAMES_FILE, **cast(dict[str, Any], frames))  # (arrays, named)
    link_stats.add_records(link_records(frames))
    return summary


def _had_process_faults(swarm: Any) -> bool:
    return swarm.faults is not None and bool(swarm.faults.done)


def _reached(d: dict[str, Any]) -> int:
    return d["k"] if d.get("k") is not None else (d["steps"] or 0)


def _process_faults(swarm: Any, events: list[dict[str, Any]]) -> dict[str, Any]:
    """What the process faults and adversaries did: each action with how late it was (real time), each new
    process with how long after its kill it sent again, and the processes each vehicle had."""
    acts = swarm.faults.done
    joined = {(e["vehicle"], e.get("life")): e for e in events if e.get("event") == "joined"}
    rejoins = []
    for a in acts:
        if a["op"] == "spawn" and not a.get("skipped"):
            j = joined.get((a["vehicle"], a.get("life")))
            kill = next(
                (
                    b
                    for b in reversed(acts)
                    if b["op"] == "kill" and b["vehicle"] == a["vehicle"] and b["wall"] <= a["wall"]
                ),
                None,
            )
            rejoins.append(
                {
                    "vehicle": a["vehicle"],
                    "life": a.get("life"),
                    "fault": a["fault"],
                    "first_frame_k": j and j["k"],
                    "kill_to_first_frame_s": (j["wall"] - kill["wall"]) if j and kill else None,
                    "start_to_first_frame_s": (j["wall"] - a["wall"]) if j else None,
                }
            )
    late = [a["late_ms"] for a in acts if a.get("late_ms") is not None]
    return {
        "actions": acts,
        "rejoins": rejoins,
        "onset_late_ms": {
            "n": len(late),
            "p50": float(np.percentile(late, 50)) if late else None,
            "p99": float(np.percentile(late, 99)) if late else None,
            "max": max(late) if late else None,
        },
        "processes": {
            str(v): [{"pid": c.proc.pid, "exit": c.exit, "what": c.what()} for c in lives]
            + [{"pid": swarm.children[v].proc.pid, "exit": swarm.children[v].exit, "what": swarm.children[v].what()}]
            for v, lives in sorted(swarm.lives.items())
        },
    }


def _read_jsonl(path: Path, ids: list[int], kind: str) -> list[dict[str, Any]]:
    """The records of every vehicle's ``vehicles/<id>.<kind>.jsonl`` (a torn last line, of a killed vehicle,
    left out)."""
    recs = []
    for v in ids:
        f = path / "vehicles" / f"{v}.{kind}.jsonl"
        if f.exists():
            for line in f.read_text(encoding="utf-8").splitlines():
                try:
                    recs.append(json.loads(line))
                except ValueError:
                    continue
    return recs


def _merge_link_events(folder: RunFolder, path: Path, ids: list[int], sc: Scenario) -> LinkStats:
    """Every vehicle's link decisions (vehicles/<id>.link.bin) into link_decisions.npy, receiver after
    receiver, each in the order it decided; and their statistics.  The vehicles' files go once merged."""
    from swarm_emu.results.faults import windows

    stats = LinkStats(windows(sc))
    files = [f for v in ids if (f := path / "vehicles" / f"{v}.link.bin").exists()]
    if not files:
        return stats
    log = DecisionLog(path)
    for f in files:
        log.add_file(f, stats.add_records)
    log.close()
    for f in files:
        f.unlink()
    return stats


def _merge_vehicle_events(folder: RunFolder, path: Path, ids: list[int]) -> list[dict[str, Any]]:
    """The vehicles' own events (ground-station links, parameters set) into events.jsonl, in step order."""
    recs = _read_jsonl(path, ids, "events")
    recs.sort(key=lambda r: (r.get("k", 0), r.get("vehicle", 0)))
    folder.lines("".join(json.dumps(r) + "\n" for r in recs))
    return recs


def _live_faults(sc: Scenario, events: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The faults ground stations injected (MAV_CMD_INJECT_FAILURE), as scheduled faults of the scenario."""
    cleared = {(e["vehicle"], e["fault"], e["k0"]): e["k1"] for e in events if e.get("event") == "fault_cleared"}
    out = []
    for e in events:
        if e.get("event") != "fault_injected":
            continue
        kind = e["fault"]
        k0 = e.get("at_k", e["k"])
        f: dict[str, Any] = {
            "type": kind,
            "at_s": k0 / sc.rate_hz,
            "vehicles": [e["vehicle"]],
            "name": f"injected-{kind}-{e['vehicle']}-{k0}",
        }
        if kind == "radio_off":  # scheduled, it is the link model's blackout of the vehicle, both ways
            f.update(type="blackout", direction="both")
        k1 = cleared.get((e["vehicle"], kind, k0))
        if k1 is not None:
            f["until_s"] = k1 / sc.rate_hz
        if kind == "thruster":
            f["fraction"] = e["value"]
        elif kind == "wrong":
            f["bias_m"] = list(e["value"])
        out.append(f)
    return out


def _live_link_faults(sc: Scenario, events: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The link faults injected live (``swarm-emu inject``), as scheduled faults: from the step the
    orchestrator chose for every vehicle, to the step a clear chose."""
    out: list[dict[str, Any]] = []
    open_: dict[str, list[dict[str, Any]]] = {}
    for e in events:
        if e.get("event") == "inject_request" and e.get("fault") == "link":
            f = {
                "type": e["type"],
                "at_s": e["k0"] / sc.rate_hz,
                "name": f"live-{e['type']}-{e['k0']}",
                **(e.get("spec") or {}),
            }
            out.append(f)
            open_.setdefault(e["type"], []).append(f)
        elif e.get("event") == "clear_request" and e.get("fault") == "link":
            for f in open_.pop(e["type"], []):
                f["until_s"] = max(e["k1"] / sc.rate_hz, f["at_s"] + 1.0 / sc.rate_hz)
    return out


def _requests(path: Path) -> list[dict[str, Any]]:
    """What the orchestrator forwarded of tools' requests (its inject_request and clear_request events)."""
    out: list[dict[str, Any]] = []
    try:
        lines = (path / "events.jsonl").read_text(encoding="utf-8").splitlines()
    except OSError:
        return out
    for line in lines:
        if '_request"' in line:
            try:
                out.append(json.loads(line))
            except ValueError:
                continue
    return out


def _write_replay(sc: Scenario, path: Path, events: list[dict[str, Any]]) -> tuple[str | None, str | None]:
    """scenario-replay.yaml: the resolved scenario with what ground stations did live, each at the step it
    took effect: parameter sets added to its ``parameters`` schedule (the last of each parameter at each
    step: the value that step ran with), injected failures to its ``faults``.  Returns (the file, None),
    (None, None) if they did nothing, or (None, why) if the replay would not load as a scenario (it is
    then not written: a replay file always loads)."""
    live = [e for e in events if e.get("event") == "param_set" and e.get("by") != "schedule"]
    injected = _live_faults(sc, events) + _live_link_faults(sc, _requests(path))
    if not live and not injected:
        return None, None
    import msgspec

    from swarm_emu.errors import ScenarioError
    from swarm_emu.scenario import load_scenario, scenario_yaml, with_overrides

    last = {(e["vehicle"], e["name"], e["k"]): e for e in live}  # (in step order: the last set of a step wins)
    sets = [msgspec.to_builtins(p) for p in sc.parameters] + [
        {"at_s": e["k"] / sc.rate_hz, "vehicle": e["vehicle"], "name": e["name"], "value": e["value"]}
        for e in last.values()
    ]
    faults = [{k: v for k, v in msgspec.to_builtins(f).items() if v is not None} for f in sc.faults] + injected
    target = path / "scenario-replay.yaml"
    try:
        replay = with_overrides(
            sc, "the run's live changes", parameters=sorted(sets, key=lambda p: p["at_s"]), faults=faults
        )
        text = (
            "# the run's scenario with its live parameter sets as a schedule: `swarm-emu up` or `sim` of this "
            "file\n# sets them at the same steps\n" + scenario_yaml(replay)
        )
        target.write_text(text, encoding="utf-8")
        load_scenario(target)  # what a user will do with it: it must load
    except ScenarioError as e:
        target.unlink(missing_ok=True)
        return None, f"the run's live changes do not make a scenario that loads: {e}"
    return "scenario-replay.yaml", None


def _ground_summary(
    sc: Scenario, stats: list[dict[str, Any]], events: list[dict[str, Any]], holder: dict[str, Any] | None = None
) -> dict[str, Any] | None:
    """What ground stations saw and did: frames sent to them, requests answered, links, parameters set."""
    if sc.mavlink.gcs_addr is None:
        return None
    per = {d["id"]: d.get("ground") or {} for d in stats}
    return {
        "endpoint": sc.mavlink.gcs,
        "control": sc.gcs_control,
        "port_holder": holder,
        "control_refused": sum(g.get("control_refused", 0) for g in per.values()),
        "frames_sent": sum(g.get("sent", 0) for g in per.values()),
        "datagrams_received": sum(g.get("received", 0) for g in per.values()),
        "requests_answered": sum(g.get("answered", 0) for g in per.values()),
        "links_up": sum(1 for e in events if e.get("event") == "gcs_link_up"),
        "links_lost": sum(1 for e in events if e.get("event") == "gcs_link_lost"),
        "params_set": [
            {k: e[k] for k in ("vehicle", "name", "value", "k", "t") if k in e}
            for e in events
            if e.get("event") == "param_set"
        ],
        "params_refused": [
            {k: e[k] for k in ("vehicle", "name", "value", "k", "why") if k in e}
            for e in events
            if e.get("event") == "param_refused"
        ],
    }


def _vehicle_stats(path: Path, ids, board, children) -> list[dict[str, Any]]:
    out = []
    for v in ids:
        st = board.final(v) or board.latest(v) or {}
        f = path / "vehicles" / f"{v}.stats.json"
        if f.exists():
            try:
                st = json.loads(f.read_text())
            except ValueError:
                pass
        keep = {
            k: st.get(k)
            for k in (
                "aoi",
                "silence_max_s",
                "steps",
                "k",
                "skipped",
                "life",
                "rx",
                "rejected",
                "misses",
                "lateness_p50_ms",
                "lateness_p99_ms",
                "age_p50_ms",
                "age_p99_ms",
                "age_max_ms",
                "resends",
                "stall_s",
                "neighbours",
                "cpu_s",
                "cpu_main_thread_s",
                "maxrss_mb",
                "rss_mb",
                "pss_mb",
                "uss_mb",
                "delivery_err_p50_ms",
                "delivery_err_p99_ms",
                "delivery_err_max_ms",
                "loop_s",
                "loop_cpu_s",
                "queue_dropped",
                "sent",
                "accounting",
                "ground",
                "udp",
                "cells",
                "kernel_loads",
                "line",
                "external",
            )
        }
        out.append({"id": v, "pid": children[v].proc.pid, "exit": children[v].exit, **keep})
    return out


def _aggregate(stats: list[dict[str, Any]], sc: Scenario, board: Any) -> dict[str, Any]:
    steps = sum(s["steps"] or 0 for s in stats)
    misses = sum(s["misses"] or 0 for s in stats)
    rejected: dict[str, int] = {}
    for s in stats:
        for k, n in (s.get("rejected") or {}).items():
            rejected[k] = rejected.get(k, 0) + n
    return {
        "deadline_miss_rate": (misses / steps) if steps and RUN_CLOCKS[sc.clock].misses_count else 0.0,
        **state_age_ms([s.get("age_p50_ms") for s in stats], [s.get("age_p99_ms") for s in stats]),
        "frames_rejected": rejected,
        "memory": {**_memory(stats), **board.memory_series()},
        "health_series": board.health_series(),
    }


def _line_summary(sc: Scenario, stats: list[dict[str, Any]]) -> dict[str, Any]:
    """The vehicles' byte-stream lines together (``mavlink.swarm_link``): frames offered, sent, dropped at
    the sender's queue, bytes, framing errors, RADIO_STATUS back-off; each vehicle's in vehicles_detail."""
    from swarm_emu.up.stream_plan import load_lines

    lines = [s["line"] for s in stats if s.get("line")]
    total = {
        k: sum(ln.get(k, 0) for ln in lines)
        for k in (
            "offered",
            "sent",
            "queue_dropped",
            "bytes_sent",
            "not_connected",
            "frames_in",
            "bad_frame",
            "noise_bytes",
            "not_member",
            "radio_status",
            "reconnects",
        )
    }
    dur = sc.duration_s
    return {
        **total,
        "sent_hz_per_vehicle": total["sent"] / dur / max(1, len(lines)),
        "dropped_share": total["queue_dropped"] / total["offered"] if total["offered"] else 0.0,
        "slowdown_max_ms": max((ln.get("slowdown_max_ms", 0) for ln in lines), default=0),
        "load": load_lines(sc),
    }


def _memory(stats: list[dict[str, Any]]) -> dict[str, Any]:
    """Per vehicle at its end (mean and max, MB): RSS, PSS (shared pages divided among their sharers: what
    the swarm really uses is the sum) and USS (its own pages); the machine's memory still available."""
    from swarm_emu.up.procinfo import available_mb

    out: dict[str, Any] = {}
    for k in ("rss_mb", "pss_mb", "uss_mb"):
        v = [s[k] for s in stats if s.get(k) is not None]
        out[k] = {"mean": float(np.mean(v)), "max": max(v), "sum": float(sum(v))} if v else None
    out["machine_available_mb"] = available_mb()
    return out

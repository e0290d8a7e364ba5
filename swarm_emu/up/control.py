"""Live control of a running `up`: ``swarm-emu inject``, ``clear`` and ``status``, and the orchestrator's side.

A tool puts a JSON request on ``swarm/<run>/request`` (the run's external credentials may, and nothing
else: ``swarm_emu.up.access``); the orchestrator checks it and answers on ``swarm/<run>/reply`` with the
request's id:

    {"id", "op": "inject", "fault": {"type": thruster|wrong|stuck, "vehicles": [...], "fraction"|"bias_m"}}
    {"id", "op": "clear", "fault": {"type", "vehicles"}}
    {"id", "op": "inject", "fault": {"type": blackout|partition|one_way|loss_burst|delay_spike, ...its keys}}
                      (real time) a link fault for the whole swarm, for frames sent from one step on, chosen
                      LINK_LEAD_S ahead of the furthest vehicle; ``clear`` with its type ends it the same way
    {"id", "op": "status"}

An accepted inject or clear goes to the vehicles on ``swarm/<run>/control``; each vehicle begins (or
ends) the fault LIVE_LEAD_STEPS steps later, records it with that step (``fault_injected``,
``fault_cleared`` in events.jsonl), and the run's scenario-replay.yaml holds it as a scheduled fault.
A request that names a vehicle not running, a fault that cannot be live, or bad parameters is
refused with a reason (the tool exits 2); no answer within the timeout is exit 3.
"""

from __future__ import annotations

import json
import math
import re
import secrets
import time
from pathlib import Path
from typing import Any

from link.names import NAME_RE
from swarm_emu.errors import InputError, RunError
from swarm_emu.files import MIB, FileRefused, read_text_bounded
from swarm_emu.scenario.faultspec import LIVE_LINK_FAULTS  # (the kinds declared once)
from swarm_emu.up.runclock import RUN_CLOCKS
from vehicle.faults import LIVE as LIVE_FAULTS  # type -> the key of its value

__all__ = ["serve", "ask", "read_endpoints", "tool_config", "wait_started", "LIVE_FAULTS"]
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic)/[A-Za-z0-9.\-\[\]:]+:\d{1,5}$")


MAX_REQUEST_BYTES = 4096

# a live link fault begins (or ends) for frames sent this long after the swarm's furthest vehicle: every
# vehicle hears it before then (control messages take milliseconds), so all apply it from the same step
LINK_LEAD_S = 0.2


def _check_link(sc, req: dict[str, Any], f: dict[str, Any], alive: list[int], board) -> dict[str, Any]:
    """A link fault for the whole swarm, checked as the scenario's faults are, from one step for all."""
    import msgspec

    from link.model import DROP_FAULTS
    from swarm_emu.scenario.faultspec import Fault
    from swarm_emu.scenario.linkspec import fault_pairs

    kind = f["type"]
    if not RUN_CLOCKS[sc.clock].live_link_faults:
        raise ValueError(f"a live {kind} needs clock: realtime ({RUN_CLOCKS[sc.clock].why_not_live})")
    if kind not in DROP_FAULTS and sc.link_spec.ideal:
        raise ValueError(
            f"a live {kind} needs the link model, and this run's link is ideal (the compiled fast "
            "path): schedule it in the scenario's faults, or give the link a delay or a loss model"
        )
    k_now = max([(board.latest(v) or {}).get("k", 0) for v in alive] or [0])
    lead = max(2, round(LINK_LEAD_S * sc.rate_hz))
    msg: dict[str, Any] = {"op": req["op"], "fault": "link", "type": kind, "vehicles": alive, "id": req["id"]}
    if req["op"] == "clear":
        msg["k1"] = k_now + lead
        return msg
    spec = {k: v for k, v in f.items() if k != "type"}
    try:
        fault = msgspec.convert({"type": kind, "at_s": 0.0, **spec}, Fault)
    except msgspec.ValidationError as e:
        raise ValueError(f"{kind}: {e}") from None
    for key in ("vehicles", "src", "dst"):
        bad = [v for v in getattr(fault, key, None) or [] if v not in sc.ids]
        if bad:
            raise ValueError(f"{kind}: {key} {bad[0]} is not a vehicle of run {sc.name} (1..{sc.count})")
    for g in getattr(fault, "groups", None) or []:
        bad = [v for v in g if v not in sc.ids]
        if bad:
            raise ValueError(f"{kind}: groups: {bad[0]} is not a vehicle of run {sc.name} (1..{sc.count})")
    msg.update(
        k0=k_now + lead,
        pairs=sorted(fault_pairs(fault, sc.ids)),
        loss=getattr(fault, "loss", 1.0),
        extra_delay_ms=getattr(fault, "extra_delay_ms", 0.0),
        spec=spec,
    )
    return msg


def _check(sc, req: dict[str, Any], alive: list[int], board=None) -> dict[str, Any]:
    """The control message for the vehicles, or ValueError saying what is wrong with the request."""
    f = req.get("fault")
    if not isinstance(f, dict):
        raise ValueError('a fault is required: {"type": ..., "vehicles": [...]}')
    kind = f.get("type")
    if kind in LIVE_LINK_FAULTS:
        return _check_link(sc, req, f, alive, board)
    if kind not in LIVE_FAULTS:
        raise ValueError(
            f"type {kind!r} cannot be injected live; valid: {', '.join([*LIVE_FAULTS, *LIVE_LINK_FAULTS])} (the rest are "
            "scheduled in the scenario's faults)"
        )
    if kind == "radio_off" and req.get("op") == "inject" and not RUN_CLOCKS[sc.clock].radio_off:
        raise ValueError(
            "radio_off needs clock: realtime (a vehicle that sends nothing holds a lockstep swarm; "
            "schedule a blackout in the scenario instead)"
        )
    vs = f.get("vehicles")
    if not isinstance(vs, list) or not vs or not all(isinstance(v, int) and not isinstance(v, bool) for v in vs):
        raise ValueError("vehicles must be a list of vehicle ids")
    missing = [v for v in vs if v not in alive]
    if missing:
        raise ValueError(f"no running vehicle {missing[0]} in run {sc.name} (running: {alive})")
    msg: dict[str, Any] = {"op": req["op"], "fault": kind, "vehicles": vs, "id": req["id"]}
    key = LIVE_FAULTS[kind]
    if req["op"] == "inject" and key == "fraction":
        x = f.get("fraction")
        if not isinstance(x, (int, float)) or not 0 <= x <= 1:
            raise ValueError(f"fraction must be a number in [0, 1], not {x!r}")
        if x > 0 and sc.limits.max_accel_mps2 is None:
            raise ValueError("a thruster fraction above 0 cuts limits.max_accel_mps2, which this run does not set")
        msg["value"] = float(x)
    elif req["op"] == "inject" and key == "bias_m":
        b = f.get("bias_m")
        if not (
            isinstance(b, list) and len(b) == 3 and all(isinstance(x, (int, float)) and math.isfinite(x) for x in b)
        ):
            raise ValueError(f"bias_m must be [north, east, down] in m, not {b!r}")
        msg["value"] = [float(x) for x in b]
    else:
        msg["value"] = None
    return msg


def serve(sc, polled, transport, keys, folder, board, alive: list[int]) -> None:
    """Answer what tools asked since the last call (the orchestrator's supervision loop calls it)."""
    for _, data in polled.poll():
        if len(data) > MAX_REQUEST_BYTES:
            continue  # (no id to answer to that is worth reading)
        try:
            req = json.loads(data)
        except ValueError:
            continue
        if not isinstance(req, dict) or not isinstance(req.get("id"), str) or len(req["id"]) > 64:
            continue
        op = req.get("op")
        reply: dict[str, Any] = {"id": req["id"], "op": op}
        try:
            if op == "status":
                reply.update(
                    ok=True,
                    run=sc.name,
                    clock=str(sc.clock),
                    steps=sc.steps,
                    running=alive,
                    k={str(v): (board.latest(v) or {}).get("k") for v in alive},
                )
            elif op in ("inject", "clear"):
                msg = _check(sc, req, alive, board)
                transport.put(keys.control, json.dumps(msg).encode())
                folder.event(f"{op}_request", **{k: v for k, v in msg.items() if k not in ("op", "pairs")})
                if msg["fault"] == "link":
                    at = msg.get("k0", msg.get("k1"))
                    reply.update(
                        ok=True,
                        message=f"{op} {msg['type']}: for frames sent from step {at} (t = "
                        f"{at / sc.rate_hz:.2f} s) on, at every vehicle",
                    )
                else:
                    reply.update(
                        ok=True,
                        message=f"{op} {msg['fault']} on {msg['vehicles']}: takes effect 2 steps "
                        "after each vehicle hears it (its step is in events.jsonl)",
                    )
            else:
                raise ValueError(f"op {op!r}: valid: inject, clear, status")
        except ValueError as e:
            reply.update(ok=False, error=str(e))
        except Exception as e:  # noqa: BLE001 - what an outsider sends never brings the run down
            folder.event("request_failed", op=op, error=f"{type(e).__name__}: {e}")
            reply.update(ok=False, error=f"the orchestrator could not carry it out ({type(e).__name__}: {e})")
        transport.put(keys.reply, json.dumps(reply).encode())


def read_endpoints(run: Path) -> dict[str, Any]:
    """The run folder's endpoints.json, checked as far as a tool relies on it (a JSON object naming the run
    and its router); InputError naming the file and what is wrong."""
    path = run / "endpoints.json"
    if not path.exists():
        raise InputError(f"{run}: not a run folder of `swarm-emu up` (no endpoints.json)")
    try:
        data = json.loads(read_text_bounded(path, 16 * MIB, "endpoints file"))
    except FileRefused as e:
        raise InputError(str(e)) from None
    except ValueError as e:
        raise InputError(f"{path}: not JSON ({e}); a run's endpoints.json is written by `swarm-emu up`") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: a JSON {type(data).__name__}, not the object `swarm-emu up` writes")
    run_name, router = data.get("run"), data.get("router")
    if not isinstance(run_name, str) or not NAME_RE.fullmatch(run_name):
        raise InputError(f"{path}: run {run_name!r} is not a run name (1-64 of A-Z a-z 0-9 _ -)")
    if router is not None and not (isinstance(router, str) and _ENDPOINT.fullmatch(router)):
        raise InputError(f"{path}: router {router!r} is not a Zenoh endpoint such as tcp/127.0.0.1:7447")
    return data


def wait_started(run: Path, timeout_s: float) -> tuple[dict[str, Any], float | None]:
    """(the run's endpoints, its start_wall: None in lockstep) once the run in folder ``run`` has started
    (run_start in events.jsonl); RunError if it has not within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        ev = run / "events.jsonl"
        if (run / "endpoints.json").exists() and ev.exists():
            for line in ev.read_text(errors="replace").splitlines():
                if '"run_start"' in line:
                    return read_endpoints(run), json.loads(line).get("start_wall")
        if time.monotonic() > deadline:
            raise RunError(f"{run}: no run started there within {timeout_s:g} s (no run_start in events.jsonl)")
        time.sleep(0.05)


def tool_config(run: Path, ep: dict[str, Any]) -> Any:
    """The Zenoh client configuration a tool joins the run in folder ``run`` with: its external credentials
    (private/zenoh-external.json5), or the router's address for an --insecure run."""
    import zenoh

    creds = run / "private" / "zenoh-external.json5"
    if creds.exists() or creds.is_symlink():
        try:
            conf = zenoh.Config.from_json5(read_text_bounded(creds, MIB, "credentials file", private=True))
        except FileRefused as e:
            raise InputError(str(e)) from None
        except (zenoh.ZError, ValueError, TypeError) as e:
            why = " ".join(str(e).split())  # (Zenoh's parse errors draw the line in several)
            raise InputError(f"{creds}: not the run's Zenoh credentials ({type(e).__name__}: {why})") from None
    else:  # an --insecure run
        from link.zenoh_transport import zenoh_config

        try:
            conf = zenoh_config("client", connect=[ep["router"]])
        except (zenoh.ZError, ValueError, TypeError) as e:
            why = " ".join(str(e).split())
            raise InputError(
                f"{run / 'endpoints.json'}: router {ep['router']!r} is not a Zenoh endpoint ({why})"
            ) from None
    return conf


def ask(run: str | Path, request: dict[str, Any], timeout_s: float = 5.0) -> dict[str, Any]:
    """Send ``request`` to the run in folder ``run`` and return its answer (RunError if none comes)."""
    import zenoh

    run = Path(run)
    ep = read_endpoints(run)
    name = ep["run"]
    conf = tool_config(run, ep)
    request = {**request, "id": secrets.token_hex(8)}
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as e:
        raise RunError(f"{run}: cannot reach the run's router ({e}); is it still running?") from None
    try:
        answers = session.declare_subscriber(f"swarm/{name}/reply", zenoh.handlers.RingChannel(64))
        time.sleep(0.2)  # (the subscription's route in place before the request goes)
        session.put(f"swarm/{name}/request", json.dumps(request).encode())
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            s = answers.try_recv()
            if s is None:
                time.sleep(0.02)
                continue
            try:
                rep = json.loads(s.payload.to_bytes())
            except ValueError:
                continue
            if isinstance(rep, dict) and rep.get("id") == request["id"]:
                return rep
        raise RunError(f"{run}: no answer from run {name} within {timeout_s:g} s; is it still running?")
    finally:
        session.close()

"""What a vehicle does differently under a vehicle fault, and its parameter schedule, applied by ``Node``.

    broadcast       wrong: its position as broadcast is off by a bias; stuck: it keeps broadcasting the
                    state it had when the fault began (stamped with the current time, so it is taken)
    step_params     thruster: its acceleration limit cut to a fraction while the fault lasts (0: none at all)
    inject, clear   a fault begun or ended now, live (a ground station's MAV_CMD_INJECT_FAILURE)
    drop_held       an ideal link's held frames that a blackout, partition or one_way hits, dropped
    link_inject, link_clear   a link fault begun or ended live
    on_control      the orchestrator's control message of a live fault, to inject or clear (either kind)
    apply_schedule  the scenario's ``parameters`` due by this step, set before it (vehicle.params)
    FaultState      what a vehicle's faults keep between steps (the stuck state, the ideal link's drops,
                    the link faults begun live); the rest is the Node's public state and methods

``NodeConfig.faults`` holds (k0, k1, kind, value): the fault is on for steps k0 <= k < k1, the same in
``sim`` and in every vehicle process, so lockstep runs with faults stay equal.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, cast

import numpy as np

if TYPE_CHECKING:
    from vehicle.kernels import StepParams
    from vehicle.node import Node

__all__ = [
    "FaultState",
    "link_inject",
    "link_clear",
    "broadcast",
    "step_params",
    "apply_schedule",
    "drop_held",
    "inject",
    "clear",
    "FOREVER",
    "LIVE_LEAD_STEPS",
    "LIVE",
    "on_control",
]

# the vehicle faults that can be begun live, and how their value is given; radio_off (a ground station's
# MAVLINK_SIGNAL OFF, real time only): the vehicle sends no state and takes none, as a blackout of it
LIVE = {"thruster": "fraction", "wrong": "bias_m", "stuck": None, "radio_off": None}


@dataclass
class FaultState:
    """What a vehicle's faults keep between steps."""

    # ideal link with faults that drop frames whole: (reason, t0 us, t1 us, senders' slots it blocks)
    drops: list[tuple[str, float, float, np.ndarray]] = field(default_factory=list)
    stuck: tuple | None = None  # stuck fault: (its k0, the state it keeps sending)
    live_links: list = field(default_factory=list)  # link faults begun live (link_inject)
    base_drops: list | None = None  # the ideal link's drops before them

    @classmethod
    def of(cls, cfg: Any, ids: list[int], ideal: bool) -> "FaultState":
        """A vehicle's, at its start (``cfg``: its NodeConfig; ``ids``: the swarm's, in slot order)."""
        drops = (
            [
                (f.kind, f.t0_s * 1e6, f.t1_s * 1e6, np.array([(s, cfg.vid) in f.pairs for s in ids]))
                for f in cfg.link.drop_faults(cfg.vid)
            ]
            if ideal
            else []
        )
        return cls(drops=drops)


def muted(node: "Node") -> bool:
    """Whether a radio_off fault is on at the node's step."""
    k = node.k
    return any(kind == "radio_off" and k0 <= k < k1 for k0, k1, kind, _ in node.cfg.faults)


def drop_heard(node: "Node", now_us: int) -> None:
    """radio_off: what the node heard, due by now, dropped (reason blackout) instead of used."""
    usec, _ = node.held_frames()
    node.drop_held_frames(usec <= now_us, "blackout")
    if node.rxlink is not None:
        node.rxlink.drop_held(now_us=now_us, reason="blackout")


def broadcast(node: "Node", eta: np.ndarray, eta_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The state the node broadcasts at its step, under its wrong and stuck faults."""
    for k0, k1, kind, value in node.cfg.faults:
        if k0 <= node.k < k1:
            if kind == "wrong":
                eta = eta.copy()
                eta[:3] += value
            elif kind == "stuck":
                fs = node.fault_state
                if fs.stuck is None or fs.stuck[0] != k0:
                    fs.stuck = (k0, eta.copy(), eta_dot.copy())
                eta, eta_dot = fs.stuck[1], fs.stuck[2]
    return eta, eta_dot


def step_params(node: "Node") -> "StepParams":
    """The step's parameters under the node's thruster faults."""
    params = node.params
    for k0, k1, kind, value in node.cfg.faults:
        if kind == "thruster" and k0 <= node.k < k1:
            gain = cast(float, value)  # (a thruster fault's value is its remaining fraction)
            params = params._replace(max_accel_mps2=params.max_accel_mps2 * gain if gain > 0 else 0.0)
    return params


FOREVER = 1 << 62  # the end step of a live fault not yet cleared
LIVE_LEAD_STEPS = 2  # a live fault begins (or ends) this many steps after it is asked for: by then no frame
#                      or step of the vehicle has been made without it, so it acts exactly as a scheduled one


def inject(node: "Node", kind: str, value) -> int | None:
    """Begin a vehicle fault LIVE_LEAD_STEPS from now, as a scheduled one would; returns that step, or
    None if the same fault (kind and value) is on already and not cleared: injecting it again changes nothing."""
    import dataclasses

    if any(f[2] == kind and f[1] == FOREVER and f[3] == value for f in node.cfg.faults):
        return None
    k0 = node.k + LIVE_LEAD_STEPS
    node.cfg = dataclasses.replace(node.cfg, faults=node.cfg.faults + ((k0, FOREVER, kind, value),))
    return k0


def clear(node: "Node", kind: str) -> list[tuple[int, int, str, object]]:
    """End the live faults of ``kind`` still on, LIVE_LEAD_STEPS from now; returns them as they now are
    (k0, k1, kind, value)."""
    import dataclasses

    ended, out = [], []
    for f in node.cfg.faults:
        if f[2] == kind and f[1] == FOREVER:
            f = (f[0], max(node.k + LIVE_LEAD_STEPS, f[0] + 1), f[2], f[3])
            ended.append(f)
        out.append(f)
    node.cfg = dataclasses.replace(node.cfg, faults=tuple(out))
    return ended


def drop_held(node: "Node") -> None:
    """Ideal link under drop faults (blackout, partition, one_way): the held frames a fault hits (by sender
    and sample time, as the link model decides them) dropped before the step, and counted by reason."""
    for reason, t0, t1, blocked in node.fault_state.drops:  # (a frame two faults hit: the first's)
        usec, slot = node.held_frames()
        if len(usec):
            node.drop_held_frames(blocked[slot] & (usec >= t0) & (usec < t1), reason)


def apply_schedule(node: "Node") -> None:
    """The scheduled parameters due by this step, set before it; each an event in ``node.applied``."""
    from vehicle import params

    while node.schedule and node.schedule[0][0] <= node.k:
        _, name, value = node.schedule.pop(0)
        why = params.apply(node, name, value)
        node.applied.append(
            {
                "event": "param_set" if why is None else "param_refused",
                "vehicle": node.vid,
                "k": node.k,
                "t": node.t,
                "name": name,
                "value": value,
                "by": "schedule",
                **({"why": why} if why else {}),
            }
        )


def link_inject(node: "Node", kind: str, k0: int, pairs, loss: float = 1.0, extra_delay_ms: float = 0.0) -> None:
    """A link fault begun live for frames sent from step k0 on (the orchestrator picks one k0 for the whole
    swarm, ahead of every vehicle), on the directed pairs (src, dst) it names: the link model's faults
    (any link but the ideal fast path) or the fast path's held-frame drops (blackout, partition, one_way)."""
    from link.model import LinkFault

    h = node.cfg.h_s
    node.fault_state.live_links.append(
        LinkFault(
            kind, (k0 - 0.5) * h, FOREVER * h, frozenset(map(tuple, pairs)), loss=loss, extra_delay_ms=extra_delay_ms
        )
    )
    _rebuild_links(node)


def link_clear(node: "Node", kind: str, k1: int) -> list[tuple[float, float]]:
    """End the live link faults of ``kind`` still on at step k1 (frames sent from then on are spared);
    returns their windows (s) as they now are."""
    import dataclasses

    h, out, ended = node.cfg.h_s, [], []
    for f in node.fault_state.live_links:
        if f.kind == kind and f.t1_s >= FOREVER * h:
            f = dataclasses.replace(f, t1_s=max((k1 - 0.5) * h, f.t0_s + h))
            ended.append((f.t0_s, f.t1_s))
        out.append(f)
    node.fault_state.live_links = out
    _rebuild_links(node)
    return ended


def _rebuild_links(node: "Node") -> None:
    from link.model import DROP_FAULTS

    fs = node.fault_state
    if fs.base_drops is None:
        fs.base_drops = list(fs.drops)
    if node.ideal:
        ids = node.ids.tolist()
        fs.drops = fs.base_drops + [
            (f.kind, f.t0_s * 1e6, f.t1_s * 1e6, np.array([(s, node.vid) in f.pairs for s in ids]))
            for f in fs.live_links
            if f.kind in DROP_FAULTS
        ]
    else:
        node.set_link(node.cfg.link, tuple(fs.live_links))


def on_control(node: "Node", msg: dict) -> list[dict]:
    """A fault begun or ended live, as the orchestrator's control message says (swarm_emu.up.control
    checked it), if it names this vehicle; LIVE_LEAD_STEPS steps from now (a link fault: from the step
    the orchestrator chose for the whole swarm).  Returns the events to record."""
    if node.vid not in (msg.get("vehicles") or ()):
        return []
    kind, value = msg.get("fault"), msg.get("value")
    if kind == "link":
        return _on_link_control(node, msg)
    if kind not in LIVE:
        return []
    base = {"vehicle": node.vid, "k": node.k, "t": node.t, "by": "inject", "request": msg.get("id")}
    if msg.get("op") == "inject":
        k0 = inject(node, kind, tuple(value) if isinstance(value, list) else value)
        return [{"event": "fault_injected", **base, "fault": kind, "value": value, "at_k": k0}]
    if msg.get("op") == "clear":
        return [
            {"event": "fault_cleared", **base, "fault": kind, "value": v, "k0": k0, "k1": k1}
            for k0, k1, _, v in clear(node, kind)
        ]
    return []


def _on_link_control(node: "Node", msg: dict) -> list[dict]:
    try:
        kind = str(msg["type"])
        if msg.get("op") == "inject":
            k0 = int(msg["k0"])
            link_inject(
                node,
                kind,
                k0,
                [(int(a), int(b)) for a, b in msg["pairs"]],
                float(msg.get("loss", 1.0)),
                float(msg.get("extra_delay_ms", 0.0)),
            )
            return [
                {
                    "event": "link_fault_injected",
                    "vehicle": node.vid,
                    "k": node.k,
                    "fault": kind,
                    "at_k": k0,
                    "late": node.k >= k0,
                    "request": msg.get("id"),
                }
            ]
        if msg.get("op") == "clear":
            k1 = int(msg["k1"])
            ended = link_clear(node, kind, k1)
            return [
                {
                    "event": "link_fault_cleared",
                    "vehicle": node.vid,
                    "k": node.k,
                    "fault": kind,
                    "k1": k1,
                    "late": node.k >= k1,
                    "ended": len(ended),
                    "request": msg.get("id"),
                }
            ]
    except (KeyError, TypeError, ValueError):
        pass  # (the orchestrator checked it; a malformed one is not ours to act on)
    return []

"""How a run of `up` keeps time, as the orchestrator sees it: the clock decided once, its two strategies
behind one interface (the vehicle's side is ``vehicle.clock``).

    LockstepRun   the clock message is a step budget (``until``): the swarm is held at a process fault's
                  step until every live vehicle is there, acts, then goes on; no step for
                  LOCKSTEP_STALL_S is a stall; nothing is late, so no deadline is missed
    RealtimeRun   the clock message is a wall-clock origin (``start_wall``, each host's offset across
                  hosts): a fault acts at its step's wall-clock time; the run is over REALTIME_OVERRUN_S
                  after its end, done or not; a late step is a deadline miss

``RUN_CLOCKS[sc.clock]`` is the strategy; nothing else in up/ asks which clock a run has.
"""

from __future__ import annotations

import time
from typing import Any, Callable

from vehicle.clock import Clock

__all__ = [
    "RunClock",
    "LockstepRun",
    "RealtimeRun",
    "RUN_CLOCKS",
    "START_DELAY_S",
    "LOCKSTEP_STALL_S",
    "REALTIME_OVERRUN_S",
]

START_DELAY_S = 0.5  # real time: the swarm's origin this long after the start message (every vehicle hears it)
LOCKSTEP_STALL_S = 30.0  # lockstep: no step by any vehicle for this long is a stall
REALTIME_OVERRUN_S = 10.0  # real time: the run is over this long after its end, done or not


class RunClock:
    """What differs between the clocks for the orchestrator, its tools and its hosts."""

    clock: Clock
    misses_count = False  # whether a late step is a deadline miss (summary.json deadline_miss_rate)
    live_link_faults = False  # whether a link fault may be begun live (`swarm-emu inject partition ...`)
    radio_off = False  # whether a vehicle may be silenced live (MAVLINK_SIGNAL OFF, `inject radio_off`)
    why_not_live = ""  # what to do instead, when these are refused
    wall_factor = 1.0  # a run's wall time over its scenario time, at most (a host's deadline)
    # a pinned vehicle's Zenoh runtime on one thread (up.placement.zenoh_runtime_env): under either clock
    one_thread_zenoh = True
    # the embedded router's on one thread, its tx on another (up.placement.ROUTER_ZENOH); not in real time,
    # where a router on one thread forwarding for forty vehicles stalled whole runs
    one_thread_router = False
    # a vehicle's threads under SCHED_BATCH (up.placement.batch_scheduling): throughput, not wake-up latency
    batch_scheduled = False

    def start(self, sc: Any, roster: list[int], faults: Any, offsets_s: Callable[[], Any] | None) -> dict[str, Any]:
        """The clock message that starts the swarm (``offsets_s``: across hosts, each host's clock offset)."""
        raise NotImplementedError

    def raise_priority(self, faults: Any) -> bool:
        """Whether the orchestrator's own priority is raised for the run (to act on time)."""
        return False

    def ended(
        self, now: float, last_progress: float, t_start: float, sc: Any, k_min: int
    ) -> tuple[str, dict[str, Any], str | None] | None:
        """(event, its fields, a line to print or None) if the run must stop now for want of progress,
        else None (``t_start``: when supervision began; ``k_min``: the slowest live vehicle's step)."""
        raise NotImplementedError

    def nap_s(self, nap: float, faults: Any, clock: dict[str, Any]) -> float:
        """How long the supervisor may sleep now (``nap``: its status period)."""
        return nap

    def due(
        self, sc: Any, faults: Any, clock: dict[str, Any], min_k: Callable[[list[int]], int], live: list[int]
    ) -> tuple[list[Any], float | None] | None:
        """The process fault actions due now and the wall-clock origin their stated times count from
        (None: stated by step); None if none is due."""
        raise NotImplementedError

    def join(self, clock: dict[str, Any]) -> dict[str, Any]:
        """What a new process of a vehicle is told of the clock, to join a running swarm."""
        raise NotImplementedError

    def after_faults(
        self, sc: Any, faults: Any, clock: dict[str, Any], roster: list[int], wait_ready: Callable[[], None]
    ) -> dict[str, Any]:
        """The clock message once due actions are done (``wait_ready``: until new processes are ready)."""
        raise NotImplementedError


class LockstepRun(RunClock):
    clock = Clock.LOCKSTEP
    why_not_live = (
        "in lockstep the vehicles run ahead of any step the orchestrator could name: schedule it in "
        "the scenario's faults"
    )
    wall_factor = 50.0
    one_thread_router = True  # (15.5x real time on Zenoh's threads, 17x on one: see up.placement)
    batch_scheduled = True  # (over Zenoh ~9% off the whole command, paired: see up.placement)

    def start(self, sc: Any, roster: list[int], faults: Any, offsets_s: Callable[[], Any] | None) -> dict[str, Any]:
        until = sc.steps
        if faults.due_any:  # held at the first process fault's step (due_any: there is a next)
            until = min(sc.steps, faults.next_k() or 0)
        return {"until": until, "roster": roster}

    def ended(
        self, now: float, last_progress: float, t_start: float, sc: Any, k_min: int
    ) -> tuple[str, dict[str, Any], str | None] | None:
        if now - last_progress > LOCKSTEP_STALL_S:
            return (
                "stalled",
                {"k": k_min, "waited_s": now - last_progress},
                f"lockstep stalled at step {k_min} for {LOCKSTEP_STALL_S:g} s: stopping",
            )
        return None

    def due(
        self, sc: Any, faults: Any, clock: dict[str, Any], min_k: Callable[[list[int]], int], live: list[int]
    ) -> tuple[list[Any], float | None] | None:
        hold = clock["until"]
        if faults.next_k() != hold or (live and min_k(live) < hold):
            return None  # (every live vehicle is held at the budget first)
        return faults.due(hold), None

    def join(self, clock: dict[str, Any]) -> dict[str, Any]:
        return {"k": clock["until"]}

    def after_faults(
        self, sc: Any, faults: Any, clock: dict[str, Any], roster: list[int], wait_ready: Callable[[], None]
    ) -> dict[str, Any]:
        wait_ready()  # every new process ready before the swarm goes on with it
        nxt = faults.next_k()
        return {"until": sc.steps if nxt is None else min(sc.steps, nxt), "roster": roster}


class RealtimeRun(RunClock):
    clock = Clock.REALTIME
    misses_count = True
    live_link_faults = True
    radio_off = True

    def start(self, sc: Any, roster: list[int], faults: Any, offsets_s: Callable[[], Any] | None) -> dict[str, Any]:
        offsets = offsets_s() if offsets_s is not None else None  # (first: it may wait for the hosts' answers)
        msg: dict[str, Any] = {"start_wall": time.time() + START_DELAY_S, "roster": roster}
        if offsets is not None:  # each host's vehicles start from the origin in their own clock
            msg["offsets_s"] = offsets
        return msg

    def raise_priority(self, faults: Any) -> bool:
        return bool(faults.due_any)

    def ended(
        self, now: float, last_progress: float, t_start: float, sc: Any, k_min: int
    ) -> tuple[str, dict[str, Any], str | None] | None:
        if now > t_start + START_DELAY_S + sc.duration_s + REALTIME_OVERRUN_S:
            return "overran", {"k": k_min}, None
        return None

    def nap_s(self, nap: float, faults: Any, clock: dict[str, Any]) -> float:
        if faults is not None and faults.due_any:  # (awake for the next action)
            return min(nap, max(0.0, faults.next_wall(clock["start_wall"]) - time.time()))
        return nap

    def due(
        self, sc: Any, faults: Any, clock: dict[str, Any], min_k: Callable[[list[int]], int], live: list[int]
    ) -> tuple[list[Any], float | None] | None:
        start = clock["start_wall"]
        due = faults.due(int((time.time() - start) / sc.h_s))
        return (due, start) if due else None

    def join(self, clock: dict[str, Any]) -> dict[str, Any]:
        return {"start_wall": clock["start_wall"]}

    def after_faults(
        self, sc: Any, faults: Any, clock: dict[str, Any], roster: list[int], wait_ready: Callable[[], None]
    ) -> dict[str, Any]:
        return dict(clock, roster=roster)


RUN_CLOCKS: dict[Clock, RunClock] = {Clock.LOCKSTEP: LockstepRun(), Clock.REALTIME: RealtimeRun()}

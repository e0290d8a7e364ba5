"""How time advances for a vehicle: the clock, decided once, and its two strategies behind one interface.

    Clock.LOCKSTEP   the orchestrator's start message gives a step budget (``until``); a step waits
                     until every roster member's frame of that step is in, then steps.  Deterministic:
                     what a step uses does not depend on timing.
    Clock.REALTIME   the start message gives a common wall-clock origin; step k is released at the
                     absolute time origin + k h (monotonic clock, no drift).  A step not finished by
                     the next release is a deadline miss.

``VehicleLoop`` takes a Clock and asks ``STRATEGIES[clock]`` for everything that differs: how frames
reach it (``one_queue``), when the run has started (``started``), how it waits (``wait``), the steps
themselves (``run``), whether state ages are wall-clock (``wall_ages``), the tlog's time
(``tlog_time``) and what it does when done (``finish``): the ``Strategy`` protocol.  Nothing else in
the loop asks which clock it is.

The seam is narrow both ways: a strategy sees the loop only as a ``StepHost``, the parts of a step
and the few values a clock decides on, and mypy holds the strategies to it.
"""

from __future__ import annotations

import enum
import math
import os
from typing import TYPE_CHECKING, Any, Callable, Protocol, cast

if TYPE_CHECKING:  # (annotations only: the loop drives its strategy and the strategy drives the loop's parts)
    from vehicle.loopstats import LoopStats
    from vehicle.node import Node

__all__ = [
    "Clock",
    "Lockstep",
    "Realtime",
    "STRATEGIES",
    "LOCKSTEP_TLOG_EPOCH_UNIX_S",
    "StepHost",
    "Strategy",
    "release_phase_s",
    "PHASE_SPREAD",
]

FIRST_WAIT_S = 0.05  # how long a real-time wait blocks at most: the stop flag is looked at that often
# real time: a process that did not run at all for this long (stopped: SIGSTOP, a freeze fault) does not
# replay the steps it slept through: it resumes at the current step, from the state it had (its dynamics
# were stopped with it); a late step of a running process is never this late between two looks at the clock
STALL_SKIP_S = 0.5
# tlogs of lockstep runs are stamped on the scenario clock from this epoch (2026-01-01T00:00:00Z), so a
# replay in MAVProxy or MAVExplorer runs at scenario speed; real-time runs' tlogs are on the wall clock
LOCKSTEP_TLOG_EPOCH_UNIX_S = 1_767_225_600


class Clock(enum.StrEnum):
    """How time advances in `up` (``sim`` has no clock: it is its own lockstep)."""

    REALTIME = "realtime"  # absolute deadlines on the monotonic clock
    LOCKSTEP = "lockstep"  # the orchestrator ticks; every vehicle steps once a tick; deterministic


class StepHost(Protocol):
    """What a clock strategy may use of the loop it drives (``vehicle.loop.VehicleLoop``): the node and
    its counters, what the orchestrator's clock message said, the time sources, and the parts of a step.
    Everything else of the loop (its transport, keys, recorder, ground station, signer) is out of reach."""

    node: "Node"
    stats: "LoopStats"
    stop: bool  # a stop was asked for (the clock's stop message, or a signal)
    until: int  # lockstep: the steps the orchestrator allows
    roster: list[int]  # the vehicles in the run now
    start_wall: float | None  # real time: wall-clock time of sim t = 0 (this host's clock)
    join: dict | None  # a new process of a killed vehicle: its life and where it joins
    member: Any  # a real vehicle this process stands in for (swarm_emu.up.member), or None
    early_publish: bool  # a state may go out before its sample time
    resend_s: float  # lockstep: how often an unanswered frame is sent again
    phase_spread: float  # real time: fraction of a period the swarm's releases are spread over
    mono: Callable[[], float]
    wall: Callable[[], float]
    sleep: Callable[[float], None]

    def rank(self) -> tuple[int, int]: ...
    def poll_sorted(self, need: int = 0) -> bool: ...
    def poll_frames(self) -> None: ...
    def next_message(self) -> None: ...
    def drain(self, timeout: float | None = None) -> bool: ...
    def publish(self, frame: bytes) -> None: ...
    def beat(self) -> None: ...
    def record(self) -> None: ...
    def maybe_status(self) -> None: ...
    def status(self, state: str, final: bool = False) -> dict: ...
    def flush(self) -> None: ...
    def spread_books(self, origin: float, rank: int, n: int) -> None: ...
    def event(self, event: dict) -> None: ...


class Strategy(Protocol):
    """What the loop asks of its clock's strategy."""

    wall_ages: bool  # the ages of the states used are wall-clock (else sim time)
    one_queue: bool  # every key of the run in one polled subscription (else frames polled, the rest queued)

    def tlog_time(self) -> float: ...
    def started(self) -> bool: ...
    def wait(self, timeout: float, block: bool = True) -> None: ...
    def run(self) -> None: ...
    def finish(self) -> None: ...


# fraction of a period over which a real-time swarm's releases are spread, by rank (the loop's
# ``phase_spread``).  Ranks alternate between the CPUs (swarm_emu.up.placement.plan): forty vehicles in a
# quarter of a 20 ms period, as before, were 0.25 ms apart on each CPU at ~0.5 ms of CPU a step, and the
# last of each CPU stepped ~5 ms late every period, a lateness in every state's age; over the whole
# period they are 1 ms apart.  Measured at 40 x 50 Hz, 15 s runs, whole against a quarter, paired
# (2026-12-22, 2 cores; docs/performance.md).  Over UDP, ideal link: misses 0.00% in 4 of 4 against
# 0.00-1.74%, state-age p99 19.8-20.4 ms against 25.7-77.2; lossy (20 ms + N(0, 2 ms), 5%): misses median
# 0.47% against 0.64%, age p99 59.9 ms against 67.1.  Over Zenoh, in a loaded hour (the router and the
# vehicles at 89-95% of the cores): misses lower in each of 6 pairs (ideal 5.8-10.3% against 10.9-19.3,
# lossy 16.0-17.4 against 23.9-29.9).  (A quarter had been chosen for Zenoh in an earlier tree, where
# evenly gave 7% misses against ~1%, for the router to batch a burst's fan-out.)
PHASE_SPREAD = 1.0


def release_phase_s(spread: float, h_s: float, rank: int, n: int) -> float:
    """When in each period the vehicle of ``rank`` among ``n`` steps in real time: ranks spread evenly
    over ``spread`` of the period ``h_s``, so a swarm does not wake all at once and queue for the CPUs."""
    return spread * h_s * rank / n


class Lockstep:
    """Publish frame k, do the last step's book-keeping (records, status), wait until every roster
    member's frame k is in (in one call to the subscription, ``Polled.gather``; republishing our own
    every ``resend_s`` in case a sample was lost before the routes settled), step, repeat up to
    ``until``.  One queue for frames and clock messages alike, and the loop blocks on it (the
    orchestrator repeats the clock every second, so no wait outlasts that); no Python callback runs
    per frame."""

    wall_ages = False  # ages of the states used are in sim time
    one_queue = True  # frames and clock messages in one order: a step's budget is where it was sent

    def __init__(self, loop: StepHost):
        self.loop = loop

    def tlog_time(self) -> float:
        """The scenario clock (the current step's sample time) from LOCKSTEP_TLOG_EPOCH_UNIX_S."""
        return LOCKSTEP_TLOG_EPOCH_UNIX_S + self.loop.node.t

    def started(self) -> bool:
        return self.loop.until > 0

    def wait(self, timeout: float, block: bool = True) -> None:
        """Handle what is waiting, or wait for the next message (``block``; bounded: the clock repeats
        every second) or ``timeout`` at most (before the start, when nothing repeats yet)."""
        lp = self.loop
        if lp.poll_sorted():
            return
        if block:
            lp.next_message()
        else:
            lp.sleep(min(timeout, 0.01))

    def run(self) -> None:
        lp = self.loop
        node, stats = lp.node, lp.stats
        owed = False  # a step whose book-keeping is still to do
        while node.k < node.cfg.steps and not lp.stop:
            if node.k >= lp.until and not lp.stop:  # held at the budget (a process fault is due): say where
                if owed:
                    lp.record()
                    owed = False
                lp.flush()  # everything recorded is on disk before anything is done to the process
                lp.status("running")
            while node.k >= lp.until and not lp.stop:
                self.wait(0.2)
            if lp.stop:
                break
            frame = node.frame() if node.transmits else None
            if frame is not None:
                lp.publish(frame)
            lp.beat()
            if owed:  # the book-keeping of the last step, while the others' frames of this one come in
                lp.record()
                lp.maybe_status()
                owed = False
            t_wait = lp.mono()
            resend_at = t_wait + lp.resend_s
            # the step's frames are waited for in one call and decoded together: they trickle in one
            # or two a wake-up, and a pass through this loop each was most of a lockstep tick.  The
            # wait is bounded: the clock message, repeated every second, ends it too
            roster = lp.roster
            missing = node.expect(roster) if node.expects_from() else 0
            while missing and not lp.stop:
                lp.poll_sorted(need=missing)  # the node counts down ``missing`` as frames come in
                missing = node.missing if lp.roster is roster else node.expect(roster := lp.roster)
                if missing and frame is not None and lp.mono() >= resend_at:
                    lp.publish(frame)  # (signed again: receivers that have it refuse no replay of ours)
                    stats.resends += 1
                    resend_at = lp.mono() + lp.resend_s
            if lp.stop:
                break
            stats.stall_s = max(stats.stall_s, lp.mono() - t_wait)
            node.step()
            owed = True
        if owed:
            lp.record()

    def finish(self) -> None:
        """Nothing to wait for: no one's deadline depends on when this vehicle closes."""


class Realtime:
    """At the absolute release time origin + k h + phase, take what has arrived, step, publish frame
    k + 1 (the state the step computed, stamped with its sample time t_{k+1}: it goes out as soon as it
    is known, and no receiver uses it before that time comes: frames are held until their sample
    time, and a modelled delay counts from it).  So the emulator's own transport latency, up to a
    period, is not added on top of the link's.  How late each step started is its lateness.

    Frames reach the loop by polling at each release (forty vehicles at 50 Hz do not pay a thread
    hand-off per frame), over any link: a step decides what it heard sampled by its own time and takes
    what the link model delivers by then, as a lockstep step does.  The state a step uses is the same as
    if each frame were delivered at its modelled arrival (the law reads states only at steps); the
    delivery error is then when the step took a frame in minus its modelled arrival, under a period."""

    wall_ages = True  # ages of the states used are wall-clock: sim-time age plus how late the step ran
    one_queue = False  # frames polled at each release; clock and control messages queued as they come

    def __init__(self, loop: StepHost):
        self.loop = loop
        self.origin: float | None = None  # monotonic time of sim t = 0

    def tlog_time(self) -> float:
        return self.loop.wall()

    def started(self) -> bool:
        return self.loop.start_wall is not None

    def wait(self, timeout: float, block: bool = True) -> None:
        self.loop.drain(timeout=timeout)

    def run(self) -> None:
        lp = self.loop
        node = lp.node
        h = node.cfg.h_s
        # one origin for the whole run: absolute deadlines, no drift; each vehicle releases at its own
        # phase in the period (by rank) so a swarm does not wake all at once and queue for the CPUs
        origin = self.origin = lp.mono() + (cast(float, lp.start_wall) - lp.wall())  # (set: it has started)
        rank, n = lp.rank()
        phase_s = release_phase_s(lp.phase_spread, h, rank, n)
        node.phase_us = int(round(phase_s * 1e6))  # states are stamped with when they are computed
        lp.spread_books(origin, rank, n)
        mono, stats, early, member = lp.mono, lp.stats, lp.early_publish, lp.member
        if lp.join is not None:  # a new process of the vehicle: from the step whose release is next
            node.k = max(node.k, math.ceil((mono() - origin - phase_s) / h))
        last_look = mono()
        # per step, as little Python as it takes: each wake-up finds the caches cold, and at forty
        # vehicles on two cores every microsecond of it is paid forty times
        while node.k < node.cfg.steps and not lp.stop:
            deadline = origin + node.k * h + phase_s
            while True:
                now = mono()
                if now - last_look > STALL_SKIP_S:  # the process was stopped: on from the current step
                    k_now = min(node.cfg.steps, math.ceil((now - origin - phase_s) / h))
                    if k_now > node.k:
                        lp.event(
                            {
                                "event": "resumed",
                                "vehicle": node.vid,
                                "k_from": node.k,
                                "k": k_now,
                                "stopped_s": now - last_look,
                            }
                        )
                        stats.skipped += k_now - node.k
                        node.k = k_now
                        deadline = origin + node.k * h + phase_s
                last_look = now
                node.wall_us = int((now - origin) * 1e6)
                remaining = deadline - now
                if remaining <= 0 or lp.stop:
                    break
                lp.drain(timeout=min(remaining, FIRST_WAIT_S))
            if lp.stop or node.k >= node.cfg.steps:
                break
            late = mono() - deadline
            stats.lateness_s.add(late)
            if member is not None:  # a real vehicle's stand-in: its state now (swarm_emu.up.member)
                member.sync(node, forward=False)
            if late > stats.worst_lateness_s:
                stats.worst_lateness_s, stats.worst_k = late, node.k
            # the initial state; every later one goes out when computed, or (frames that leave for a tool
            # swarm-emu does not own: ``early_publish`` off) at its own release, never before its sample time
            if (node.k == 0 or not early) and node.transmits and (member is None or not member.silent):
                lp.publish(node.frame())
            lp.beat()
            node.wall_us = int((mono() - origin) * 1e6)
            lp.drain()
            lp.poll_frames()
            now_us = (mono() - origin) * 1e6
            node.step(lag_s=(now_us - node.usec()) * 1e-6)  # wall-clock age of a state = its age + this lag
            if member is not None:  # (the law's next state thrown away: the real vehicle's sent instead)
                member.sync(node)
            if early and node.transmits and node.k < node.cfg.steps and (member is None or not member.silent):
                lp.publish(node.frame())  # (a silent real vehicle's state is not made, so not counted as sent)
            lp.record()
            if len(node.just_delivered):
                stats.delivery_err_s.extend_lags(now_us, node.just_delivered)
            if mono() > deadline + h:
                stats.misses += 1
            lp.maybe_status()

    def finish(self) -> None:
        """Wait (taking in what comes) until every vehicle's last step is past its deadline, then yield
        the CPU: forty vehicles writing their files and closing their sessions at once made the last
        steps of the others 50-380 ms late."""
        lp = self.loop
        if self.origin is not None and not lp.stop:
            end = self.origin + (lp.node.cfg.steps + 1) * lp.node.cfg.h_s
            while not lp.stop and (remaining := end - lp.mono()) > 0:
                lp.drain(timeout=min(remaining, FIRST_WAIT_S))
                lp.poll_frames()
        try:
            os.nice(10)
        except OSError:
            pass


STRATEGIES: dict[Clock, Callable[[StepHost], Strategy]] = {Clock.LOCKSTEP: Lockstep, Clock.REALTIME: Realtime}

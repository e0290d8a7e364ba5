"""CPU placement of a swarm: every vehicle process pinned to one CPU, the embedded router to its own.

A vehicle wakes several times a period, for a few tens of microseconds each time.  Left to the
scheduler, forty of them and a router migrate between the CPUs at nearly every wake-up and find
their caches cold; pinned, a vehicle's Python thread and its Zenoh threads share one CPU and its
cache.  Measured on the 2-core machine this project targets (``bench up``):

    seven.yaml in lockstep            14x real time unpinned, 22.5-24.5x pinned
    40 vehicles at 50 Hz, real time   0.26-0.71% deadline misses unpinned, 0.00% pinned

The plan: the router on the first allowed CPU, the vehicles round-robin from the next one, so on
two CPUs the router shares its CPU with one vehicle fewer than the other CPU has.  ``--no-pin``
leaves placement to the scheduler (a machine shared with other work may prefer that).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

__all__ = [
    "Placement",
    "plan",
    "pin",
    "PinnedSelf",
    "zenoh_runtime_env",
    "batch_scheduling",
    "ONE_THREAD_ZENOH",
    "ROUTER_ZENOH",
]

# Zenoh's runtime (its rx, tx, accept and timer tasks) on one thread.  A process pinned to one CPU gains
# nothing from Zenoh's six threads, and each hand-off between them is one more wake-up.  Measured with
# seven.yaml in lockstep: 15.5x real time with Zenoh's default threads, 17x with vehicles and router on
# one each.  A vehicle's, under either clock: at 40 x 50 Hz in real time over Zenoh (2026-12-25, 3 pairs
# run in turn) 0.22-0.30% misses against 2.72-9.56% on Zenoh's threads, and 2.94-4.76% against
# 6.16-13.42% with a lossy link.  The router's in lockstep only (runclock's ``one_thread_router``): in
# real time, a router forwarding for forty vehicles on one thread, under congestion control BLOCK,
# stalled whole runs for 100 ms and more.
ONE_THREAD_ZENOH = (
    "(app: (worker_threads: 1), rx: (handover: app), tx: (handover: app), acc: (handover: app), net: (handover: app))"
)
# The embedded router's: the same, but its tx on a thread of its own.  A router routes on its rx task:
# a BLOCK message for a link whose queue is full waits there for the link's tx task to drain it, and on
# one thread that task cannot run until the wait gives up (wait_before_close, 5 s: then the session is
# closed).  At a 40-vehicle lockstep run's end, the vehicles' final statuses (O(N) bytes each, to every
# vehicle over Zenoh) filled a queue now and then: 1 run in 5-8 stalled 5 s with idle CPUs, 0 in 10
# with tx on its own thread (2026-12-21), and seven.yaml's lockstep command is as fast (A/B 0.99).
ROUTER_ZENOH = (
    "(app: (worker_threads: 1), rx: (handover: app), tx: (worker_threads: 1), acc: (handover: app),"
    " net: (handover: app))"
)


@dataclass(frozen=True)
class Placement:
    """Where a swarm runs: the embedded router's CPU and each vehicle's."""

    router_cpu: int | None  # None: no embedded router to place
    vehicle_cpus: dict[int, int]  # vehicle id -> CPU


def allowed_cpus() -> list[int]:
    return sorted(os.sched_getaffinity(0))


def plan(ids: list[int], *, embedded_router: bool, cpus: list[int] | None = None) -> Placement | None:
    """Where each process goes; None when there is nothing to choose (a single CPU)."""
    cpus = allowed_cpus() if cpus is None else sorted(cpus)
    if len(cpus) < 2:
        return None
    first = 1 if embedded_router else 0
    return Placement(
        cpus[0] if embedded_router else None, {vid: cpus[(first + i) % len(cpus)] for i, vid in enumerate(ids)}
    )


def pin(pid: int, cpu: int) -> bool:
    """Pin a process (its thread ``pid``, and the threads it starts from then on) to ``cpu``; False if
    that is not possible (the process is gone, or the CPU is not ours)."""
    try:
        os.sched_setaffinity(pid, {cpu})
        return True
    except OSError:
        return False


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


class PinnedSelf:
    """Pin every thread of this process to one CPU for a while (the embedded router's threads are
    this process's), and give them all back the CPUs they had on leaving."""

    def __init__(self, cpu: int | None):
        self.cpu = cpu
        self.before: set[int] = os.sched_getaffinity(0)  # the CPUs this process had (to give others)

    def __enter__(self) -> "PinnedSelf":
        self.again()
        return self

    def again(self) -> None:
        """Pin threads started since (a router's runtime starts its threads when it opens)."""
        if self.cpu is not None:
            for tid in _threads():
                pin(tid, self.cpu)

    def __exit__(self, *exc) -> None:
        if self.cpu is not None:
            for tid in _threads():
                try:
                    os.sched_setaffinity(tid, self.before)
                except OSError:
                    pass


def batch_scheduling() -> bool:
    """This thread, and every thread it starts after (Zenoh's), under SCHED_BATCH: a thread that is woken
    does not preempt the one running on its CPU; False where the policy is not to be had.

    For lockstep, where a run's speed is its throughput.  A pinned vehicle's Zenoh thread queues a frame
    and wakes the vehicle's Python thread on the same CPU, which took the CPU at once, took that one
    frame and slept again, a step's six frames six times over; batch, the Zenoh thread reads on and the
    Python thread takes them together.  Measured, seven.yaml in lockstep over Zenoh, the whole command
    (``farm-bench -n 9``, paired, 2 cores): A/B 0.91 wall in a quiet hour (2.60 s against 2.89 s), 0.92
    [0.71-0.98] in a noisy one, CPU 0.90; over UDP, where the frames come from other processes, no
    change (1.06 [0.88-1.25])."""
    try:
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    except (AttributeError, OSError):  # (not Linux)
        return False
    return True


def zenoh_runtime_env(one_thread: bool, pinned: bool, router: bool = False) -> dict[str, str]:
    """The environment that gives a process's Zenoh runtime one thread, where that is the better choice
    (pinned, under a clock that wants it: runclock's ``one_thread_zenoh`` for a vehicle,
    ``one_thread_router`` for the router) and the user has not configured ZENOH_RUNTIME; else nothing.
    ``router``: the embedded router's process, whose tx has a thread of its own (ROUTER_ZENOH).  Zenoh
    reads it when the first session of a process opens."""
    if not one_thread or not pinned or "ZENOH_RUNTIME" in os.environ:
        return {}
    return {"ZENOH_RUNTIME": ROUTER_ZENOH if router else ONE_THREAD_ZENOH}


class Environ:
    """Set environment variables for a while (e.g. around the first Zenoh session of this process)."""

    def __init__(self, values: dict[str, str]):
        self.values = values
        self._before: dict[str, str | None] = {}

    def __enter__(self) -> "Environ":
        for k, v in self.values.items():
            self._before[k] = os.environ.get(k)
            os.environ[k] = v
        return self

    def __exit__(self, *exc) -> None:
        for k, v in self._before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v

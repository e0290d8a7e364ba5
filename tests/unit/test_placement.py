"""CPU placement: who goes where, and the orchestrator's own threads given back their CPUs."""

import os
import threading

import pytest

from swarm_emu.up.placement import PinnedSelf, pin, plan


def test_two_cpus_router_first_then_vehicles_round_robin_from_the_other():
    p = plan(list(range(1, 8)), embedded_router=True, cpus=[0, 1])
    assert p.router_cpu == 0
    assert p.vehicle_cpus == {1: 1, 2: 0, 3: 1, 4: 0, 5: 1, 6: 0, 7: 1}  # the router's CPU has one vehicle fewer


def test_more_cpus_than_processes_gives_each_its_own():
    p = plan([1, 2, 3], embedded_router=True, cpus=[4, 5, 6, 7])
    assert p.router_cpu == 4 and p.vehicle_cpus == {1: 5, 2: 6, 3: 7}


def test_an_external_router_leaves_every_cpu_to_the_vehicles():
    p = plan([1, 2, 3], embedded_router=False, cpus=[2, 3])
    assert p.router_cpu is None and p.vehicle_cpus == {1: 2, 2: 3, 3: 2}


def test_a_single_cpu_has_nothing_to_place():
    assert plan([1, 2], embedded_router=True, cpus=[0]) is None


def test_pin_of_a_process_that_is_gone_says_so():
    assert pin(2**22 + 12345, 0) is False


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_pinned_self_pins_every_thread_and_gives_the_cpus_back():
    before = os.sched_getaffinity(0)
    cpu = min(before)
    go, done = threading.Event(), threading.Event()
    seen = {}

    def worker():
        go.wait()
        seen["in"] = os.sched_getaffinity(0)
        done.wait()
        seen["after"] = os.sched_getaffinity(0)

    t = threading.Thread(target=worker)
    t.start()  # started before: pinned from outside, like a router's runtime threads
    with PinnedSelf(cpu):
        assert os.sched_getaffinity(0) == {cpu}
        go.set()
        while "in" not in seen:
            pass
    done.set()
    t.join()
    assert seen["in"] == {cpu}
    assert seen["after"] == before and os.sched_getaffinity(0) == before


def test_zenoh_runs_on_one_thread_only_pinned_the_router_in_lockstep_never_over_the_users_choice(monkeypatch):
    from swarm_emu.up.placement import ONE_THREAD_ZENOH, ROUTER_ZENOH, Environ, zenoh_runtime_env

    monkeypatch.delenv("ZENOH_RUNTIME", raising=False)
    from swarm_emu.up.runclock import RUN_CLOCKS
    from vehicle.clock import Clock

    lockstep, realtime = (RUN_CLOCKS[c].one_thread_router for c in (Clock.LOCKSTEP, Clock.REALTIME))
    for c in (Clock.LOCKSTEP, Clock.REALTIME):  # a vehicle's, under either clock
        assert zenoh_runtime_env(RUN_CLOCKS[c].one_thread_zenoh, pinned=True) == {"ZENOH_RUNTIME": ONE_THREAD_ZENOH}
    assert zenoh_runtime_env(lockstep, pinned=True) == {"ZENOH_RUNTIME": ONE_THREAD_ZENOH}
    assert zenoh_runtime_env(realtime, pinned=True) == {}
    assert zenoh_runtime_env(lockstep, pinned=False) == {}
    # the embedded router's tx on a thread of its own: a BLOCK push to a full queue waits for it to drain
    assert zenoh_runtime_env(lockstep, pinned=True, router=True) == {"ZENOH_RUNTIME": ROUTER_ZENOH}
    assert "tx: (worker_threads: 1)" in ROUTER_ZENOH and "tx: (handover: app)" in ONE_THREAD_ZENOH
    assert zenoh_runtime_env(realtime, pinned=True, router=True) == {}
    with Environ({"ZENOH_RUNTIME": "(app: (worker_threads: 2))"}):
        assert os.environ["ZENOH_RUNTIME"] == "(app: (worker_threads: 2))"
        assert zenoh_runtime_env(lockstep, pinned=True) == {}  # the user's setting stands
    assert "ZENOH_RUNTIME" not in os.environ  # given back as it was


def test_peak_rss_is_this_processes_own_and_follows_what_it_touches():
    import numpy as np

    from swarm_emu.up.procinfo import peak_rss_mb

    before = peak_rss_mb()
    block = np.ones(64 * 1024 * 1024 // 8)  # 64 MB, every page written
    assert peak_rss_mb() >= before + 60 or before > 60 + 64  # (already that high from earlier tests)
    del block


def test_forty_vehicles_releases_on_each_cpu_stand_a_millisecond_apart():
    """The releases sharing a CPU are a millisecond apart at 40 x 50 Hz, more than a step's CPU (~0.5 ms), so
    none queues behind another (vehicle.clock.PHASE_SPREAD: a quarter period put them 0.25 ms apart)."""
    from vehicle.clock import PHASE_SPREAD, release_phase_s

    ids, h_s = list(range(1, 41)), 0.02
    p = plan(ids, embedded_router=True, cpus=[0, 1])
    at = {v: release_phase_s(PHASE_SPREAD, h_s, rank, len(ids)) for rank, v in enumerate(sorted(ids))}
    for cpu in (0, 1):
        times = sorted(at[v] for v in ids if p.vehicle_cpus[v] == cpu)
        gaps = [b - a for a, b in zip(times, times[1:])]
        assert min(gaps) >= 0.001 - 1e-12 and max(times) < h_s  # (and the next period's first after the last)

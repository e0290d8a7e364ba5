"""The orchestrator's clock strategies (swarm_emu.up.runclock): the start message, when a run is stalled or
overrun, when process faults are due, what a new process is told, and what each clock allows live."""

from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from swarm_emu.up.runclock import (
    LOCKSTEP_STALL_S,
    REALTIME_OVERRUN_S,
    RUN_CLOCKS,
    START_DELAY_S,
    LockstepRun,
    RealtimeRun,
)
from vehicle.clock import Clock

SC = SimpleNamespace(steps=1500, h_s=0.02, duration_s=30.0)


class Faults:
    """A scenario's process faults as the strategies see them: actions at steps."""

    def __init__(self, ks: list[int]):
        self.ks = sorted(ks)

    @property
    def due_any(self) -> bool:
        return bool(self.ks)

    def next_k(self):
        return self.ks[0] if self.ks else None

    def next_wall(self, start_wall: float) -> float:
        return start_wall + self.ks[0] * SC.h_s

    def due(self, k: int) -> list[int]:
        out = [x for x in self.ks if x <= k]
        self.ks = [x for x in self.ks if x > k]
        return out


def test_every_clock_has_its_strategy():
    assert set(RUN_CLOCKS) == set(Clock)
    assert all(rc.clock is c for c, rc in RUN_CLOCKS.items())


def test_lockstep_starts_with_the_whole_budget_or_held_at_the_first_fault():
    rc = LockstepRun()
    assert rc.start(SC, [1, 2], Faults([]), None) == {"until": 1500, "roster": [1, 2]}
    assert rc.start(SC, [1, 2], Faults([700, 300]), None) == {"until": 300, "roster": [1, 2]}
    assert rc.start(SC, [1], Faults([9000]), None)["until"] == 1500  # a fault past the end holds nothing
    assert not rc.raise_priority(Faults([300])) and not rc.misses_count


def test_real_time_starts_from_an_origin_after_the_hosts_offsets_are_known():
    rc = RealtimeRun()
    asked: list[float] = []

    def offsets():
        time.sleep(0.3)  # (the hosts answer slowly: the origin must still be START_DELAY_S ahead)
        asked.append(time.time())
        return {"h1": 0.01}

    msg = rc.start(SC, [1, 2], Faults([]), offsets)
    assert msg["offsets_s"] == {"h1": 0.01} and msg["roster"] == [1, 2]
    assert msg["start_wall"] >= asked[0] + START_DELAY_S - 0.01
    assert "offsets_s" not in rc.start(SC, [1], Faults([]), None)
    assert rc.raise_priority(Faults([10])) and not rc.raise_priority(Faults([]))


def test_a_lockstep_run_stalls_after_its_bound_without_progress_and_a_real_time_one_overruns():
    ls, rt = LockstepRun(), RealtimeRun()
    assert ls.ended(100.0, 100.0 - LOCKSTEP_STALL_S + 1, 0.0, SC, 42) is None
    event, fields, line = ls.ended(100.0, 100.0 - LOCKSTEP_STALL_S - 1, 0.0, SC, 42)
    assert event == "stalled" and fields["k"] == 42 and fields["waited_s"] > LOCKSTEP_STALL_S
    assert "stalled at step 42" in line
    end = START_DELAY_S + SC.duration_s + REALTIME_OVERRUN_S
    assert rt.ended(end - 0.1, 0.0, 0.0, SC, 7) is None  # (no progress does not end a real-time run)
    assert rt.ended(end + 0.1, 0.0, 0.0, SC, 7) == ("overran", {"k": 7}, None)


def test_lockstep_faults_are_due_once_every_live_vehicle_is_held_at_the_budget():
    rc = LockstepRun()
    clock = {"until": 300, "roster": [1, 2, 3]}
    steps = {1: 300, 2: 299, 3: 300}
    faults = Faults([300, 800])
    assert rc.due(SC, faults, clock, lambda live: min(steps[v] for v in live), [1, 2, 3]) is None
    steps[2] = 300
    assert rc.due(SC, faults, clock, lambda live: min(steps[v] for v in live), [1, 2, 3]) == ([300], None)
    waited: list[bool] = []
    after = rc.after_faults(SC, faults, clock, [1, 3], lambda: waited.append(True))
    assert waited == [True] and after == {"until": 800, "roster": [1, 3]}
    assert rc.join(after) == {"k": 800}


def test_real_time_faults_are_due_at_their_steps_wall_clock_time():
    rc = RealtimeRun()
    start = time.time() - 5.0  # 250 steps ago
    clock = {"start_wall": start, "roster": [1, 2]}
    faults = Faults([100, 10_000])
    due, walls = rc.due(SC, faults, clock, lambda live: 0, [1, 2])
    assert due == [100] and walls == start
    assert rc.due(SC, faults, clock, lambda live: 0, [1, 2]) is None
    assert rc.after_faults(SC, faults, clock, [2], lambda: pytest.fail("real time waits for no one")) == {
        "start_wall": start,
        "roster": [2],
    }
    assert rc.join(clock) == {"start_wall": start}
    assert 0.0 <= rc.nap_s(0.1, faults, clock) <= 0.1 and rc.nap_s(0.1, None, clock) == 0.1


def test_live_link_faults_and_radio_off_are_refused_in_lockstep_with_what_to_do_instead():
    from swarm_emu.scenario import load_scenario, with_overrides
    from swarm_emu.up import control

    path = Path(__file__).resolve().parents[2] / "scenarios" / "seven-lossy-ramp.yaml"
    sc = with_overrides(load_scenario(path), "the test", clock="lockstep")
    with pytest.raises(
        ValueError,
        match=r"a live partition needs clock: realtime \(in lockstep the vehicles run "
        r"ahead of any step the orchestrator could name",
    ):
        control._check(
            sc,
            {"op": "inject", "fault": {"type": "partition", "groups": [[1, 2], [3, 4, 5, 6, 7]]}},
            [1, 2, 3, 4, 5, 6, 7],
            None,
        )
    with pytest.raises(ValueError, match="radio_off needs clock: realtime"):
        control._check(sc, {"op": "inject", "fault": {"type": "radio_off", "vehicles": [1]}}, [1, 2], None)

"""swarm_emu.up.mavlink_plan: a run with no mavlink.base_port takes a free block of ports, within what
the scenario schema allows, even when every one of the fixed blocks is held by someone else."""

from __future__ import annotations

import random

import pytest

from swarm_emu.scenario import load_scenario, with_overrides
from swarm_emu.scenario.spec import BASE_PORT_MAX
from swarm_emu.up import mavlink_plan
from tests.conftest import SCENARIOS


class _Lock:
    def close(self) -> None:
        pass


@pytest.mark.parametrize("pick", ["highest", "lowest"])
def test_a_random_block_is_one_the_schema_allows(monkeypatch, pick):
    sc = with_overrides(load_scenario(SCENARIOS / "seven.yaml"), "test", transport="mavlink")
    fixed = {mavlink_plan.AUTO_BASE_PORT + mavlink_plan.AUTO_BLOCK * k for k in range(mavlink_plan.AUTO_BLOCKS)}
    monkeypatch.setattr(mavlink_plan, "_lock", lambda host, port: None if port in fixed else _Lock())
    monkeypatch.setattr(mavlink_plan, "_in_use", lambda host, port: False)
    # every fixed block squatted, and the random pick at an end of its range (CI once drew 65353: refused)
    monkeypatch.setattr(random.Random, "randint", lambda self, a, b: b if pick == "highest" else a + 1)
    resolved, lock = mavlink_plan.resolve_ports(sc)
    base = resolved.mavlink.base_port
    assert base not in fixed and mavlink_plan.AUTO_BASE_PORT <= base <= BASE_PORT_MAX and lock is not None
    assert base + max(sc.ids) <= 65535

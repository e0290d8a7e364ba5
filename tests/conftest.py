"""Shared fixtures (paths, a scenario builder) and the two rooms of the suite, marked by folder:

    tests/unit/     pure code, the in-memory bus, in-process runs: no sockets, no child processes, no
                    wall-clock waits; ``pytest`` alone runs these (pyproject's testpaths), in under a minute
    tests/system/   real processes, real sockets, real time: marked ``system`` here, so no test can forget
                    it; ``python -m pytest tests`` (the README's command, and CI) runs both

A test under tests/unit/ marked slow or network belongs in tests/system/: collecting it is an error.
"""

from __future__ import annotations

import copy
import textwrap
from pathlib import Path

import os

import pytest
import yaml
from hypothesis import settings

# property tests: few examples in the unit loop, more where CI runs everything (CI=true), or as asked
settings.register_profile("dev", max_examples=100)
settings.register_profile("ci", max_examples=400)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "dev"))

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"

BASE = {
    "name": "t",
    "seed": 3,
    "duration_s": 2.0,
    "rate_hz": 50,
    "vehicles": {"count": 4, "initial": {"box_m": [[-5, -5, 0], [5, 5, 10]], "speed_mps": 0.5}},
    "formation": {"shape": "line", "unit_m": 5},
    "link": {"range_m": 50},
}


@pytest.fixture
def base_scenario() -> dict:
    return copy.deepcopy(BASE)


@pytest.fixture
def write_yaml(tmp_path):
    """write_yaml(data_or_text, name='s.yaml') -> Path"""

    def _write(data, name: str = "s.yaml") -> Path:
        p = tmp_path / name
        text = textwrap.dedent(data) if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False)
        p.write_text(text)
        return p

    return _write


def pytest_collection_modifyitems(config, items):
    for item in items:
        room = Path(str(item.fspath)).parent.name
        if room == "system":
            item.add_marker(pytest.mark.system)
        elif room == "unit" and {m.name for m in item.iter_markers()} & {"slow", "network"}:
            raise pytest.UsageError(f"{item.nodeid} is marked slow or network: it belongs in tests/system/")


def exit_of(folder) -> int:
    """The exit code a run's folder says the command must have had: 0 if it passed, 1 if an expectation
    failed or it did not finish, 130 if interrupted (the contract of swarm_emu/errors.py)."""
    import json

    s = json.loads((Path(folder) / "summary.json").read_text())
    if s.get("interrupted"):
        return 130
    return 0 if s["passed"] else 1

"""Shared fixtures: paths, a scenario builder, and the CLI run in-process."""

from __future__ import annotations

import copy
import textwrap
from pathlib import Path

import pytest
import yaml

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

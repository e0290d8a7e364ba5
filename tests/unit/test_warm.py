"""Every compiled kernel a vehicle calls is warmed before the vehicles start (swarm_emu.up.spawner WARMED):
into numba's on-disk cache by the orchestrator, and into memory by the fork server before it forks."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

from swarm_emu.up.spawner import WARMED

ROOT = Path(__file__).resolve().parents[2]
CACHED = re.compile(r"^@njit\(cache=True[^\n]*\)\ndef (\w+)\(", re.M)
# a module whose cached kernels are compiled into another's: linkbatch's into rxlink's (and the comms
# stack's channel warms its own, swarm_emu.stack.channel)
INLINED = {"vehicle/linkbatch.py"}


def _cached_kernels(path: Path) -> set[str]:
    return {n for n in CACHED.findall(path.read_text()) if not n.startswith("_")}


def test_every_module_of_cached_kernels_a_vehicle_may_call_is_warmed():
    mods = [p for room in ("vehicle", "link") for p in (ROOT / room).glob("*.py")]
    found = {str(p.relative_to(ROOT)) for p in mods if _cached_kernels(p)} - INLINED
    assert found == {name.replace(".", "/") + ".py" for name in WARMED}


def test_each_warmed_module_names_every_public_cached_kernel_it_defines():
    for name in WARMED:
        module = importlib.import_module(name)
        assert set(module.KERNELS) == _cached_kernels(Path(module.__file__)), name
        assert callable(module.warm_up)


def test_the_pattern_finds_kernels_where_they_are():
    assert {"decide_rx_k", "deliver_rx_k"} <= _cached_kernels(ROOT / "vehicle" / "rxlink.py")
    assert "fate_k" in _cached_kernels(ROOT / "vehicle" / "linkbatch.py")

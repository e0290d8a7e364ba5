"""Scenarios: what a run is, described once (describe first, realise second).

spec       every key declared once: type, unit, default, bounds, help, when it applies
load       YAML in (errors naming file, line, key path, value, valid, nearest), the resolved
           form out, command-line overrides, the JSON Schema
yamlsrc    strict YAML (duplicate keys and YAML 1.1 traps are errors) with the line of every key
linkspec   the link section as the link model's LinkSpec
topology   who hears whom: the range graph every reader uses
initial    initial states drawn from the seed
vehicles   a vehicle's NodeConfig from the scenario (the simulator and every process alike)
members    checks that need the whole scenario: real vehicles among the formation, placement on hosts
reference  docs/scenario-reference.md, generated from the declaration (`swarm-emu schema --markdown`)
cliargs    the arguments every command that runs a scenario takes (sim, up), and its overrides
faultspec  the faults: one tagged union, each kind's keys and expectations, what each mode can run
stackspec  link.external: a comms stack in the loop (where frames go, the truth feed)
swarmlink  mavlink.swarm_link: each vehicle's swarm link on a byte stream (serial, TCP), its endpoint
keyfile    signing keys: read (0600 only), written new
_base      what every section is made of (a frozen struct refusing unknown keys, numbers with bounds)
"""

from pathlib import Path

from swarm_emu.scenario.initial import initial_states
from swarm_emu.scenario.load import (
    json_schema,
    load_scenario,
    parse_scenario,
    scenario_to_dict,
    scenario_yaml,
    with_overrides,
)
from swarm_emu.scenario.spec import MAX_MAVLINK_VEHICLES, MAX_VEHICLES, Clock, Scenario, Transport

__all__ = [
    "shipped",
    "Scenario",
    "Clock",
    "Transport",
    "load_scenario",
    "parse_scenario",
    "scenario_to_dict",
    "scenario_yaml",
    "with_overrides",
    "json_schema",
    "initial_states",
    "MAX_VEHICLES",
    "MAX_MAVLINK_VEHICLES",
]


def shipped(name: str = "") -> Path:
    """The path of a scenario shipped with swarm-emu (``shipped("seven.yaml")``), or of their folder,
    in a source checkout and in any install."""
    from importlib.resources import files

    try:
        folder = Path(str(files("swarm_emu.shipped_scenarios")))
    except ModuleNotFoundError:  # run from a source tree that was not installed
        folder = Path(__file__).resolve().parents[2] / "scenarios"
    return folder / name if name else folder

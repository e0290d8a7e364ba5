"""docs/scenario-reference.md is what the declaration generates, and names every key a scenario may hold."""

from __future__ import annotations

from swarm_emu.scenario.load import json_schema
from swarm_emu.scenario.reference import reference_markdown
from tests.conftest import SCENARIOS

DOC = SCENARIOS.parent / "docs" / "scenario-reference.md"


def test_the_shipped_reference_is_the_generated_one():
    assert DOC.read_text(encoding="utf-8") == reference_markdown(), (
        "docs/scenario-reference.md is stale: swarm-emu schema --markdown --out docs/scenario-reference.md"
    )


def test_every_section_and_key_of_the_declaration_is_in_the_reference():
    text = reference_markdown()
    defs = json_schema()["$defs"]
    for name, d in defs.items():
        assert f"## {name}\n" in text, name
        section = text.split(f"## {name}\n", 1)[1].split("\n## ", 1)[0]
        for key in d.get("properties", {}):
            assert f"| `{key}` |" in section, (name, key)
    assert '| `range_m` | number | `".inf"` |' in text  # (a default JSON cannot hold, as YAML reads it back)


def test_markdown_of_the_campaign_schema_is_refused_not_ignored(capsys):
    from swarm_emu.cli import main

    assert main(["schema", "--campaign", "--markdown"]) == 2
    assert "--markdown is the scenario reference" in capsys.readouterr().err

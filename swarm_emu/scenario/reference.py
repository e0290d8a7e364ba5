"""The scenario reference (docs/scenario-reference.md), generated from the one declaration.

``reference_markdown()`` walks the JSON Schema that ``swarm-emu schema`` prints (itself msgspec's reading
of swarm_emu/scenario/spec.py), so the reference cannot drift from what a scenario file may hold:
``swarm-emu schema --markdown --out docs/scenario-reference.md`` writes it, and a unit test holds the
shipped file to it.
"""

from __future__ import annotations

import json
from typing import Any

__all__ = ["reference_markdown"]

_BOUNDS = (
    ("minimum", ">= {}"),
    ("exclusiveMinimum", "> {}"),
    ("maximum", "<= {}"),
    ("exclusiveMaximum", "< {}"),
    ("minLength", "at least {} characters"),
    ("maxLength", "at most {} characters"),
    ("minItems", "at least {} items"),
    ("maxItems", "at most {} items"),
    ("pattern", "matches `{}`"),
)


def _ref(node: dict[str, Any]) -> str | None:
    r = node.get("$ref")
    return r.rsplit("/", 1)[1] if isinstance(r, str) else None


def _anchor(name: str) -> str:
    return name.lower()


def _type(node: dict[str, Any]) -> str:
    ref = _ref(node)
    if ref is not None:
        return f"[{ref}](#{_anchor(ref)})"
    if "anyOf" in node:
        return " or ".join(_type(x) for x in node["anyOf"])
    if "enum" in node:
        return "one of " + ", ".join(f"`{v}`" for v in node["enum"])
    if "const" in node:
        return f"`{node['const']}`"
    t = node.get("type")
    if t == "array":
        items = node.get("items")
        if isinstance(items, dict):
            return f"list of {_type(items)}"
        if "prefixItems" in node:
            return "[" + ", ".join(_type(x) for x in node["prefixItems"]) + "]"
        return "list"
    if t == "object" and isinstance(node.get("additionalProperties"), dict):
        return f"mapping to {_type(node['additionalProperties'])}"
    return {
        "number": "number",
        "integer": "integer",
        "string": "string",
        "boolean": "true or false",
        "null": "null",
        "object": "mapping",
    }.get(str(t), str(t) if t else "any")


def _bounds(node: dict[str, Any]) -> str:
    parts = [fmt.format(node[k]) for k, fmt in _BOUNDS if k in node]
    for alt in node.get("anyOf", []):
        parts += [fmt.format(alt[k]) for k, fmt in _BOUNDS if k in alt]
    return ", ".join(parts)


def _default(node: dict[str, Any], required: bool) -> str:
    if required:
        return "(required)"
    if "default" not in node:
        return ""
    text = json.dumps(node["default"], separators=(", ", ": "))
    return f"`{text}`" if len(text) <= 40 else "(see its section)"


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _refs_in(node: Any) -> list[str]:
    out: list[str] = []
    if isinstance(node, dict):
        r = _ref(node)
        if r is not None:
            out.append(r)
        for v in node.values():
            out += _refs_in(v)
    elif isinstance(node, list):
        for v in node:
            out += _refs_in(v)
    return out


def reference_markdown() -> str:
    """docs/scenario-reference.md: every section of a scenario file, its keys, types, defaults and bounds."""
    from swarm_emu.scenario.load import json_schema

    schema = json_schema()
    defs: dict[str, dict[str, Any]] = schema["$defs"]
    order, where = ["Scenario"], {"Scenario": "(the file)"}
    i = 0
    while i < len(order):  # sections in the order a reader meets them, each with where it is first used
        name = order[i]
        for key, prop in defs[name].get("properties", {}).items():
            for r in _refs_in(prop):
                if r not in where and r in defs:
                    where[r] = f"`{key}`" if name == "Scenario" else f"{where[name]} > `{key}`"
                    order.append(r)
        i += 1
    lines = [
        "# Scenario reference",
        "",
        "Generated from the scenario's one declaration (swarm_emu/scenario/spec.py) by "
        "`swarm-emu schema --markdown`; `tests/unit/test_reference.py` holds this file to it. "
        "The narrative, with examples, is docs/scenarios.md; an editor can check files against "
        "`swarm-emu schema` (JSON Schema).",
        "",
    ]
    for name in order:
        d = defs[name]
        if d.get("enum") is not None:  # (an enum section: its values)
            lines += [f"## {name}", "", f"Used in {where[name]}: one of " + ", ".join(f"`{v}`" for v in d["enum"]), ""]
            continue
        lines += [f"## {name}", "", f"Used in {where[name]}."]
        if d.get("description"):
            lines += ["", _cell(d["description"].split("\n\n")[0])]
        props = d.get("properties", {})
        if props:
            required = set(d.get("required", []))
            lines += ["", "| key | type | default | allowed | what |", "|---|---|---|---|---|"]
            for key, prop in props.items():
                lines.append(
                    f"| `{key}` | {_cell(_type(prop))} | {_cell(_default(prop, key in required))} | "
                    f"{_cell(_bounds(prop))} | {_cell(prop.get('description', ''))} |"
                )
        lines.append("")
    return "\n".join(lines)

"""Expectations as JUnit XML, for CI systems that show test reports."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

__all__ = ["write_junit"]


def write_junit(path: str | Path, summary: dict[str, Any], suite: str) -> None:
    exps = summary.get("expectations", [])
    failures = sum(not e["passed"] for e in exps)
    ts = ET.Element("testsuite", name=f"swarm-emu.{suite}", tests=str(len(exps)), failures=str(failures))
    for e in exps:
        case = ET.SubElement(ts, "testcase", classname=f"swarm-emu.{suite}", name=e["name"])
        if not e["passed"]:
            f = ET.SubElement(case, "failure", message=f"expected {e['expected']}, got {e['actual']}")
            f.text = f"{e['name']}: expected {e['expected']}, actual {e['actual']}"
    root = ET.Element("testsuites")
    root.append(ts)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)

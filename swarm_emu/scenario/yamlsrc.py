"""YAML to plain Python values, strictly, with the line of every key.

``yaml.safe_load`` keeps the last of two duplicate keys and reads YAML 1.1:
``no`` becomes False and ``014550`` an octal 6504, ``1:30`` a sexagesimal 90,
while ``1e3`` stays a string.  Here the document is composed into nodes and
converted by hand, so that each of those is an error naming the line, and a
YAML 1.2 float such as ``1e3`` is a float.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from swarm_emu.errors import ScenarioError
from swarm_emu.files import FileRefused, read_text_bounded

__all__ = ["load_yaml", "Source", "MAX_BYTES", "MAX_NODES", "MAX_DEPTH"]

MAX_BYTES = 4 * 1024 * 1024  # a scenario file larger than this is refused before it is parsed
MAX_NODES = 200_000  # values a document may expand to (aliases included): a "billion laughs" stops here
MAX_DEPTH = 64  # mappings and lists inside each other: a scenario needs five or six

_BOOL_TAG = "tag:yaml.org,2002:bool"
_INT_TAG = "tag:yaml.org,2002:int"
_FLOAT_TAG = "tag:yaml.org,2002:float"
_STR_TAG = "tag:yaml.org,2002:str"
_NULL_TAG = "tag:yaml.org,2002:null"
_FLOAT12 = re.compile(r"^[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)?$")
_OCTAL11 = re.compile(r"^[-+]?0[0-9_]+$")


class Source:
    """The file being read and the line of each key path in it: errors point at the line."""

    def __init__(self, file: str, lines: dict[tuple, int] | None = None):
        self.file, self.lines = file, lines or {}

    def error(self, path: tuple, message: str, **kw) -> ScenarioError:
        line = None
        for k in range(len(path), -1, -1):
            line = self.lines.get(tuple(path[:k]))
            if line:
                break
        return ScenarioError(self.file, path, message, line=line, **kw)

    def bad(self, path: tuple, value: Any, message: str, **kw) -> ScenarioError:
        return self.error(path, message, value=value, has_value=True, **kw)


class _Converter:
    def __init__(self, file: str):
        self.file = file
        self.lines: dict[tuple, int] = {}
        self.nodes = 0
        self._constructor = yaml.SafeLoader("")

    def err(self, path: tuple, node: yaml.Node, message: str, **kw) -> ScenarioError:
        return ScenarioError(self.file, path, message, line=node.start_mark.line + 1, **kw)

    def convert(self, node: yaml.Node, path: tuple) -> Any:
        self.nodes += 1
        if self.nodes > MAX_NODES:  # counted as expanded: an alias costs what it stands for
            raise ScenarioError(
                self.file,
                (),
                f"expands to more than {MAX_NODES:,} values (aliases included); "
                "a scenario is far smaller: is it a YAML bomb?",
            )
        self.lines.setdefault(path, node.start_mark.line + 1)
        if isinstance(node, yaml.MappingNode):
            self._constructor.flatten_mapping(node)
            out: dict[str, Any] = {}
            for knode, vnode in node.value:
                if not isinstance(knode, yaml.ScalarNode):
                    raise self.err(path, knode, "a key must be a plain name")
                key = self._scalar(knode, path)
                if not isinstance(key, str):
                    key = str(knode.value)
                if key in out:
                    raise self.err(
                        path + (key,),
                        knode,
                        f"duplicate key {key!r} (first on line "
                        f"{self.lines[path + (key,)]}); YAML would silently keep only the last",
                    )
                self.lines[path + (key,)] = knode.start_mark.line + 1
                out[key] = self.convert(vnode, path + (key,))
            return out
        if isinstance(node, yaml.SequenceNode):
            return [self.convert(v, path + (i,)) for i, v in enumerate(node.value)]
        return self._scalar(node, path)

    def _scalar(self, node: yaml.ScalarNode, path: tuple) -> Any:
        text, plain = node.value, not node.style  # (None from the Python parser, "" from libyaml)
        if node.tag == _BOOL_TAG and plain and text.lower() not in ("true", "false"):
            raise self.err(
                path,
                node,
                f"{text!r} is a YAML 1.1 boolean ({text!r} reads as "
                f"{text.lower() in ('yes', 'y', 'on')}); write true or false, or quote it for a string",
            )
        if node.tag == _INT_TAG and plain:
            if _OCTAL11.match(text):
                raise self.err(
                    path,
                    node,
                    f"{text!r} has a leading zero and YAML 1.1 reads it as octal; "
                    f"write {text.lstrip('0') or '0'} or quote it for a string",
                )
            if ":" in text:
                raise self.err(path, node, f"{text!r} reads as a base-60 number in YAML 1.1; quote it")
        if node.tag == _FLOAT_TAG and plain and ":" in text:
            raise self.err(path, node, f"{text!r} reads as a base-60 number in YAML 1.1; quote it")
        if node.tag == _STR_TAG and plain and _FLOAT12.match(text):
            return float(text)
        return self._constructor.construct_object(node, deep=True)


def _check_depth(text: str, loader, name: str) -> None:
    """Refuse nesting deeper than MAX_DEPTH from the event stream, before anything recursive sees it."""
    depth = 0
    for ev in yaml.parse(text, Loader=loader):
        if isinstance(ev, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
            depth += 1
            if depth > MAX_DEPTH:
                raise ScenarioError(
                    name,
                    (),
                    f"nests mappings and lists more than {MAX_DEPTH} deep; a scenario needs a few levels",
                    line=ev.start_mark.line + 1,
                )
        elif isinstance(ev, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
            depth -= 1


def load_yaml(path: str | Path) -> tuple[Any, dict[tuple, int]]:
    """(value, lines) of a YAML file: plain dicts/lists/scalars and the line of each key path."""
    name = str(path)
    try:
        text = read_text_bounded(path, MAX_BYTES, "scenario file")
    except FileRefused as e:
        raise ScenarioError(name, (), str(e).removeprefix(f"{name}: ")) from None
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml where installed: the same nodes, 10x faster
    try:
        _check_depth(text, loader, name)
        node = yaml.compose(text, Loader=loader)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        problem = getattr(e, "problem", None) or str(e)
        raise ScenarioError(name, (), f"is not valid YAML: {problem}", line=line) from None
    if node is None:
        raise ScenarioError(name, (), "is empty; a scenario needs at least name, duration_s and vehicles")
    conv = _Converter(name)
    value = conv.convert(node, ())
    return value, conv.lines

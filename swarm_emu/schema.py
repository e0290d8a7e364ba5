"""Typed, strict reading of one mapping of a scenario, with errors that say where.

A ``Section`` is a mapping at a key path.  It rejects unknown keys at once
(naming the nearest valid one), and its getters check type and range and
fill defaults, so the scenario builder reads like its schema.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Sequence

from swarm_emu.errors import ScenarioError, nearest

__all__ = ["Source", "Section", "REQUIRED"]


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()


class Source:
    """The file being read and the line of each key path in it."""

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


def _type_name(v: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list",
            dict: "a mapping", type(None): "empty (null)"}.get(type(v), type(v).__name__)


class Section:
    """A mapping at ``path`` whose keys must all be in ``keys``."""

    def __init__(self, src: Source, path: tuple, value: Any, keys: Iterable[str]):
        self.src, self.path, self.keys = src, tuple(path), list(keys)
        if value is None:
            value = {}
        if not isinstance(value, dict):
            raise src.bad(self.path, value, f"must be a mapping with keys {', '.join(self.keys)}, not {_type_name(value)}")
        self.value = value
        for k in value:
            if k not in self.keys:
                raise src.error(self.path + (k,), f"unknown key {k!r}", valid=", ".join(self.keys),
                                suggestion=nearest(k, self.keys))

    def has(self, key: str) -> bool:
        return key in self.value

    def raw(self, key: str, default: Any = REQUIRED) -> Any:
        if key in self.value:
            return self.value[key]
        if default is REQUIRED:
            raise self.src.error(self.path + (key,), f"is required (missing under {'.'.join(map(str, self.path)) or 'the top level'})")
        return default

    def section(self, key: str, keys: Iterable[str]) -> "Section":
        return Section(self.src, self.path + (key,), self.value.get(key), keys)

    def number(self, key: str, default: Any = REQUIRED, *, lo: float | None = None, hi: float | None = None,
               lo_open: bool = False, hi_open: bool = False, allow_inf: bool = False, allow_none: bool = False,
               integer: bool = False) -> Any:
        v = self.raw(key, default)
        p = self.path + (key,)
        if v is None and allow_none:
            return None
        if v is default and key not in self.value:
            return v
        return check_number(self.src, p, v, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open,
                            allow_inf=allow_inf, integer=integer)

    def string(self, key: str, default: Any = REQUIRED, *, choices: Sequence[str] | None = None) -> Any:
        v = self.raw(key, default)
        if v is default and key not in self.value:
            return v
        p = self.path + (key,)
        if not isinstance(v, str):
            raise self.src.bad(p, v, f"must be a string, not {_type_name(v)}",
                               valid=", ".join(choices) if choices else None)
        if choices is not None and v not in choices:
            raise self.src.bad(p, v, "is not a known choice", valid=", ".join(choices), suggestion=nearest(v, choices))
        return v

    def boolean(self, key: str, default: Any = REQUIRED) -> Any:
        v = self.raw(key, default)
        if not isinstance(v, bool):
            raise self.src.bad(self.path + (key,), v, f"must be true or false, not {_type_name(v)}")
        return v


def check_number(src: Source, p: tuple, v: Any, *, lo=None, hi=None, lo_open=False, hi_open=False,
                 allow_inf=False, integer=False) -> float | int:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise src.bad(p, v, f"must be {'an integer' if integer else 'a number'}, not {_type_name(v)}")
    if integer and not (isinstance(v, int) or float(v).is_integer()):
        raise src.bad(p, v, "must be a whole number")
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise src.bad(p, v, "must be a finite number")
    rng = _range_text(lo, hi, lo_open, hi_open)
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise src.bad(p, v, f"is out of range: must be {rng}")
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise src.bad(p, v, f"is out of range: must be {rng}")
    return int(v) if integer else float(v)


def _range_text(lo, hi, lo_open, hi_open) -> str:
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {lo:g}")
    if hi is not None:
        parts.append(f"{'<' if hi_open else '<='} {hi:g}")
    return " and ".join(parts) or "a number"


def vector(src: Source, p: tuple, v: Any, n: int = 3) -> tuple[float, ...]:
    """A list of n finite numbers."""
    if not isinstance(v, list) or len(v) != n:
        raise src.bad(p, v, f"must be a list of {n} numbers")
    return tuple(check_number(src, p + (i,), x) for i, x in enumerate(v))

"""The exception tree and the exit codes that go with it.

    SwarmEmuError
     +-- ScenarioError(ValueError)   bad input: names file, key path, value, what is valid  -> exit 2
     +-- InputError(ValueError)      a bad flag or path (--out, --connect ...): names it     -> exit 2
     +-- RunError(RuntimeError)      the run could not be carried out (port in use,
                                     router unreachable, a child failed to start)          -> exit 3

Exit codes of the CLI:
    0  every expectation passed        2  bad input or usage
    1  an expectation failed           3  the run could not be carried out
    130 interrupted (Ctrl-C / SIGTERM); the run folder is still complete
"""

from __future__ import annotations

import difflib
from typing import Any, Iterable

__all__ = [
    "SwarmEmuError",
    "ScenarioError",
    "InputError",
    "RunError",
    "EXIT_OK",
    "EXIT_FAILED",
    "EXIT_USAGE",
    "EXIT_RUN",
    "EXIT_INTERRUPTED",
    "nearest",
]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_RUN = 3
EXIT_INTERRUPTED = 130


class SwarmEmuError(Exception):
    """Base of every error swarm-emu raises on purpose."""


def nearest(word: str, choices: Iterable[str]) -> str | None:
    """The closest valid name to a misspelt one, or None."""
    m = difflib.get_close_matches(str(word), list(choices), n=1, cutoff=0.5)
    return m[0] if m else None


def fmt_path(path: tuple) -> str:
    """("faults", 0, "until_s") -> "faults[0].until_s" (the empty path: "<top level>")."""
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "<top level>"


class ScenarioError(SwarmEmuError, ValueError):
    """A scenario that cannot be used, with everything needed to fix it.

    str() reads like ``seven.yaml:12: link.range_m: -3 is not valid: must be > 0``.
    """

    def __init__(
        self,
        file: str,
        path: tuple,
        message: str,
        *,
        value: Any = None,
        has_value: bool = False,
        valid: str | None = None,
        suggestion: str | None = None,
        line: int | None = None,
    ):
        self.file, self.path, self.message = file, tuple(path), message
        self.value, self.valid, self.suggestion, self.line = value, valid, suggestion, line
        where = f"{file}:{line}" if line else file
        text = f"{where}: {fmt_path(self.path)}: "
        text += f"{value!r}: {message}" if has_value else message
        if valid:
            text += f"; valid: {valid}"
        if suggestion:
            text += f" (did you mean {suggestion!r}?)"
        super().__init__(text)


class InputError(SwarmEmuError, ValueError):
    """A command-line value or path that cannot be used; the message names it and what would do."""


class RunError(SwarmEmuError, RuntimeError):
    """The run could not be carried out; the message says what to change."""

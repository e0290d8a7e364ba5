"""Names that become parts of Zenoh keys: run names and vehicle ids.

Keys are ``swarm/<run>/<id>/mavlink``; a ``*`` or ``/`` in a name would turn a
key into a wildcard or another level, so names are restricted to [A-Za-z0-9_-].
"""

from __future__ import annotations

import re

__all__ = ["NAME_RE", "check_name", "InvalidName"]

NAME_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


class InvalidName(ValueError):
    """A run name or id that is not 1-64 characters of [A-Za-z0-9_-]."""


def check_name(value: str, what: str = "name") -> str:
    """Return value if it is a valid key part, else raise InvalidName saying why."""
    if not isinstance(value, str) or not NAME_RE.match(value):
        raise InvalidName(f"{what} {value!r} is not valid: use 1-64 characters of A-Z a-z 0-9 _ -")
    return value

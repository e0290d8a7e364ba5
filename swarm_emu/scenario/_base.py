"""What every section of a scenario is made of: a frozen, keyword-only struct that refuses unknown keys,
and the annotated number types that carry each key's help and bounds (spec.py and faultspec.py)."""

from typing import Annotated, Union

import msgspec
from msgspec import Meta

__all__ = ["Section", "num", "integer", "opt", "require", "Vec3", "Probability"]


class Section(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A mapping of a scenario: frozen, keyword-only, unknown keys refused."""


def num(help: str, **bounds) -> type:
    return Annotated[float, Meta(description=help, **bounds)]


def integer(help: str, **bounds) -> type:
    return Annotated[int, Meta(description=help, **bounds)]


def opt(help: str, **bounds) -> type:
    return Union[Annotated[float, Meta(description=help, **bounds)], None]


Vec3 = Annotated[tuple[float, float, float], Meta(description="[x, y, z] or [roll, pitch, yaw]")]
Probability = Annotated[float, Meta(ge=0.0, le=1.0)]


def require(cond: bool, key: str, message: str) -> None:
    """A rule local to a section, broken at ``key`` (the error then points at that key)."""
    if not cond:
        raise ValueError(f"{key}: {message}")

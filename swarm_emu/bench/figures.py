"""Figures printed to the precision they carry: a state age is good to a tenth of a millisecond on
these machines, not to the 1e-14 that float arithmetic leaves on it."""

from __future__ import annotations

__all__ = ["figure"]


def figure(value: float | None, digits: int = 1) -> str:
    """``value`` with ``digits`` decimals; "-" when there is none."""
    return "-" if value is None else f"{value:.{digits}f}"

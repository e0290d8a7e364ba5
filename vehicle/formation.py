"""Formation shapes: the offsets H_i (N, 3) of each vehicle from the virtual leader (NED, m).

A registry maps a shape name to ``f(n, unit_m) -> (n, 3)``; ``offsets`` looks a
name up and lists the valid ones when it is unknown.  ``yuan-v7`` is the
seven-AUV V of Yuan et al., section 1.3, exactly as printed there.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

__all__ = ["SHAPES", "offsets", "yuan_v7", "UnknownShape"]


class UnknownShape(KeyError):
    """A shape name that is not in SHAPES."""


def yuan_v7(n: int, unit_m: float) -> np.ndarray:
    """H_i of the paper (i = 1..7, r = unit_m):

    H_i = sin(3pi/4) [r(i-4), 0.5r, r(4-i)]   for i = 1..4
    H_i = cos(3pi/4) [r(4-i), 0.5r, r(4-i)]   for i = 5..7
    """
    if n != 7:
        raise ValueError(f"shape yuan-v7 is defined for exactly 7 vehicles, not {n}")
    r = float(unit_m)
    s, c = math.sin(3 * math.pi / 4), math.cos(3 * math.pi / 4)
    rows = [[s * r * (i - 4), s * 0.5 * r, s * r * (4 - i)] for i in range(1, 5)]
    rows += [[c * r * (4 - i), c * 0.5 * r, c * r * (4 - i)] for i in range(5, 8)]
    return np.array(rows)


def line(n: int, unit_m: float) -> np.ndarray:
    """n vehicles abreast along east (y), spaced unit_m, centred."""
    h = np.zeros((n, 3))
    h[:, 1] = (np.arange(n) - (n - 1) / 2) * unit_m
    return h


def circle(n: int, unit_m: float) -> np.ndarray:
    """n vehicles on a horizontal circle with neighbour spacing unit_m (chord)."""
    if n == 1:
        return np.zeros((1, 3))
    radius = unit_m / (2 * math.sin(math.pi / n))
    ang = 2 * math.pi * np.arange(n) / n
    return np.column_stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros(n)])


def wedge(n: int, unit_m: float) -> np.ndarray:
    """A horizontal V pointing north: the leader at the tip, arms at 45 deg, spacing unit_m."""
    h = np.zeros((n, 3))
    for i in range(1, n):
        rank = (i + 1) // 2
        side = 1 if i % 2 else -1
        d = rank * unit_m / math.sqrt(2)
        h[i] = [-d, side * d, 0.0]
    return h - h.mean(axis=0)


def grid(n: int, unit_m: float) -> np.ndarray:
    """Rows of ceil(sqrt(n)) vehicles in the horizontal plane, spacing unit_m, centred."""
    cols = math.ceil(math.sqrt(n))
    k = np.arange(n)
    h = np.column_stack([(k // cols) * unit_m, (k % cols) * unit_m, np.zeros(n)])
    return h - h.mean(axis=0)


SHAPES: dict[str, Callable[[int, float], np.ndarray]] = {
    "yuan-v7": yuan_v7,
    "line": line,
    "circle": circle,
    "wedge": wedge,
    "grid": grid,
}


def offsets(shape: str, n: int, unit_m: float) -> np.ndarray:
    """H (n, 3) of a named shape; UnknownShape lists the valid names."""
    try:
        f = SHAPES[shape]
    except KeyError:
        raise UnknownShape(f"unknown formation shape {shape!r}; valid: {', '.join(sorted(SHAPES))}") from None
    return f(n, unit_m)

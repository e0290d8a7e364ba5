"""Range-limited delivery: the plane cut into square cells, so that a frame goes only where it can matter.

With every vehicle hearing every other, a swarm's fan-out grows as N squared.  A swarm wider than its
range cuts the plane (north, east; depth is not cut) into cells of side ``size_m``: a sender's frame
goes to its cell's key (Zenoh) or multicast group (UDP), and a receiver listens to the cells within
``listen_m`` of it.  Of what it hears, it decides (the link model) only the frames of senders in the
cells within ``decide_m`` of it, and the rest as if never heard; ``sim`` applies the same rule, so a
lockstep run is the same with or without the transport cutting anything.

    decide_m = range + margin     every sender in range is in one of those cells
    listen_m = range + 2 margin   still so after the receiver moves up to ``margin`` (a step), while
                                  its subscriptions follow it
    size_m   = listen_m           a receiver listens to 3 x 3 cells at most (UDP: 9 groups joined of
                                  the 20 Linux allows a socket)

A sender's cell is taken from its position as the frame carries it (float32), so sender and receiver
compute the same cell; docs/link-model.md, "Range-limited delivery".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Cells", "cell_name", "group_of"]


def cell_name(cell: tuple[int, int]) -> str:
    """The cell's key level: ``c<north>_<east>`` (indices may be negative)."""
    return f"c{cell[0]}_{cell[1]}"


def group_of(cell: tuple[int, int], prefix: tuple[int, int] = (239, 193)) -> str:
    """The IPv4 multicast group of a cell: prefix.n.e with the indices modulo 256 (cells 256 apart share
    a group; what a receiver hears from there is beyond its cells and never decided)."""
    return f"{prefix[0]}.{prefix[1]}.{cell[0] % 256}.{cell[1] % 256}"


@dataclass(frozen=True)
class Cells:
    """The cut of the plane for a link whose longest range is ``range_m``, listened to ``margin_m`` past
    what a step needs (see the module docstring)."""

    range_m: float
    margin_m: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.range_m) and self.range_m > 0):
            raise ValueError(f"cells need a finite range, not {self.range_m!r}")
        if not self.margin_m > 0:
            raise ValueError(f"the cells' margin must be > 0 m, not {self.margin_m!r}")

    @property
    def decide_m(self) -> float:
        return self.range_m + self.margin_m

    @property
    def listen_m(self) -> float:
        return self.range_m + 2.0 * self.margin_m

    @property
    def size_m(self) -> float:
        return self.listen_m

    def cell_of(self, north_m: float, east_m: float) -> tuple[int, int]:
        """The cell of a position as a frame carries it (the sender rounds to float32 first: ``own_cell``)."""
        s = self.size_m
        return math.floor(north_m / s), math.floor(east_m / s)

    def own_cell(self, eta) -> tuple[int, int]:
        """A sender's cell, from its position rounded as its ODOMETRY frame carries it."""
        return self.cell_of(float(np.float32(eta[0])), float(np.float32(eta[1])))

    def span(self, north_m: float, east_m: float, r: float) -> tuple[int, int, int, int]:
        s = self.size_m
        return (
            math.floor((north_m - r) / s),
            math.floor((north_m + r) / s),
            math.floor((east_m - r) / s),
            math.floor((east_m + r) / s),
        )

    def around(self, north_m: float, east_m: float, r: float) -> frozenset[tuple[int, int]]:
        """Every cell a disc of radius r about (north, east) touches."""
        n0, n1, e0, e1 = self.span(north_m, east_m, r)
        return frozenset((n, e) for n in range(n0, n1 + 1) for e in range(e0, e1 + 1))

    def listened(self, eta) -> frozenset[tuple[int, int]]:
        """The cells a receiver at eta listens to."""
        return self.around(float(eta[0]), float(eta[1]), self.listen_m)

    def decided(self, senders_ne: np.ndarray, eta) -> np.ndarray:
        """(m,) whether frames from senders at these (m, 2+) positions (as their frames carry them) are
        decided by a receiver at eta: their cell is one of those within decide_m of it."""
        n0, n1, e0, e1 = self.span(float(eta[0]), float(eta[1]), self.decide_m)
        s = self.size_m
        cn = np.floor(senders_ne[:, 0] / s)
        ce = np.floor(senders_ne[:, 1] / s)
        return (cn >= n0) & (cn <= n1) & (ce >= e0) & (ce <= e1)

"""Link models: decide, per frame, whether and when a receiver gets it, and why.

Decided at the receiver from the sender's state carried in the frame and the
receiver's own state (DESIGN.md section 4), so the decision is the same for
every transport, in the simulator and in a vehicle process.  Pure numpy.

``LinkParams`` is the data; ``decide_range`` is the range cutoff every link
applies.  A link with no delay and no loss is *ideal*: the simulator then
evaluates it for all pairs at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["LinkParams", "in_range", "REASONS"]

#: Reason codes carried by every decision.
REASONS = ("delivered", "out_of_range", "out_of_range_at_arrival", "lost", "queue_full", "rejected")


@dataclass(frozen=True)
class LinkParams:
    """range_m: a receiver hears a sender only within this distance (m); inf = unlimited."""

    range_m: float = math.inf

    def __post_init__(self) -> None:
        if not self.range_m > 0:
            raise ValueError(f"LinkParams.range_m must be > 0, got {self.range_m!r}")

    @property
    def ideal(self) -> bool:
        """True when frames arrive at once and are never lost (range still applies)."""
        return True


def in_range(p_sender: np.ndarray, p_receiver: np.ndarray, range_m: float) -> np.ndarray:
    """||p_sender - p_receiver|| <= range_m, elementwise over (..., 3)."""
    d = np.asarray(p_sender, dtype=float) - np.asarray(p_receiver, dtype=float)
    return (d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]) <= range_m * range_m

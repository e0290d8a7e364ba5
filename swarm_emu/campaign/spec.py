"""Every campaign key, declared once (as ``scenario.spec`` declares a scenario's): type, default, bounds, help.

A campaign is a scenario and the ways it is varied::

    name: partition-recovery
    scenario: ../scenarios/faults/partition-heals.yaml    # relative to the campaign file
    mode: sim                                             # sim | lockstep | realtime
    set: {link.loss.model: bernoulli}                     # applied to every point
    axes:                                                 # scenario key paths, as a scenario error names them
      faults[0].until_s: {from: 5, to: 15, step: 5}
      link.loss.p: [0.0, 0.05, 0.1]
    seeds: 5                                              # or a list
    expect:
      - {name: recovers, metric: passed, stat: share, at_least: 0.9, per: cell}

``load.load_campaign`` reads it, expands its points and holds every point to the scenario's own rules
before anything runs.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Union

import msgspec
from msgspec import Meta

from swarm_emu.scenario._base import Section, integer as _int

__all__ = [
    "json_schema",
    "Campaign",
    "Sample",
    "Expectation",
    "Range",
    "Linspace",
    "MODES",
    "STATS",
    "DEFAULT_METRICS",
    "UP_METRICS",
    "MAX_POINTS",
]

MODES = ("sim", "lockstep", "realtime")
STATS = ("share", "mean", "median", "min", "max", "p05", "p95")
MAX_POINTS = 1_000_000  # points a campaign may expand to (each is a row and a folder)

# What a row holds when the campaign names no metrics: faults.* is expanded per fault of the scenario
# (faults.<name>.recovery_s and faults.<name>.formation_error_m_peak_during); the up modes add UP_METRICS.
DEFAULT_METRICS = (
    "convergence_time_s",
    "final_formation_error_m",
    "min_separation_m",
    "delivered_share",
    "faults.*",
    "passed",
)
UP_METRICS = ("deadline_miss_rate", "state_age_p99_ms")


class Range(Section, kw_only=True):
    """Values from ``from`` to ``to`` (inclusive, within half a step) every ``step``."""

    from_: Annotated[float, Meta(description="the first value")] = msgspec.field(name="from")
    to: Annotated[float, Meta(description="the last value (included when the steps land on it)")]
    step: Annotated[float, Meta(gt=0.0, description="the step between values (> 0)")]


class Linspace(Section):
    """``n`` values evenly from ``a`` to ``b``: ``{linspace: [a, b, n]}``."""

    linspace: Annotated[
        tuple[float, float, Annotated[int, Meta(ge=1, le=100_000)]], Meta(description="[first, last, count]")
    ]


class Sample(Section):
    """Random points inside the axes' ranges (Latin hypercube) instead of the grid."""

    n: _int("how many points (each then run for every seed)", ge=1, le=MAX_POINTS)
    seed: _int("the seed of the draw (the same seed, the same points)", ge=0) = 0


class Expectation(Section, kw_only=True):
    """A campaign-level expectation, one JUnit case: ``stat`` of ``metric`` over the rows (``where`` they
    match), per grid cell (across seeds) or over the whole campaign, at least and/or at most a bound."""

    name: Annotated[str, Meta(min_length=1, max_length=128, description="the case's name")]
    metric: Annotated[
        str,
        Meta(
            min_length=1,
            description="a metric of the campaign's rows (e.g. passed, convergence_time_s, faults.split.recovery_s)",
        ),
    ] = "passed"
    stat: Literal["share", "mean", "median", "min", "max", "p05", "p95"] = "share"
    at_least: Union[float, None] = None
    at_most: Union[float, None] = None
    per: Literal["cell", "campaign"] = "campaign"
    where: dict[str, Any] = {}
    allow_missing: Annotated[
        bool,
        Meta(
            description="rows without the metric (a fault that never recovered) are "
            "left out; default: they fail the case"
        ),
    ] = False

    def __post_init__(self) -> None:
        if self.at_least is None and self.at_most is None:
            raise ValueError("at_least: an expectation needs a bound: at_least, at_most or both")


class Campaign(Section, kw_only=True):
    """A sweep of a scenario: the grid (or a sample) of its axes, times its seeds."""

    name: Annotated[str, Meta(pattern=r"^[A-Za-z0-9_-]{1,64}$", description="the campaign's name")]
    scenario: Annotated[str, Meta(min_length=1, description="the scenario file, relative to the campaign file")]
    description: str = ""
    mode: Literal["sim", "lockstep", "realtime"] = "sim"
    set: dict[str, Any] = {}
    axes: dict[str, Union[list[Any], dict[str, Any]]] = {}
    zip: Annotated[bool, Meta(description="pair the axes' values (all the same length) instead of the grid")] = False
    seeds: Union[Annotated[int, Meta(ge=1, le=100_000)], list[Annotated[int, Meta(ge=0)]]] = 1
    sample: Union[Sample, None] = None
    metrics: Union[list[str], None] = None
    expect: list[Expectation] = []
    keep: Literal["summary", "all"] = "summary"
    batch: Annotated[
        bool,
        Meta(
            description="sim points that differ only in their seed and gains (control), over an "
            "ideal link, run as one vectorised batch (the same rows); false runs each point alone"
        ),
    ] = True


def json_schema() -> dict[str, Any]:
    """The JSON Schema of a campaign file (``swarm-emu schema --campaign``)."""
    schema = msgspec.json.schema(Campaign)
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "swarm-emu campaign"
    return schema

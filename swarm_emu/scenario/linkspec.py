"""A scenario's ``link`` section: its declaration (Link, its Delay, Loss models and Pairs), and the link
model's ``LinkSpec`` it makes (link/model.py).  ``scenario.spec`` takes the section from here.

The default parameters come from the section; each pair's override from the section with the
pair's keys laid over it.  A pair's ``delay`` keys are laid over the link's one by one, and an
inherited key that no longer applies is dropped (a pair with ``jitter_ms: 0`` under a jittered link
has no distribution); a key the pair sets itself that does not apply is an error, as anywhere.  A
pair's ``loss`` replaces the link's whole.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Annotated, Literal, Union

import msgspec
from msgspec import Meta
from msgspec.structs import force_setattr

from link.cells import Cells
from link.model import Delay as CoreDelay, LinkFault, LinkParams, LinkSpec, Loss as CoreLoss, Override
from swarm_emu.scenario._base import (
    Probability,
    Section as _Section,
    num as _num,
    opt as _opt,
    require as _require,
)
from swarm_emu.scenario.faultspec import LINK_FAULTS
from swarm_emu.scenario.stackspec import External

__all__ = [
    "Link",
    "CellsSection",
    "Delay",
    "PairDelay",
    "Pair",
    "Loss",
    "LossNone",
    "LossBernoulli",
    "LossGilbertElliott",
    "LossRange",
    "DEFAULT_SOUND_SPEED_MPS",
    "DEFAULT_QUEUE_FRAMES",
    "DEFAULT_DISTRIBUTION",
    "JITTER_DISTRIBUTIONS",
    "link_spec",
    "pair_delay",
    "core_params",
    "fault_steps",
    "fault_pairs",
    "link_faults",
]

DEFAULT_SOUND_SPEED_MPS = 1500.0  # sea water, when delay.acoustic
DEFAULT_QUEUE_FRAMES = 16  # frames a modem holds while it sends, when link.bit_rate_bps
DEFAULT_DISTRIBUTION = "uniform"  # delay.distribution, when delay.jitter_ms > 0
JITTER_DISTRIBUTIONS = ("uniform", "normal", "pareto", "paretonormal")


# -- the section -----------------------------------------------------------------------------------
class Delay(_Section):
    """delay = base + jitter (+ distance / sound speed when acoustic) (+ modem queueing and air time)."""

    base_ms: _num("fixed delay (ms)", ge=0.0, le=3.6e6) = 0.0
    jitter_ms: _num("jitter: half-width (uniform) or standard deviation (others) (ms)", ge=0.0, le=3.6e6) = 0.0
    distribution: Union[Literal[JITTER_DISTRIBUTIONS], None] = None
    acoustic: Annotated[bool, Meta(description="add distance / sound_speed_mps")] = False
    sound_speed_mps: _opt(f"speed of sound (m/s); default {DEFAULT_SOUND_SPEED_MPS:g}, when acoustic", gt=0.0) = None

    def __post_init__(self) -> None:
        if self.jitter_ms > 0:
            if self.distribution is None:
                force_setattr(self, "distribution", DEFAULT_DISTRIBUTION)
        else:
            _require(self.distribution is None, "distribution", "applies only when jitter_ms > 0")
        if self.acoustic:
            if self.sound_speed_mps is None:
                force_setattr(self, "sound_speed_mps", DEFAULT_SOUND_SPEED_MPS)
        else:
            _require(self.sound_speed_mps is None, "sound_speed_mps", "applies only when acoustic: true")


class PairDelay(_Section):
    """A pair's delay keys; those left out are the link's."""

    base_ms: _opt("fixed delay (ms)", ge=0.0, le=3.6e6) = None
    jitter_ms: _opt("jitter (ms)", ge=0.0, le=3.6e6) = None
    distribution: Union[Literal[JITTER_DISTRIBUTIONS], None] = None
    acoustic: Union[bool, None] = None
    sound_speed_mps: _opt("speed of sound (m/s)", gt=0.0) = None


class LossNone(_Section, tag_field="model", tag="none"):
    """No loss."""


class LossBernoulli(_Section, tag_field="model", tag="bernoulli"):
    """Each frame lost with probability p, independently."""

    p: Annotated[Probability, Meta(description="loss probability")]


class LossGilbertElliott(_Section, tag_field="model", tag="gilbert-elliott"):
    """Bursts, as netem's gemodel: good -> bad with p, bad -> good with r; lost with loss_bad (1 - h) in
    the bad state, loss_good (1 - k) in the good one."""

    p: Annotated[Probability, Meta(description="good -> bad transition probability, per frame")]
    r: Annotated[Probability, Meta(description="bad -> good transition probability, per frame")]
    loss_bad: Annotated[Probability, Meta(description="loss probability in the bad state (1 - h)")] = 1.0
    loss_good: Annotated[Probability, Meta(description="loss probability in the good state (1 - k)")] = 0.0


class LossRange(_Section, tag_field="model", tag="range"):
    """No loss up to loss_start_m, rising linearly to loss_at_range at the link's range_m."""

    loss_start_m: _num("distance where loss starts (m)", ge=0.0)
    loss_at_range: Annotated[Probability, Meta(description="loss probability at range_m")] = 1.0


Loss = Union[LossNone, LossBernoulli, LossGilbertElliott, LossRange]
PairIds = Union[Annotated[int, Meta(ge=1)], list[Annotated[int, Meta(ge=1)]], Literal["*"]]


class Pair(_Section):
    """A directed override: frames from ``src`` to ``dst`` (ids, lists of ids, or "*"); the last match
    wins.  Keys left out are the link's; a ``loss`` given here replaces the link's whole."""

    src: PairIds = "*"
    dst: PairIds = "*"
    range_m: _opt("communication range of these pairs (m)", gt=0.0) = None
    delay: Union[PairDelay, None] = None
    loss: Union[Loss, None] = None
    bit_rate_bps: _opt("modem bit rate (bit/s)", gt=0.0) = None
    queue_frames: Union[Annotated[int, Meta(ge=0, le=100_000)], None] = None


class CellsSection(_Section):
    """Range-limited delivery (link/cells.py): each frame goes only to the vehicles whose cells can be in
    range, over per-cell Zenoh keys or per-cell multicast groups; a receiver decides only the frames of
    senders in the cells within range + margin_m of it, in `sim` as in `up`."""

    margin_m: _num(
        "how far past the longest range a receiver decides frames (m); it listens twice as far past it; "
        "at least what a vehicle moves in a step",
        gt=0.0,
    ) = 2.0


class Link(_Section):
    """How state moves, decided at the receiver (link/model.py): range, delay, loss, a half-duplex modem;
    or (``external``) a comms stack under test, whose delay and loss are measured instead."""

    range_m: _num("communication range, SetDis of the paper (m); .inf: unlimited", gt=0.0) = math.inf
    delay: Delay = Delay()
    loss: Loss = LossNone()
    bit_rate_bps: _opt("half-duplex modem bit rate (bit/s); null: no modem, frames take no air time", gt=0.0) = None
    queue_frames: Union[
        Annotated[
            int,
            Meta(
                ge=0,
                le=100_000,
                description=(
                    f"frames a modem holds while it sends, more are dropped; default {DEFAULT_QUEUE_FRAMES}, with a modem"
                ),
            ),
        ],
        None,
    ] = None
    tx_rate_hz: _opt("state frames a vehicle sends per second; null: every step", gt=0.0) = None
    stale_after_s: _opt(
        "how old a neighbour's state may be and still be used (s); null: see docs/scenarios.md", ge=0.0
    ) = None
    pairs: list[Pair] = []
    external: Union[External, None] = None
    cells: Union[CellsSection, None] = None

    def __post_init__(self) -> None:
        if self.external is not None:  # the stack's delay and loss are what is measured, not modelled
            for key, off in (
                ("delay", self.delay == Delay()),
                ("loss", isinstance(self.loss, LossNone)),
                ("bit_rate_bps", self.bit_rate_bps is None),
                ("pairs", not self.pairs),
            ):
                _require(
                    off,
                    key,
                    "is the stack's with link.external: it carries the frames (leave it out; "
                    "`swarm-emu fit-link RUN` writes a model of what it did)",
                )
        if self.cells is not None:
            _require(self.external is None, "cells", "cannot cut a comms stack's delivery (leave out link.cells)")
            for i, p in enumerate(self.pairs):
                _require(
                    p.range_m is None or math.isfinite(p.range_m),
                    "cells",
                    f"need every range finite: pairs[{i}].range_m is {p.range_m:g}",
                )
            _require(
                math.isfinite(self.range_m),
                "cells",
                f"need a finite range_m, not {self.range_m:g} (they cut delivery at it)",
            )
        if isinstance(self.loss, LossRange):
            _require(
                math.isfinite(self.range_m) and self.loss.loss_start_m < self.range_m,
                "loss",
                f"the range loss ramp needs a finite range_m above its loss_start_m, not {self.range_m:g}",
            )
        if self.bit_rate_bps is not None:
            if self.queue_frames is None:
                force_setattr(self, "queue_frames", DEFAULT_QUEUE_FRAMES)
        else:
            _require(self.queue_frames is None, "queue_frames", "applies only with a modem (bit_rate_bps)")


# -- the LinkSpec it makes ---------------------------------------------------------------------------


def _loss(loss) -> CoreLoss:
    if isinstance(loss, LossNone):
        return CoreLoss(model="none")
    if isinstance(loss, LossBernoulli):
        return CoreLoss(model="bernoulli", p=loss.p)
    if isinstance(loss, LossGilbertElliott):
        return CoreLoss(model="gilbert-elliott", p=loss.p, r=loss.r, loss_bad=loss.loss_bad, loss_good=loss.loss_good)
    if isinstance(loss, LossRange):
        return CoreLoss(model="range", loss_start_m=loss.loss_start_m, loss_at_range=loss.loss_at_range)
    raise TypeError(f"not a loss model: {loss!r}")


def _delay(d: Delay) -> CoreDelay:
    return CoreDelay(
        base_ms=d.base_ms,
        jitter_ms=d.jitter_ms,
        distribution=d.distribution,
        sound_speed_mps=d.sound_speed_mps if d.acoustic else None,
    )


def pair_delay(base: Delay, pair: Pair) -> Delay:
    """The delay of a pair: its keys over the link's (msgspec.ValidationError if one does not apply)."""
    if pair.delay is None:
        return base
    own = {k: v for k, v in msgspec.structs.asdict(pair.delay).items() if v is not None}
    merged = {k: v for k, v in msgspec.structs.asdict(base).items() if v is not None} | own
    if "distribution" not in own and not merged["jitter_ms"] > 0:
        merged.pop("distribution", None)
    if "sound_speed_mps" not in own and not merged["acoustic"]:
        merged.pop("sound_speed_mps", None)
    return msgspec.convert(merged, Delay)


def core_params(link: Link, pair: Pair | None = None) -> LinkParams:
    """LinkParams of the link section, or of one of its pairs."""
    if pair is None:
        return LinkParams(
            range_m=link.range_m,
            delay=_delay(link.delay),
            loss=_loss(link.loss),
            bit_rate_bps=link.bit_rate_bps,
            queue_frames=link.queue_frames,
        )
    bit_rate = pair.bit_rate_bps if pair.bit_rate_bps is not None else link.bit_rate_bps
    queue = pair.queue_frames if pair.queue_frames is not None else link.queue_frames
    if pair.queue_frames is not None and bit_rate is None:
        raise ValueError("queue_frames: applies only with a modem (bit_rate_bps)")
    if bit_rate is not None and queue is None:
        queue = DEFAULT_QUEUE_FRAMES
    return LinkParams(
        range_m=pair.range_m if pair.range_m is not None else link.range_m,
        delay=_delay(pair_delay(link.delay, pair)),
        loss=_loss(pair.loss if pair.loss is not None else link.loss),
        bit_rate_bps=bit_rate,
        queue_frames=queue,
    )


def _ids(v) -> frozenset[int] | None:
    if v == "*":
        return None
    return frozenset([v] if isinstance(v, int) else v)


def link_spec(link: Link, seed: int, faults=(), ids=(), h_s: float = 1.0, run_s: float = 0.0) -> LinkSpec:
    """The link model's LinkSpec of a scenario's link section, its seed, and its link faults (over the
    swarm's ``ids``, on the step grid of ``h_s``); range-limited delivery cut for its longest range."""
    spec = LinkSpec(
        default=core_params(link),
        overrides=tuple(Override(src=_ids(p.src), dst=_ids(p.dst), params=core_params(link, p)) for p in link.pairs),
        seed=seed,
        faults=tuple(link_faults(faults, list(ids), h_s, run_s)),
    )
    if link.cells is None:
        return spec
    return dataclasses.replace(spec, cells=Cells(range_m=spec.max_range_m, margin_m=link.cells.margin_m))


def fault_steps(f, h_s: float, run_s: float) -> tuple[int, int]:
    """The steps a fault spans, [k0, k1): from the first step at or after at_s to the first at or after its end."""
    k0 = math.ceil(f.at_s / h_s - 1e-9)
    return k0, max(k0 + 1, math.ceil(f.end_s(run_s) / h_s - 1e-9))


def fault_pairs(f, ids: list[int]) -> frozenset[tuple[int, int]]:
    """The directed pairs (src, dst) a link fault hits."""
    kind = f.__struct_config__.tag
    every = [(s, d) for s in ids for d in ids if s != d]
    if kind == "blackout":
        v = set(f.vehicles)
        rx, tx = f.direction in ("rx", "both"), f.direction in ("tx", "both")
        return frozenset((s, d) for s, d in every if (rx and d in v) or (tx and s in v))
    if kind == "partition":
        group = {v: g for g, members in enumerate(f.groups) for v in members}
        rest = len(f.groups)  # the vehicles in no group form one more
        return frozenset((s, d) for s, d in every if group.get(s, rest) != group.get(d, rest))
    if kind == "one_way":
        return frozenset((s, d) for s in f.src for d in f.dst if s != d)
    to = set(f.vehicles) if f.vehicles else set(ids)  # loss_burst, delay_spike: frames to these
    return frozenset((s, d) for s, d in every if d in to)


def link_faults(faults, ids: list[int], h_s: float, run_s: float) -> list[LinkFault]:
    """The scenario's link faults as the link model takes them: frames *sent* at steps k0 <= k < k1 (the
    window's edges half a step early, so a frame stamped k h is inside whatever its float rounding)."""
    out = []
    for f in faults:
        kind = f.__struct_config__.tag
        if kind not in LINK_FAULTS:
            continue
        k0, k1 = fault_steps(f, h_s, run_s)
        out.append(
            LinkFault(
                kind,
                (k0 - 0.5) * h_s,
                (k1 - 0.5) * h_s,
                fault_pairs(f, ids),
                loss=getattr(f, "loss", getattr(f, "probability", 1.0)),
                extra_delay_ms=getattr(f, "extra_delay_ms", getattr(f, "gap_ms", 0.0)),
            )
        )
    return out

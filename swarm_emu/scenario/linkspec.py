"""A scenario's ``link`` section turned into the link model's ``LinkSpec`` (link/model.py).

The default parameters come from the section; each pair's override from the section with the
pair's keys laid over it.  A pair's ``delay`` keys are laid over the link's one by one, and an
inherited key that no longer applies is dropped (a pair with ``jitter_ms: 0`` under a jittered link
has no distribution); a key the pair sets itself that does not apply is an error, as anywhere.  A
pair's ``loss`` replaces the link's whole.
"""

from __future__ import annotations

import msgspec

from link.model import Delay as CoreDelay
from link.model import LinkParams, LinkSpec, Override
from link.model import Loss as CoreLoss
from swarm_emu.scenario.spec import (
    DEFAULT_QUEUE_FRAMES,
    Delay,
    Link,
    LossBernoulli,
    LossGilbertElliott,
    LossNone,
    LossRange,
    Pair,
)

__all__ = ["link_spec", "pair_delay", "core_params"]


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
    return CoreDelay(base_ms=d.base_ms, jitter_ms=d.jitter_ms, distribution=d.distribution,
                     sound_speed_mps=d.sound_speed_mps if d.acoustic else None)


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
        return LinkParams(range_m=link.range_m, delay=_delay(link.delay), loss=_loss(link.loss),
                          bit_rate_bps=link.bit_rate_bps, queue_frames=link.queue_frames)
    bit_rate = pair.bit_rate_bps if pair.bit_rate_bps is not None else link.bit_rate_bps
    queue = pair.queue_frames if pair.queue_frames is not None else link.queue_frames
    if pair.queue_frames is not None and bit_rate is None:
        raise ValueError("queue_frames: applies only with a modem (bit_rate_bps)")
    if bit_rate is not None and queue is None:
        queue = DEFAULT_QUEUE_FRAMES
    return LinkParams(range_m=pair.range_m if pair.range_m is not None else link.range_m,
                      delay=_delay(pair_delay(link.delay, pair)), loss=_loss(pair.loss if pair.loss is not None else link.loss),
                      bit_rate_bps=bit_rate, queue_frames=queue)


def _ids(v) -> frozenset[int] | None:
    if v == "*":
        return None
    return frozenset([v] if isinstance(v, int) else v)


def link_spec(link: Link, seed: int) -> LinkSpec:
    return LinkSpec(default=core_params(link),
                    overrides=tuple(Override(src=_ids(p.src), dst=_ids(p.dst), params=core_params(link, p))
                                    for p in link.pairs),
                    seed=seed)

"""A scenario's ``link`` section turned into the link model's ``LinkSpec`` (link/model.py).

The default parameters come from the section; each pair's override from the section with the
pair's keys laid over it.  A pair's ``delay`` keys are laid over the link's one by one, and an
inherited key that no longer applies is dropped (a pair with ``jitter_ms: 0`` under a jittered link
has no distribution); a key the pair sets itself that does not apply is an error, as anywhere.  A
pair's ``loss`` replaces the link's whole.
"""

from __future__ import annotations

import math

import msgspec

from link.model import Delay as CoreDelay, LinkFault, LinkParams, LinkSpec, Loss as CoreLoss, Override
from swarm_emu.scenario.faultspec import LINK_FAULTS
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

__all__ = ["link_spec", "pair_delay", "core_params", "fault_steps", "fault_pairs", "link_faults"]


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


def link_spec(link: Link, seed: int, faults=(), ids=(), h_s: float = 1.0, run_s: float = 0.0) -> LinkSpec:
    """The link model's LinkSpec of a scenario's link section, its seed, and its link faults (over the
    swarm's ``ids``, on the step grid of ``h_s``)."""
    return LinkSpec(default=core_params(link),
                    overrides=tuple(Override(src=_ids(p.src), dst=_ids(p.dst), params=core_params(link, p))
                                    for p in link.pairs),
                    seed=seed, faults=tuple(link_faults(faults, list(ids), h_s, run_s)))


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
        out.append(LinkFault(kind, (k0 - 0.5) * h_s, (k1 - 0.5) * h_s, fault_pairs(f, ids),
                             loss=getattr(f, "loss", getattr(f, "probability", 1.0)),
                             extra_delay_ms=getattr(f, "extra_delay_ms", getattr(f, "gap_ms", 0.0))))
    return out

"""Link models: decide, per frame, whether and when a receiver gets it, and why.

Decided at the receiver (as EMANE does) from the sender's state carried in the
frame and the receiver's own state, so the decision is the same for every
transport, in the simulator and in a vehicle process (docs/architecture.md section 4).
Pure: numpy for random streams, nothing else.

For one frame of sender s to receiver r, sent at t (s), n bytes:

    modem      the sender's half-duplex modem sends one frame at a time at bit_rate_bps:
               start = max(t, busy_until), serialization = n*8/bit_rate; a frame that finds
               queue_frames frames already waiting is dropped: ``queue_full``
    range      ||p_s - p_r|| > range_m at transmit: ``out_of_range``
    loss       none | bernoulli(p) | gilbert-elliott(p, r, 1-h, 1-k, netem's gemodel) |
               range ramp (0 at loss_start_m rising linearly to loss_at_range at range_m): ``lost``
    delay      (start - t) + serialization + base + jitter + (distance / sound_speed if acoustic)
    arrival    re-checked when delivered: the receiver may have left range: ``out_of_range_at_arrival``

Random streams are per ordered pair, seeded from (seed, src, dst), and every
frame consumes the same five uniforms whatever happens to it, so a pair's
fate depends on nothing but its own frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, NamedTuple, cast

import numpy as np

from link.cells import Cells

__all__ = [
    "Delay",
    "Loss",
    "LinkParams",
    "Override",
    "LinkFault",
    "FAULT_KINDS",
    "LinkSpec",
    "Decision",
    "LinkReceiver",
    "in_range",
    "REASONS",
    "JITTER",
    "JITTER_DISTRIBUTIONS",
    "LOSS",
    "LOSS_MODELS",
    "jitter",
    "pair_stream",
    "Modem",
    "U_PER_FRAME",
    "DROP_FAULTS",
    "DECISION_DTYPE",
    "decision_rows",
]

REASONS = (
    "delivered",
    "out_of_range",
    "out_of_range_at_arrival",
    "lost",
    "queue_full",
    "blackout",
    "partition",
    "one_way",
    "loss_burst",
)
FAULT_KINDS = (
    "blackout",
    "partition",
    "one_way",
    "loss_burst",
    "delay_spike",
    "duplicate",
    "reorder",
)  # LinkFault kinds
DROP_FAULTS = ("blackout", "partition", "one_way")  # those that drop every frame they hit
U_PER_FRAME = 6  # uniforms consumed per frame: loss, GE transition, three for jitter, a loss burst
_BLOCK = 4096 // U_PER_FRAME * U_PER_FRAME

# Pareto (Lomax) with shape 3: mean 1/2, std sqrt(3)/2; standardised to mean 0, std 1.
_PARETO_A = 3.0
_PARETO_MEAN = 1.0 / (_PARETO_A - 1.0)
_PARETO_STD = math.sqrt(_PARETO_A / ((_PARETO_A - 1.0) ** 2 * (_PARETO_A - 2.0)))


def _normal(u1: float, u2: float) -> float:
    return math.sqrt(-2.0 * math.log(1.0 - u1)) * math.cos(2.0 * math.pi * u2)


def _pareto(u3: float) -> float:
    return ((1.0 - u3) ** (-1.0 / _PARETO_A) - 1.0 - _PARETO_MEAN) / _PARETO_STD


# jitter distributions: three uniforms in [0, 1) -> one standard sample (netem's names); uniform is on
# [-1, 1], the others have mean 0 and standard deviation 1 (paretonormal: netem's mix, 1/4 of the
# variance normal, 3/4 pareto)
JITTER: dict[str, Callable[[float, float, float], float]] = {
    "uniform": lambda u1, u2, u3: 2.0 * u1 - 1.0,
    "normal": lambda u1, u2, u3: _normal(u1, u2),
    "pareto": lambda u1, u2, u3: _pareto(u3),
    "paretonormal": lambda u1, u2, u3: 0.5 * _normal(u1, u2) + math.sqrt(0.75) * _pareto(u3),
}
JITTER_DISTRIBUTIONS = tuple(JITTER)


@dataclass(frozen=True)
class Delay:
    """base + jitter (a ``distribution`` of JITTER scaled by jitter_ms) + distance / sound_speed_mps
    when acoustic (ms, m/s).  ``distribution`` is required with jitter, ``sound_speed_mps`` when
    acoustic; the scenario's defaults are filled in by its schema, not here."""

    base_ms: float = 0.0
    jitter_ms: float = 0.0
    distribution: str | None = None
    sound_speed_mps: float | None = None  # None: not acoustic

    def __post_init__(self) -> None:
        if self.base_ms < 0 or self.jitter_ms < 0:
            raise ValueError("delay base_ms and jitter_ms must be >= 0")
        if self.jitter_ms > 0 and self.distribution not in JITTER:
            raise ValueError(f"jitter needs a distribution, one of {', '.join(JITTER)}; got {self.distribution!r}")
        if self.sound_speed_mps is not None and not self.sound_speed_mps > 0:
            raise ValueError("sound_speed_mps must be > 0")

    @property
    def acoustic(self) -> bool:
        return self.sound_speed_mps is not None


def _no_loss(loss: "Loss", pair: "_Pair", u_loss: float, u_ge: float, dist_m: float, range_m: float) -> bool:
    return False


# (a model's own parameters are never None: Loss checks that when it is made; cast says so to the type checker)
def _bernoulli(loss: "Loss", pair: "_Pair", u_loss: float, u_ge: float, dist_m: float, range_m: float) -> bool:
    return u_loss < cast(float, loss.p)


def _gilbert_elliott(loss: "Loss", pair: "_Pair", u_loss: float, u_ge: float, dist_m: float, range_m: float) -> bool:
    lost = u_loss < cast(float, loss.loss_bad if pair.bad else loss.loss_good)
    pair.bad = (u_ge >= cast(float, loss.r)) if pair.bad else (u_ge < cast(float, loss.p))  # (whatever the fate)
    return lost


def _range_ramp(loss: "Loss", pair: "_Pair", u_loss: float, u_ge: float, dist_m: float, range_m: float) -> bool:
    start, at_range = cast(float, loss.loss_start_m), cast(float, loss.loss_at_range)
    if dist_m <= start or dist_m > range_m:  # beyond range it is out_of_range, not lost
        return False
    return u_loss < at_range * (dist_m - start) / (range_m - start)


# loss models: (loss, pair state, two uniforms, distance, range) -> lost; and the parameters each needs
LOSS: dict[str, Callable[..., bool]] = {
    "none": _no_loss,
    "bernoulli": _bernoulli,
    "gilbert-elliott": _gilbert_elliott,
    "range": _range_ramp,
}
LOSS_MODELS = tuple(LOSS)
_LOSS_NEEDS = {
    "none": (),
    "bernoulli": ("p",),
    "gilbert-elliott": ("p", "r", "loss_bad", "loss_good"),
    "range": ("loss_start_m", "loss_at_range"),
}


@dataclass(frozen=True)
class Loss:
    """model none | bernoulli (p) | gilbert-elliott (p: good->bad, r: bad->good, loss_bad = 1-h,
    loss_good = 1-k) | range (loss_start_m .. range_m ramp up to loss_at_range).  A model's own
    parameters are required; the others must stay None."""

    model: str = "none"
    p: float | None = None
    r: float | None = None
    loss_bad: float | None = None
    loss_good: float | None = None
    loss_start_m: float | None = None
    loss_at_range: float | None = None

    def __post_init__(self) -> None:
        if self.model not in LOSS:
            raise ValueError(f"unknown loss model {self.model!r}; valid: {', '.join(LOSS)}")
        needs = _LOSS_NEEDS[self.model]
        for name in ("p", "r", "loss_bad", "loss_good", "loss_start_m", "loss_at_range"):
            v = getattr(self, name)
            if (v is None) == (name in needs):
                raise ValueError(
                    f"loss.{name} is {'required' if v is None else 'not a parameter'} of model {self.model!r}"
                )
            if v is not None and name != "loss_start_m" and not 0.0 <= v <= 1.0:
                raise ValueError(f"loss.{name} must be in [0, 1], got {v!r}")
        if self.loss_start_m is not None and self.loss_start_m < 0:
            raise ValueError("loss.loss_start_m must be >= 0")

    @property
    def stationary_loss(self) -> float:
        """Long-run loss rate (Gilbert-Elliott: pi_bad (1-h) + pi_good (1-k))."""
        if self.model == "bernoulli":
            return cast(float, self.p)
        if self.model == "gilbert-elliott":
            p, r = cast(float, self.p), cast(float, self.r)
            bad, good = cast(float, self.loss_bad), cast(float, self.loss_good)
            if p + r == 0:
                return good
            pi_bad = p / (p + r)
            return pi_bad * bad + (1 - pi_bad) * good
        return 0.0


@dataclass(frozen=True)
class LinkParams:
    """One directed pair's link: range (m), delay, loss, and a half-duplex modem (bit_rate_bps with
    queue_frames waiting, both or neither).  LinkParams() is a perfect link of unlimited range."""

    range_m: float = math.inf
    delay: Delay = field(default_factory=Delay)
    loss: Loss = field(default_factory=Loss)
    bit_rate_bps: float | None = None  # None: no modem, frames take no air time
    queue_frames: int | None = None

    def __post_init__(self) -> None:
        if not self.range_m > 0:
            raise ValueError(f"LinkParams.range_m must be > 0, got {self.range_m!r}")
        if (self.bit_rate_bps is None) != (self.queue_frames is None):
            raise ValueError("a modem needs both bit_rate_bps and queue_frames")
        if self.bit_rate_bps is not None and not self.bit_rate_bps > 0:
            raise ValueError("bit_rate_bps must be > 0")
        if self.queue_frames is not None and self.queue_frames < 0:
            raise ValueError("queue_frames must be >= 0")
        if self.loss.model == "range" and not (
            math.isfinite(self.range_m) and cast(float, self.loss.loss_start_m) < self.range_m
        ):
            raise ValueError("the range loss ramp needs a finite range_m above loss_start_m")

    @property
    def ideal(self) -> bool:
        """Frames arrive at once and are never lost: no delay, no loss, no modem.  Range is not part of
        it: the ideal fast path applies every pair's own range_m (``LinkSpec.edge_ranges``)."""
        d = self.delay
        return (
            d.base_ms == 0
            and d.jitter_ms == 0
            and not d.acoustic
            and self.bit_rate_bps is None
            and self.loss.model == "none"
        )


@dataclass(frozen=True)
class Override:
    """Parameters for frames from ``src`` to ``dst`` (None: any vehicle).  Directed: i->j may differ from j->i."""

    src: frozenset[int] | None
    dst: frozenset[int] | None
    params: LinkParams

    def matches(self, src: int, dst: int) -> bool:
        return (self.src is None or src in self.src) and (self.dst is None or dst in self.dst)


@dataclass(frozen=True)
class LinkFault:
    """A fault of the link for frames *sent* in [t0_s, t1_s) on the directed pairs (src, dst) it names,
    decided at the receiver like every other fate: blackout, partition and one_way drop them (their
    kind is the reason), loss_burst drops each with probability ``loss`` (reason loss_burst),
    delay_spike adds ``extra_delay_ms`` to those delivered, reorder holds each back by ``extra_delay_ms``
    with probability ``loss`` (the frames after it overtake it), and duplicate delivers each, with
    probability ``loss``, a second time ``extra_delay_ms`` after the first (``LinkReceiver.copy_s``)."""

    kind: str
    t0_s: float
    t1_s: float
    pairs: frozenset[tuple[int, int]]
    loss: float = 1.0
    extra_delay_ms: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"LinkFault.kind must be one of {FAULT_KINDS}, got {self.kind!r}")
        if not self.t1_s > self.t0_s:
            raise ValueError("a link fault ends after it starts")

    def hits(self, src: int, dst: int, t_s: float) -> bool:
        return self.t0_s <= t_s < self.t1_s and (src, dst) in self.pairs


@dataclass(frozen=True)
class LinkSpec:
    """The whole swarm's link: default parameters, directed overrides (the last match wins), the seed,
    scheduled faults, and range-limited delivery (``cells``: a receiver decides only frames from senders
    in the cells near it, link.cells)."""

    default: LinkParams = field(default_factory=LinkParams)
    overrides: tuple[Override, ...] = ()
    seed: int = 0
    faults: tuple[LinkFault, ...] = ()
    cells: Cells | None = None

    def params(self, src: int, dst: int) -> LinkParams:
        for o in reversed(self.overrides):
            if o.matches(src, dst):
                return o.params
        return self.default

    @property
    def ideal(self) -> bool:
        """Every pair's parameters are ideal (``LinkParams.ideal``; ranges may differ per pair), and the
        only faults are those that drop frames whole (blackout, partition, one_way: the ideal fast path
        drops them too, ``drop_faults``); a loss burst or a delay spike needs the link model."""
        return (
            self.default.ideal
            and all(o.params.ideal for o in self.overrides)
            and all(f.kind in DROP_FAULTS for f in self.faults)
        )

    def drop_faults(self, dst: int) -> list["LinkFault"]:
        """The faults that drop whole some frames to ``dst``."""
        return [f for f in self.faults if f.kind in DROP_FAULTS and any(d == dst for _, d in f.pairs)]

    @property
    def max_range_m(self) -> float:
        """The longest range of any pair (m): beyond it no frame is ever delivered."""
        return max([self.default.range_m] + [o.params.range_m for o in self.overrides])

    def edge_ranges(self, src_ids, dst_ids) -> np.ndarray:
        """range_m (m) of each directed edge src_ids[e] -> dst_ids[e], every override applied (the last
        match wins, as in ``params``); vectorised over the edges."""
        src, dst = np.asarray(src_ids), np.asarray(dst_ids)
        out = np.full(src.shape, self.default.range_m, dtype=float)
        for o in self.overrides:
            hit = np.ones(src.shape, dtype=bool)
            if o.src is not None:
                hit &= np.isin(src, list(o.src))
            if o.dst is not None:
                hit &= np.isin(dst, list(o.dst))
            out[hit] = o.params.range_m
        return out

    def ranges_to(self, dst: int, ids) -> np.ndarray:
        """(N,) range_m (m) of frames from each of ids to ``dst`` (inf for dst itself)."""
        ids = np.asarray(ids)
        out = self.edge_ranges(ids, np.full(ids.shape, dst))
        out[ids == dst] = math.inf
        return out


class Decision(NamedTuple):  # one per frame and receiver: a NamedTuple is cheap to build
    """The fate of one frame at one receiver: delivered or dropped, the reason (one of REASONS), the
    modelled delay (s, NaN when dropped) and the distance at transmit (m)."""

    src: int
    dst: int
    seq: int
    t_send_s: float
    nbytes: int
    delivered: bool
    reason: str
    delay_s: float  # modelled; NaN when dropped
    distance_m: float


# One link decision as a fixed-size binary record (33 bytes; a run folder's link_decisions.npy holds them):
# the frame's sample time (s), its modelled delay (s; NaN when dropped), the distance at transmit (m), the
# pair, the frame's MAVLink seq and length, and its fate, an index into REASONS.  A frame the model
# delivered but whose receiver had left range by its arrival has a second record, reason
# out_of_range_at_arrival (its arrival time is t_send_s + delay_s).
DECISION_DTYPE = np.dtype(
    [
        ("t_send_s", "<f8"),
        ("delay_s", "<f8"),
        ("distance_m", "<f8"),
        ("src", "<u2"),
        ("dst", "<u2"),
        ("seq", "<u2"),
        ("nbytes", "<u2"),
        ("reason", "u1"),
    ]
)


def decision_rows(decided, arrival_drops=()) -> np.ndarray:
    """Decisions (and arrival drops, as their second records) as DECISION_DTYPE rows."""
    rows = [
        (d.t_send_s, d.delay_s, d.distance_m, d.src, d.dst, d.seq, d.nbytes, REASONS.index(d.reason)) for d in decided
    ]
    at = REASONS.index("out_of_range_at_arrival")
    rows += [(d.t_send_s, d.delay_s, d.distance_m, d.src, d.dst, d.seq, d.nbytes, at) for d in arrival_drops]
    return np.array(rows, dtype=DECISION_DTYPE)


def in_range(p_sender: np.ndarray, p_receiver: np.ndarray, range_m: float) -> np.ndarray:
    """||p_sender - p_receiver|| <= range_m, elementwise over (..., 3)."""
    d = np.asarray(p_sender, dtype=float) - np.asarray(p_receiver, dtype=float)
    return (d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]) <= range_m * range_m


def jitter(u1: float, u2: float, u3: float, jitter_ms: float, distribution: str | None) -> float:
    """One jitter sample (ms) from three uniforms in [0, 1): JITTER[distribution] scaled by jitter_ms."""
    if jitter_ms == 0.0:
        return 0.0
    return JITTER[cast(str, distribution)](u1, u2, u3) * jitter_ms  # (Delay: a distribution with any jitter)


def pair_stream(seed: int, src: int, dst: int) -> np.random.Generator:
    """The random stream of the ordered pair src -> dst: U_PER_FRAME uniforms (``random()``) per frame."""
    return np.random.default_rng([seed, 0x11C, src, dst])


class _Pair:
    """Random stream and Gilbert-Elliott state of one ordered pair."""

    __slots__ = ("rng", "buf", "pos", "bad")

    def __init__(self, seed: int, src: int, dst: int):
        self.rng = pair_stream(seed, src, dst)
        self.buf = self.rng.random(_BLOCK).tolist()
        self.pos = 0
        self.bad = False

    def uniforms(self) -> list[float]:
        if self.pos >= _BLOCK:
            self.buf = self.rng.random(_BLOCK).tolist()
            self.pos = 0
        u = self.buf[self.pos : self.pos + U_PER_FRAME]
        self.pos += U_PER_FRAME
        return u


class Modem:
    """A sender's modem as a receiver replays it: transmissions in order, one at a time."""

    __slots__ = ("ends",)

    def __init__(self) -> None:
        self.ends: list[float] = []  # end times of transmissions not finished yet (ascending)

    def transmit(self, t: float, airtime_s: float, queue_frames: int) -> float | None:
        """End time of this frame's transmission, or None when the queue is full."""
        ends = self.ends
        while ends and ends[0] <= t:
            ends.pop(0)
        waiting = max(0, len(ends) - 1)  # the first is on the air, the rest wait
        if ends and waiting >= queue_frames:
            return None
        start = ends[-1] if ends else t
        ends.append(start + airtime_s)
        return start + airtime_s


class LinkReceiver:
    """The link model as seen by one receiver ``dst``: one random stream per sender, each sender's modem."""

    def __init__(self, spec: LinkSpec, dst: int):
        self.spec, self.dst = spec, dst
        self.copy_s: float | None = None  # a duplicate fault: the last frame decided comes again this much later
        self._pairs: dict[int, _Pair] = {}
        self._modems: dict[int, Modem] = {}

    def decide(self, src: int, seq: int, t_send_s: float, nbytes: int, p_src, p_dst) -> Decision:
        """Fate of one frame from ``src`` sent at t_send_s, decided with both positions at transmit (m)."""
        prm = self.spec.params(src, self.dst)
        pair = self._pairs.get(src)
        if pair is None:
            pair = self._pairs[src] = _Pair(self.spec.seed, src, self.dst)
        u_loss, u_ge, u1, u2, u3, u_fault = pair.uniforms()
        dx, dy, dz = p_src[0] - p_dst[0], p_src[1] - p_dst[1], p_src[2] - p_dst[2]
        d2 = dx * dx + dy * dy + dz * dz  # compared squared, as in_range does, so both agree at the boundary
        dist = math.sqrt(d2)
        serial = 0.0
        if prm.bit_rate_bps is not None:
            modem = self._modems.get(src)
            if modem is None:
                modem = self._modems[src] = Modem()
            end = modem.transmit(t_send_s, nbytes * 8.0 / prm.bit_rate_bps, cast(int, prm.queue_frames))
            if end is None:
                return Decision(src, self.dst, seq, t_send_s, nbytes, False, "queue_full", math.nan, dist)
            serial = end - t_send_s
        loss = prm.loss
        lost: bool | str = LOSS[loss.model](loss, pair, u_loss, u_ge, dist, prm.range_m)  # (or a fault's kind)
        spike_ms = 0.0
        self.copy_s = None
        for f in self.spec.faults:  # (a few at most: scheduled by hand); a drop fault is the fate, in range or not
            if f.hits(src, self.dst, t_send_s):
                if f.kind in DROP_FAULTS:
                    return Decision(src, self.dst, seq, t_send_s, nbytes, False, f.kind, math.nan, dist)
                if f.kind == "delay_spike":
                    spike_ms += f.extra_delay_ms
                elif f.kind == "loss_burst":
                    if not lost and u_fault < f.loss:
                        lost = f.kind
                elif (u_fault * 4096.0) % 1.0 < f.loss:  # reorder, duplicate (the uniform's low bits: their own)
                    if f.kind == "reorder":
                        spike_ms += f.extra_delay_ms
                    else:
                        self.copy_s = f.extra_delay_ms * 1e-3
        if d2 > prm.range_m * prm.range_m:
            return Decision(src, self.dst, seq, t_send_s, nbytes, False, "out_of_range", math.nan, dist)
        if lost:
            return Decision(
                src, self.dst, seq, t_send_s, nbytes, False, lost if isinstance(lost, str) else "lost", math.nan, dist
            )
        d = prm.delay
        delay = serial + (d.base_ms + spike_ms + jitter(u1, u2, u3, d.jitter_ms, d.distribution)) * 1e-3
        if d.sound_speed_mps is not None:  # acoustic
            delay += dist / d.sound_speed_mps
        delay = max(delay, serial)  # jitter never makes a frame arrive before it was on the air
        return Decision(src, self.dst, seq, t_send_s, nbytes, True, "delivered", delay, dist)

    def still_in_range(self, d: Decision, p_src, p_dst_now) -> bool:
        """The arrival check: the sender's position at transmit against the receiver's at delivery."""
        return bool(
            in_range(np.asarray(p_src, float), np.asarray(p_dst_now, float), self.spec.params(d.src, self.dst).range_m)
        )

"""Scenarios: frozen, validated descriptions of a run (describe first, realise second).

``load_scenario(path)`` reads YAML strictly (``yamlsrc``), checks every key
(``schema``) and returns a ``Scenario``; ``scenario_to_dict`` writes it back
with every default filled in, so the run folder's ``scenario.yaml`` reruns
the same run.  Initial states are drawn here, from the seed, so the
simulator and every vehicle process start from the same numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from link.model import JITTER_DISTRIBUTIONS, LOSS_MODELS, Delay, LinkParams, LinkSpec, Loss, Override
from link.names import NAME_RE
from swarm_emu.errors import ScenarioError
from swarm_emu.schema import REQUIRED, Section, Source, vector
from swarm_emu.yamlsrc import load_yaml
from vehicle.consensus import Gains
from vehicle.dynamics import Limits
from vehicle.formation import SHAPES, offsets

__all__ = ["Scenario", "load_scenario", "parse_scenario", "scenario_to_dict", "initial_states", "TRANSPORTS", "CLOCKS"]

TRANSPORTS = ("zenoh",)
CLOCKS = ("realtime", "lockstep")
MAX_VEHICLES = 100_000  # the in-process simulator's bound; `up` allows MAVLink sysids 1..250 only
MAX_MAVLINK_VEHICLES = 250  # sysids 251..255 are left to ground stations and tools


@dataclass(frozen=True)
class InitialBox:
    """Positions uniform in box_m (NED, m), speed_mps in a random direction, attitudes uniform in +-attitude_deg."""

    box_m: tuple[tuple[float, float, float], tuple[float, float, float]]
    speed_mps: float = 1.0
    attitude_deg: float = 0.0
    rate_dps: float = 0.0


@dataclass(frozen=True)
class InitialStates:
    """Explicit initial states, one per vehicle: position (m), attitude (deg), velocity (m/s), Euler rates (deg/s)."""

    position_m: tuple[tuple[float, float, float], ...]
    attitude_deg: tuple[tuple[float, float, float], ...]
    velocity_mps: tuple[tuple[float, float, float], ...]
    rate_dps: tuple[tuple[float, float, float], ...]


@dataclass(frozen=True)
class Formation:
    shape: str | None
    unit_m: float
    offsets_m: tuple[tuple[float, float, float], ...]


@dataclass(frozen=True)
class LimitsCfg:
    max_speed_mps: float | None = None
    max_rate_dps: float | None = None
    max_accel_mps2: float | None = None
    max_pitch_deg: float = 80.0

    def to_limits(self) -> Limits:
        inf = math.inf
        return Limits(
            max_speed_mps=self.max_speed_mps or inf,
            max_rate_rad_s=math.radians(self.max_rate_dps) if self.max_rate_dps else inf,
            max_accel_mps2=self.max_accel_mps2 or inf,
            max_pitch_rad=math.radians(self.max_pitch_deg),
        )


@dataclass(frozen=True)
class Convergence:
    """'Converged' means staying below these from some time to the end (above the chatter floor)."""

    position_tol_m: float = 0.05
    velocity_tol_mps: float = 0.1
    attitude_tol_deg: float = 0.5


@dataclass(frozen=True)
class Expect:
    converged_within_s: float | None = None
    formation_error_m: float | None = None
    min_separation_m: float | None = None
    connected_fraction: float | None = None


@dataclass(frozen=True)
class Scenario:
    name: str
    duration_s: float
    rate_hz: float
    count: int
    initial: InitialBox | InitialStates
    formation: Formation
    description: str = ""
    seed: int = 0
    gains: Gains = field(default_factory=Gains)
    limits: LimitsCfg = field(default_factory=LimitsCfg)
    link: LinkSpec = field(default_factory=LinkSpec)
    tx_rate_hz: float | None = None  # None: a state frame every step
    stale_after_s: float | None = None  # None: see stale_s()
    transport: str = "zenoh"
    clock: str = "realtime"
    convergence: Convergence = field(default_factory=Convergence)
    expect: Expect = field(default_factory=Expect)
    record_hz: float | None = None
    source: str = "<memory>"

    @property
    def h_s(self) -> float:
        """The control/integration step (s)."""
        return 1.0 / self.rate_hz

    @property
    def steps(self) -> int:
        return int(round(self.duration_s * self.rate_hz))

    @property
    def record_every(self) -> int:
        """Record one sample every this many steps."""
        if self.record_hz is None:
            return 1
        return max(1, int(round(self.rate_hz / self.record_hz)))

    def stale_s(self, clock: str | None = None) -> float:
        """How old (sim time) a neighbour's state may be and still be used.

        Unset: over an ideal link in lockstep (and in ``sim``) only this step's states count, which is
        the paper's N_i(t); in real time three transmit periods; over any other link the larger of
        1 s and three transmit periods.
        """
        if self.stale_after_s is not None:
            return self.stale_after_s
        period = self.tx_every * self.h_s
        if self.link.ideal and self.tx_every == 1:
            return 0.0 if (clock or self.clock) == "lockstep" or clock == "sim" else 3 * period
        return max(1.0, 3 * period)

    @property
    def tx_every(self) -> int:
        """A state frame every this many steps."""
        return 1 if self.tx_rate_hz is None else max(1, int(round(self.rate_hz / self.tx_rate_hz)))

    @property
    def offsets(self) -> np.ndarray:
        return np.array(self.formation.offsets_m, dtype=float)

    def with_(self, **kw) -> "Scenario":
        if "seed" in kw and "link" not in kw:  # the link's random streams follow the scenario seed
            kw["link"] = replace(self.link, seed=kw["seed"])
        return replace(self, **kw)


_TOP = ("name", "description", "seed", "duration_s", "rate_hz", "vehicles", "formation", "control", "limits",
        "link", "transport", "clock", "faults", "expect", "convergence", "record")


def load_scenario(path: str | Path) -> Scenario:
    """Read, validate and resolve a scenario file; ScenarioError on any bad input."""
    value, lines = load_yaml(path)
    return parse_scenario(value, Source(str(path), lines))


def parse_scenario(value: Any, src: Source | None = None) -> Scenario:
    """Build a Scenario from plain data (as YAML gives it)."""
    src = src or Source("<memory>")
    top = Section(src, (), value, _TOP)
    name = top.string("name")
    if not NAME_RE.match(name):
        raise src.bad(("name",), name, "is not a valid run name", valid="1-64 characters of A-Z a-z 0-9 _ -")
    rate_hz = top.number("rate_hz", 50.0, lo=0, lo_open=True, hi=1000)
    duration_s = top.number("duration_s", lo=0, lo_open=True, hi=1e6)
    if duration_s * rate_hz < 1:
        raise src.bad(("duration_s",), duration_s, f"is shorter than one step at rate_hz {rate_hz:g}")
    veh = top.section("vehicles", ("count", "initial"))
    count = veh.number("count", integer=True, lo=1, hi=MAX_VEHICLES)
    initial = _initial(src, veh, count)
    formation = _formation(src, top.section("formation", ("shape", "unit_m", "offsets_m")), count)
    ctl = top.section("control", ("a", "b", "chi_x", "chi_v"))
    gains = Gains(a=ctl.number("a", 1.0, lo=0, lo_open=True, hi=100),
                  b=ctl.number("b", 1.0, lo=0, lo_open=True, hi=100),
                  chi_x=ctl.number("chi_x", 0.3, lo=0, hi=1, lo_open=True, hi_open=True),
                  chi_v=ctl.number("chi_v", 0.3, lo=0, hi=1, lo_open=True, hi_open=True))
    lim = top.section("limits", ("max_speed_mps", "max_rate_dps", "max_accel_mps2", "max_pitch_deg"))
    limits = LimitsCfg(
        max_speed_mps=lim.number("max_speed_mps", None, lo=0, lo_open=True, allow_none=True),
        max_rate_dps=lim.number("max_rate_dps", None, lo=0, lo_open=True, allow_none=True),
        max_accel_mps2=lim.number("max_accel_mps2", None, lo=0, lo_open=True, allow_none=True),
        max_pitch_deg=lim.number("max_pitch_deg", 80.0, lo=0, lo_open=True, hi=89.0),
    )
    seed = top.number("seed", 0, integer=True, lo=0, hi=2**63 - 1)
    link, tx_rate_hz, stale_after_s = _link(src, top.section("link", _LINK_KEYS + ("pairs", "tx_rate_hz", "stale_after_s")),
                                            seed, count)
    if tx_rate_hz is not None and tx_rate_hz > rate_hz:
        raise src.bad(("link", "tx_rate_hz"), tx_rate_hz, f"must be <= rate_hz ({rate_hz:g}): a vehicle sends at most once a step")
    faults = top.raw("faults", [])
    if faults not in ([], None):
        raise src.bad(("faults",), faults, "scheduled faults are not supported by this version yet; use faults: []")
    conv = top.section("convergence", ("position_tol_m", "velocity_tol_mps", "attitude_tol_deg"))
    convergence = Convergence(
        position_tol_m=conv.number("position_tol_m", 0.05, lo=0, lo_open=True),
        velocity_tol_mps=conv.number("velocity_tol_mps", 0.1, lo=0, lo_open=True),
        attitude_tol_deg=conv.number("attitude_tol_deg", 0.5, lo=0, lo_open=True),
    )
    ex = top.section("expect", ("converged_within_s", "formation_error_m", "min_separation_m", "connected_fraction"))
    expect = Expect(
        converged_within_s=ex.number("converged_within_s", None, lo=0, allow_none=True),
        formation_error_m=ex.number("formation_error_m", None, lo=0, lo_open=True, allow_none=True),
        min_separation_m=ex.number("min_separation_m", None, lo=0, allow_none=True),
        connected_fraction=ex.number("connected_fraction", None, lo=0, hi=1, allow_none=True),
    )
    rec = top.section("record", ("rate_hz",))
    record_hz = rec.number("rate_hz", None, lo=0, lo_open=True, hi=rate_hz, allow_none=True)
    return Scenario(
        name=name, description=top.string("description", ""), seed=seed, tx_rate_hz=tx_rate_hz, stale_after_s=stale_after_s,
        duration_s=duration_s, rate_hz=rate_hz, count=count, initial=initial, formation=formation, gains=gains,
        limits=limits, link=link, transport=top.string("transport", "zenoh", choices=TRANSPORTS),
        clock=top.string("clock", "realtime", choices=CLOCKS), convergence=convergence, expect=expect,
        record_hz=record_hz, source=src.file,
    )


def _initial(src: Source, veh: Section, count: int) -> InitialBox | InitialStates:
    p = veh.path + ("initial",)
    raw = veh.raw("initial", REQUIRED)
    if isinstance(raw, list):
        if len(raw) != count:
            raise src.bad(p, f"{len(raw)} states", f"must list exactly vehicles.count = {count} states")
        pos, att, vel, rate = [], [], [], []
        for i, item in enumerate(raw):
            s = Section(src, p + (i,), item, ("position_m", "attitude_deg", "velocity_mps", "rate_dps"))
            pos.append(vector(src, p + (i, "position_m"), s.raw("position_m")))
            att.append(vector(src, p + (i, "attitude_deg"), s.raw("attitude_deg", [0, 0, 0])))
            vel.append(vector(src, p + (i, "velocity_mps"), s.raw("velocity_mps", [0, 0, 0])))
            rate.append(vector(src, p + (i, "rate_dps"), s.raw("rate_dps", [0, 0, 0])))
            if abs(att[-1][1]) >= 89:
                raise src.bad(p + (i, "attitude_deg", 1), att[-1][1], "pitch must be inside (-89, 89) deg")
        return InitialStates(tuple(pos), tuple(att), tuple(vel), tuple(rate))
    s = Section(src, p, raw, ("box_m", "speed_mps", "attitude_deg", "rate_dps"))
    box = s.raw("box_m")
    if not isinstance(box, list) or len(box) != 2:
        raise src.bad(p + ("box_m",), box, "must be [[x_min, y_min, z_min], [x_max, y_max, z_max]] (m)")
    lo, hi = vector(src, p + ("box_m", 0), box[0]), vector(src, p + ("box_m", 1), box[1])
    if any(a > b for a, b in zip(lo, hi)):
        raise src.bad(p + ("box_m",), box, "the first corner must be <= the second on every axis")
    return InitialBox(box_m=(lo, hi), speed_mps=s.number("speed_mps", 1.0, lo=0),
                      attitude_deg=s.number("attitude_deg", 0.0, lo=0, hi=80),
                      rate_dps=s.number("rate_dps", 0.0, lo=0))


def _formation(src: Source, f: Section, count: int) -> Formation:
    if f.has("shape") and f.has("offsets_m"):
        raise src.error(f.path, "give either shape or offsets_m, not both")
    if f.has("offsets_m"):
        raw = f.raw("offsets_m")
        if not isinstance(raw, list) or len(raw) != count:
            raise src.bad(f.path + ("offsets_m",), raw, f"must be a list of vehicles.count = {count} [x, y, z] offsets (m)")
        offs = tuple(vector(src, f.path + ("offsets_m", i), r) for i, r in enumerate(raw))
        return Formation(shape=None, unit_m=f.number("unit_m", 1.0, lo=0, lo_open=True), offsets_m=offs)
    shape = f.string("shape", REQUIRED, choices=sorted(SHAPES))
    unit_m = f.number("unit_m", 10.0, lo=0, lo_open=True)
    try:
        h = offsets(shape, count, unit_m)
    except ValueError as e:
        raise src.bad(f.path + ("shape",), shape, str(e)) from None
    return Formation(shape=shape, unit_m=unit_m, offsets_m=tuple(tuple(float(x) for x in r) for r in h))


_LINK_KEYS = ("range_m", "delay", "loss", "bit_rate_bps", "queue_frames")
_DELAY_KEYS = ("base_ms", "jitter_ms", "distribution", "acoustic", "sound_speed_mps")
_LOSS_KEYS = ("model", "p", "r", "loss_bad", "loss_good", "loss_start_m", "loss_at_range")


def _link_params(src: Source, s: Section, base: LinkParams) -> LinkParams:
    """LinkParams from the keys present in ``s``, the rest from ``base``."""
    range_m = s.number("range_m", base.range_m, lo=0, lo_open=True, allow_inf=True)
    d = s.section("delay", _DELAY_KEYS)
    b = base.delay
    delay = Delay(base_ms=d.number("base_ms", b.base_ms, lo=0, hi=3.6e6),
                  jitter_ms=d.number("jitter_ms", b.jitter_ms, lo=0, hi=3.6e6),
                  distribution=d.string("distribution", b.distribution, choices=JITTER_DISTRIBUTIONS),
                  acoustic=d.boolean("acoustic", b.acoustic),
                  sound_speed_mps=d.number("sound_speed_mps", b.sound_speed_mps, lo=0, lo_open=True))
    lo = s.section("loss", _LOSS_KEYS)
    bl = base.loss
    model = lo.string("model", bl.model, choices=LOSS_MODELS)
    needs = {"bernoulli": ("p",), "gilbert-elliott": ("p", "r"), "range": ("loss_start_m",)}.get(model, ())
    for key in needs:
        if not lo.has(key) and model != bl.model:
            raise src.error(lo.path + (key,), f"is required by loss model {model!r}")
    prob = {"lo": 0.0, "hi": 1.0}
    loss = Loss(model=model, p=lo.number("p", bl.p, **prob), r=lo.number("r", bl.r, **prob),
                loss_bad=lo.number("loss_bad", bl.loss_bad, **prob), loss_good=lo.number("loss_good", bl.loss_good, **prob),
                loss_start_m=lo.number("loss_start_m", bl.loss_start_m, lo=0),
                loss_at_range=lo.number("loss_at_range", bl.loss_at_range, **prob))
    bit_rate = s.number("bit_rate_bps", base.bit_rate_bps, lo=0, lo_open=True, allow_none=True)
    queue = s.number("queue_frames", base.queue_frames, integer=True, lo=0, hi=100000)
    try:
        return LinkParams(range_m=range_m, delay=delay, loss=loss, bit_rate_bps=bit_rate, queue_frames=queue)
    except ValueError as e:
        raise src.bad(s.path, s.value, str(e)) from None


def _ids(src: Source, p: tuple, v: Any, count: int) -> frozenset[int] | None:
    if v == "*" or v is None:
        return None
    items = v if isinstance(v, list) else [v]
    out = set()
    for i, x in enumerate(items):
        if isinstance(x, bool) or not isinstance(x, int) or not 1 <= x <= count:
            raise src.bad(p + ((i,) if isinstance(v, list) else ()), x,
                          "is not a vehicle id", valid=f"1..{count}, a list of them, or '*'")
        out.add(x)
    return frozenset(out)


def _link(src: Source, s: Section, seed: int, count: int) -> tuple[LinkSpec, float | None, float]:
    default = _link_params(src, s, LinkParams())
    overrides = []
    pairs = s.raw("pairs", [])
    if not isinstance(pairs, list):
        raise src.bad(s.path + ("pairs",), pairs, "must be a list of {src, dst, ...overrides}")
    for i, item in enumerate(pairs):
        ps = Section(src, s.path + ("pairs", i), item, ("src", "dst") + _LINK_KEYS)
        overrides.append(Override(src=_ids(src, ps.path + ("src",), ps.raw("src", "*"), count),
                                  dst=_ids(src, ps.path + ("dst",), ps.raw("dst", "*"), count),
                                  params=_link_params(src, ps, default)))
    tx_rate = s.number("tx_rate_hz", None, lo=0, lo_open=True, allow_none=True)
    stale = s.number("stale_after_s", None, lo=0, allow_none=True)
    return LinkSpec(default=default, overrides=tuple(overrides), seed=seed), tx_rate, stale


def link_to_dict(p: LinkParams) -> dict[str, Any]:
    d, lo = p.delay, p.loss
    return {"range_m": p.range_m,
            "delay": {"base_ms": d.base_ms, "jitter_ms": d.jitter_ms, "distribution": d.distribution,
                      "acoustic": d.acoustic, "sound_speed_mps": d.sound_speed_mps},
            "loss": {"model": lo.model, "p": lo.p, "r": lo.r, "loss_bad": lo.loss_bad, "loss_good": lo.loss_good,
                     "loss_start_m": lo.loss_start_m, "loss_at_range": lo.loss_at_range},
            "bit_rate_bps": p.bit_rate_bps, "queue_frames": p.queue_frames}


def initial_states(sc: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """(eta0, eta_dot0), each (N, 6), from the scenario; the box draws from the seed.

    A box draw is repeated (same seed stream) until the graph at the default link.range_m is
    connected, up to 1000 draws; ScenarioError if it never is.
    """
    n = sc.count
    ini = sc.initial
    if isinstance(ini, InitialStates):
        eta = np.column_stack([np.array(ini.position_m), np.radians(np.array(ini.attitude_deg))])
        eta_dot = np.column_stack([np.array(ini.velocity_mps), np.radians(np.array(ini.rate_dps))])
        return eta, eta_dot
    from swarm_emu.topology import range_edges, weak_components  # compiled kernels: not for validate

    # Connected at the default range, overrides left out: they state the experiment (a vehicle cut
    # off on purpose), not the deployment, and a run with and without them starts from the same draw.
    nominal = replace(sc.link, overrides=())
    rng = np.random.default_rng([sc.seed, 0x1A17])
    lo, hi = np.array(ini.box_m[0]), np.array(ini.box_m[1])
    for _ in range(1000):
        pos = rng.uniform(lo, hi, size=(n, 3))
        if weak_components(n, *range_edges(pos, nominal, range(1, n + 1))) == 1:
            break
    else:
        raise ScenarioError(sc.source, ("vehicles", "initial", "box_m"),
                            f"1000 draws of {n} vehicles in this box never gave a connected graph at link.range_m "
                            f"{sc.link.default.range_m:g}; shrink the box or raise the range", value=[lo.tolist(), hi.tolist()], has_value=True)
    att = np.radians(ini.attitude_deg) * rng.uniform(-1, 1, size=(n, 3))
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    vel = ini.speed_mps * direction
    rate = np.radians(ini.rate_dps) * rng.uniform(-1, 1, size=(n, 3))
    return np.column_stack([pos, att]), np.column_stack([vel, rate])


def _ids_out(ids: frozenset[int] | None) -> Any:
    return "*" if ids is None else sorted(ids)


def scenario_to_dict(sc: Scenario) -> dict[str, Any]:
    """The scenario with every default filled in, in the YAML layout; parse_scenario(it) == sc."""
    ini = sc.initial
    if isinstance(ini, InitialBox):
        initial: Any = {"box_m": [list(ini.box_m[0]), list(ini.box_m[1])], "speed_mps": ini.speed_mps,
                        "attitude_deg": ini.attitude_deg, "rate_dps": ini.rate_dps}
    else:
        initial = [{"position_m": list(p), "attitude_deg": list(a), "velocity_mps": list(v), "rate_dps": list(r)}
                   for p, a, v, r in zip(ini.position_m, ini.attitude_deg, ini.velocity_mps, ini.rate_dps)]
    formation: dict[str, Any] = ({"offsets_m": [list(o) for o in sc.formation.offsets_m], "unit_m": sc.formation.unit_m}
                                 if sc.formation.shape is None else {"shape": sc.formation.shape, "unit_m": sc.formation.unit_m})
    lim = sc.limits
    out: dict[str, Any] = {
        "name": sc.name, "description": sc.description, "seed": sc.seed, "duration_s": sc.duration_s,
        "rate_hz": sc.rate_hz, "vehicles": {"count": sc.count, "initial": initial}, "formation": formation,
        "control": {"a": sc.gains.a, "b": sc.gains.b, "chi_x": sc.gains.chi_x, "chi_v": sc.gains.chi_v},
        "limits": {"max_speed_mps": lim.max_speed_mps, "max_rate_dps": lim.max_rate_dps,
                   "max_accel_mps2": lim.max_accel_mps2, "max_pitch_deg": lim.max_pitch_deg},
        "link": {**link_to_dict(sc.link.default), "tx_rate_hz": sc.tx_rate_hz, "stale_after_s": sc.stale_after_s,
                 "pairs": [{"src": _ids_out(o.src), "dst": _ids_out(o.dst), **link_to_dict(o.params)}
                           for o in sc.link.overrides]},
        "transport": sc.transport, "clock": sc.clock, "faults": [],
        "convergence": {"position_tol_m": sc.convergence.position_tol_m,
                        "velocity_tol_mps": sc.convergence.velocity_tol_mps,
                        "attitude_tol_deg": sc.convergence.attitude_tol_deg},
        "expect": {k: getattr(sc.expect, k) for k in ("converged_within_s", "formation_error_m", "min_separation_m",
                                                       "connected_fraction")},
        "record": {"rate_hz": sc.record_hz},
    }
    return out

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

from link.model import LinkParams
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
    link: LinkParams = field(default_factory=LinkParams)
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

    @property
    def offsets(self) -> np.ndarray:
        return np.array(self.formation.offsets_m, dtype=float)

    def with_(self, **kw) -> "Scenario":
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
    link = _link(src, top.section("link", ("range_m", "delay", "loss")))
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
        name=name, description=top.string("description", ""), seed=top.number("seed", 0, integer=True, lo=0, hi=2**63 - 1),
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


def _link(src: Source, s: Section) -> LinkParams:
    range_m = s.number("range_m", math.inf, lo=0, lo_open=True, allow_inf=True)
    d = s.section("delay", ("base_ms", "jitter_ms", "acoustic"))
    for key in ("base_ms", "jitter_ms"):
        if d.number(key, 0.0, lo=0) != 0:
            raise src.bad(d.path + (key,), d.value[key], "link delay is not supported by this version yet; use 0")
    if d.boolean("acoustic", False):
        raise src.bad(d.path + ("acoustic",), True, "acoustic delay is not supported by this version yet; use false")
    loss = s.section("loss", ("model",))
    loss.string("model", "none", choices=("none",))
    return LinkParams(range_m=range_m)


def initial_states(sc: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """(eta0, eta_dot0), each (N, 6), from the scenario; the box draws from the seed.

    A box draw is repeated (same seed stream) until the range graph is
    connected, up to 1000 draws; ScenarioError if it never is.
    """
    n = sc.count
    ini = sc.initial
    if isinstance(ini, InitialStates):
        eta = np.column_stack([np.array(ini.position_m), np.radians(np.array(ini.attitude_deg))])
        eta_dot = np.column_stack([np.array(ini.velocity_mps), np.radians(np.array(ini.rate_dps))])
        return eta, eta_dot
    rng = np.random.default_rng([sc.seed, 0x1A17])
    lo, hi = np.array(ini.box_m[0]), np.array(ini.box_m[1])
    for _ in range(1000):
        pos = rng.uniform(lo, hi, size=(n, 3))
        if _connected(pos, sc.link.range_m):
            break
    else:
        raise ScenarioError(sc.source, ("vehicles", "initial", "box_m"),
                            f"1000 draws of {n} vehicles in this box never gave a connected graph at link.range_m "
                            f"{sc.link.range_m:g}; shrink the box or raise the range", value=[list(lo), list(hi)], has_value=True)
    att = np.radians(ini.attitude_deg) * rng.uniform(-1, 1, size=(n, 3))
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    vel = ini.speed_mps * direction
    rate = np.radians(ini.rate_dps) * rng.uniform(-1, 1, size=(n, 3))
    return np.column_stack([pos, att]), np.column_stack([vel, rate])


def _connected(pos: np.ndarray, range_m: float) -> bool:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = len(pos)
    if n <= 1 or math.isinf(range_m):
        return True
    pairs = cKDTree(pos).query_pairs(range_m, output_type="ndarray")
    adj = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(adj, directed=False)[0] == 1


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
        "link": {"range_m": sc.link.range_m, "delay": {"base_ms": 0.0, "jitter_ms": 0.0, "acoustic": False},
                 "loss": {"model": "none"}},
        "transport": sc.transport, "clock": sc.clock, "faults": [],
        "convergence": {"position_tol_m": sc.convergence.position_tol_m,
                        "velocity_tol_mps": sc.convergence.velocity_tol_mps,
                        "attitude_tol_deg": sc.convergence.attitude_tol_deg},
        "expect": {k: getattr(sc.expect, k) for k in ("converged_within_s", "formation_error_m", "min_separation_m",
                                                       "connected_fraction")},
        "record": {"rate_hz": sc.record_hz},
    }
    return out

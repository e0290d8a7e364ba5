"""Every scenario key, declared once: its type, unit (in its name), default, bounds, help, and when it applies.

These frozen msgspec structs *are* the scenario: ``load`` converts YAML into them (msgspec checks
types, bounds, unknown keys and, through ``__post_init__``, the rules local to a section), the
resolved ``scenario.yaml``, ``validate --resolved`` and the child's configuration are their
``to_builtins``, and ``swarm-emu schema`` prints their JSON Schema.  Rules that join sections
(counts, rates, pair ids) live in ``load.check``.

A key that does not apply to what was chosen is an error, never ignored: ``loss`` is a union
tagged on ``model`` (each model has only its own keys), ``delay.distribution`` needs jitter,
``delay.sound_speed_mps`` needs ``acoustic``, ``link.queue_frames`` needs a modem (``bit_rate_bps``),
``formation.unit_m`` needs a ``shape``.  Such a key's default is filled in only when it applies, and
``None`` values are left out of the resolved form, so the resolved form loads again unchanged.
"""

import enum
import functools
import math
from typing import Annotated, Any, Literal, Union, cast

import numpy as np
from msgspec import Meta
from msgspec.structs import force_setattr

from link.endpoint import parse_udp_endpoint
from link.model import LinkSpec
from link.names import NAME_RE
from vehicle.clock import Clock
from vehicle.consensus import Gains
from vehicle.dynamics import Limits as CoreLimits
from vehicle.formation import SHAPES, offsets
from vehicle.params import BOUNDS

BASE_PORT_MAX = 65000  # mavlink.base_port's largest value (a block of vehicle ports above it)
MAX_FAULTS = 1_000  # scheduled faults a scenario may hold (each vehicle checks its own every step)
MAX_PARAMETER_SETS = 10_000  # parameter sets a schedule may hold (a replay of a run's live sets included)

__all__ = [
    "Scenario",
    "Vehicles",
    "InitialBox",
    "InitialState",
    "Formation",
    "Control",
    "Limits",
    "Link",
    "Delay",
    "PairDelay",
    "Pair",
    "LossNone",
    "LossBernoulli",
    "LossGilbertElliott",
    "LossRange",
    "Loss",
    "Convergence",
    "Expect",
    "Record",
    "Access",
    "Mavlink",
    "Origin",
    "Signing",
    "ParamSet",
    "Clock",
    "Transport",
    "MAX_VEHICLES",
    "MAX_MAVLINK_VEHICLES",
    "JITTER_DISTRIBUTIONS",
    "DEFAULT_SOUND_SPEED_MPS",
    "DEFAULT_QUEUE_FRAMES",
    "DEFAULT_UNIT_M",
    "DEFAULT_DISTRIBUTION",
]

MAX_VEHICLES = 100_000  # the in-process simulator's bound; `up` allows MAVLink sysids 1..250 only
MAX_MAVLINK_VEHICLES = 250  # sysids 251..255 are left to ground stations and tools
DEFAULT_UNIT_M = 10.0  # formation.unit_m, when formation.shape


class Transport(enum.StrEnum):
    """What carries the MAVLink frames between vehicle processes."""

    ZENOH = "zenoh"  # swarm/<run>/<id>/mavlink on the run's Zenoh router
    MAVLINK = "mavlink"  # MAVLink 2 datagrams over UDP, each vehicle on its own port (see Mavlink)


from swarm_emu.scenario._base import (  # noqa: E402 - after the enums the sections below take
    IP_RE,
    Ipv4,
    Section as _Section,
    Vec3,
    check_address,
    integer as _int,
    num as _num,
    opt as _opt,
    require as _require,
)
from swarm_emu.scenario.faultspec import Fault  # noqa: E402
from swarm_emu.scenario.linkspec import (  # noqa: E402 - the link section, declared beside the LinkSpec it makes
    DEFAULT_DISTRIBUTION,
    DEFAULT_QUEUE_FRAMES,
    DEFAULT_SOUND_SPEED_MPS,
    JITTER_DISTRIBUTIONS,
    Delay,
    Link,
    Loss,
    LossBernoulli,
    LossGilbertElliott,
    LossNone,
    LossRange,
    Pair,
    PairDelay,
    link_spec as _link_spec,
)
from swarm_emu.scenario.swarmlink import ExternalVehicle, SwarmLink  # noqa: E402


# -- vehicles ------------------------------------------------------------------------------------
class InitialBox(_Section):
    """Positions uniform in box_m (NED, m), speed_mps in a random direction, attitudes and Euler rates
    uniform in +-attitude_deg and +-rate_dps; drawn from the seed until the range graph is connected."""

    box_m: Annotated[tuple[Vec3, Vec3], Meta(description="[[x_min, y_min, z_min], [x_max, y_max, z_max]] (NED, m)")]
    speed_mps: _num("initial speed, random direction (m/s)", ge=0.0, le=100.0) = 1.0
    attitude_deg: _num("initial roll/pitch/yaw uniform in +-this (deg)", ge=0.0, le=80.0) = 0.0
    rate_dps: _num("initial Euler rates uniform in +-this (deg/s)", ge=0.0, le=3600.0) = 0.0

    def __post_init__(self) -> None:
        lo, hi = self.box_m
        _require(all(a <= b for a, b in zip(lo, hi)), "box_m", "the first corner must be <= the second on every axis")


class InitialState(_Section):
    """One vehicle's initial state: position (NED, m), attitude (deg), inertial velocity (m/s), Euler rates (deg/s)."""

    position_m: Vec3
    attitude_deg: Vec3 = (0.0, 0.0, 0.0)
    velocity_mps: Vec3 = (0.0, 0.0, 0.0)
    rate_dps: Vec3 = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        _require(abs(self.attitude_deg[1]) < 89.0, "attitude_deg", "pitch must be inside (-89, 89) deg")


class Vehicles(_Section):
    """How many vehicles, and where they start: a box to draw from, or one state each."""

    count: _int("number of vehicles; ids are 1..count", ge=1, le=MAX_VEHICLES)
    initial: Union[InitialBox, list[InitialState]]
    external: Annotated[
        list[ExternalVehicle],
        Meta(
            description=(
                "real vehicles that are members of the formation (up, in real time): swarm-emu runs no law for them"
            )
        ),
    ] = []


class Formation(_Section):
    """Either a named ``shape`` scaled by ``unit_m``, or explicit ``offsets_m`` (H_i, NED, m), one per vehicle."""

    shape: Union[Literal[tuple(sorted(SHAPES))], None] = None
    unit_m: _opt(f"scale of the shape (m); default {DEFAULT_UNIT_M:g}, with shape only", gt=0.0, le=1e6) = None
    offsets_m: Union[list[Vec3], None] = None
    allow_shared_offsets: Annotated[
        bool,
        Meta(
            description=(
                "let two vehicles have the same offset (they then aim for the same point: a collision experiment)"
            )
        ),
    ] = False

    def __post_init__(self) -> None:
        _require(self.shape is None or self.offsets_m is None, "offsets_m", "give either shape or offsets_m, not both")
        _require(self.shape is not None or self.offsets_m is not None, "shape", "is required (or offsets_m)")
        if self.offsets_m is not None:
            _require(self.unit_m is None, "unit_m", "applies only to a shape; offsets_m are in metres")
        elif self.unit_m is None:
            force_setattr(self, "unit_m", DEFAULT_UNIT_M)


# -- the law and the vehicle ---------------------------------------------------------------------
class Control(_Section):
    """Gains of eq. (1.2): u_i = sum_j a sig(e_x)^chi_x + b sig(e_v)^chi_v (paper: a = b = 1, chi = 0.3)."""

    a: _num("position gain", **BOUNDS["FORM_A"].meta()) = 1.0
    b: _num("velocity gain", **BOUNDS["FORM_B"].meta()) = 1.0
    chi_x: _num("position exponent", **BOUNDS["FORM_CHI_X"].meta()) = 0.3
    chi_v: _num("velocity exponent", **BOUNDS["FORM_CHI_V"].meta()) = 0.3


class Limits(_Section):
    """Actuation limits (the paper's second case); null: unlimited."""

    max_speed_mps: _opt("bound on the inertial speed (m/s)", **BOUNDS["LIM_SPEED_MPS"].meta()) = None
    max_rate_dps: _opt("bound on each Euler rate (deg/s)", **BOUNDS["LIM_RATE_DPS"].meta()) = None
    max_accel_mps2: _opt("bound on the commanded acceleration (m/s^2)", **BOUNDS["LIM_ACCEL_MPS2"].meta()) = None
    max_pitch_deg: _num(
        "pitch is held at or below this (deg): T_Theta is singular at 90", **BOUNDS["LIM_PITCH_DEG"].meta()
    ) = 80.0


# -- the link ------------------------------------------------------------------------------------
UdpEndpoint = Annotated[
    str, Meta(pattern=f"^(udpout:)?{IP_RE}:\\d{{1,5}}$|^none$", description="udpout:HOST:PORT (or HOST:PORT), or none")
]
Via = Annotated[
    str,
    Meta(
        pattern=f"^{IP_RE}:\\d{{1,5}}$",
        description=(
            "HOST:PORT: with transport mavlink, every frame goes there (an external MAVLink router, a comms stack) "
            "instead of to each vehicle"
        ),
    ),
]


# -- judging -------------------------------------------------------------------------------------
class Convergence(_Section):
    """'Converged' means staying below these from some time to the end (above the chatter floor)."""

    position_tol_m: _num("formation error tolerance (m)", gt=0.0) = 0.05
    velocity_tol_mps: _num("velocity spread tolerance (m/s)", gt=0.0) = 0.1
    attitude_tol_deg: _num("attitude spread tolerance (deg)", gt=0.0) = 0.5


class Expect(_Section):
    """Pass/fail expectations; null: not judged."""

    converged_within_s: _opt("converged by this time (s)", ge=0.0) = None
    formation_error_m: _opt("final formation error at most this (m)", gt=0.0) = None
    min_separation_m: _opt("no two vehicles ever closer than this (m)", ge=0.0) = None
    connected_fraction: _opt("the range graph connected at least this fraction of the time", ge=0.0, le=1.0) = None


GRANTABLE = "ID/mavlink, */mavlink (a vehicle's frames), ID/rx, */rx (what a comms stack delivers to it)"
KeyUnderRun = Annotated[
    str,
    Meta(
        pattern=r"^([1-9][0-9]{0,2}|\*)/(mavlink|rx)$",
        description=(
            "a vehicle's frame key under swarm/<run>/ that external sessions may put on: "
            + GRANTABLE
            + "; never the run's clock, control, requests or status"
        ),
    ),
]


class Access(_Section):
    """What external sessions (tools) may put on through the run's gate router, beyond its request key."""

    external_publish: Annotated[
        list[KeyUnderRun],
        Meta(
            description=(
                "key expressions under swarm/<run>/ that external sessions (tools, an attacker on purpose) may put on; "
                "default none: read-only"
            )
        ),
    ] = []


class Origin(_Section):
    """The geodetic origin of the local NED frame, for ground stations' maps."""

    lat_deg: _num("latitude (deg)", ge=-90.0, le=90.0) = 36.07
    lon_deg: _num("longitude (deg)", ge=-180.0, le=180.0) = 120.38
    alt_m: _num("altitude above mean sea level of the surface (m)", ge=-1000.0, le=10000.0) = 0.0


class Mavlink(_Section):
    """Every vehicle a MAVLink 2 system on UDP, as ArduPilot SITL instances are: vehicle i listens on
    host:base_port + i.  Its ground-station telemetry goes to ``gcs``; with ``transport: mavlink`` its
    frames go to every other vehicle's port, or to ``via`` (an external router or comms stack) alone."""

    host: Annotated[Ipv4, Meta(description="address every vehicle's socket binds (127.0.0.1: this host only)")] = (
        "127.0.0.1"
    )
    base_port: Union[
        Annotated[
            int,
            Meta(
                ge=1024,
                le=BASE_PORT_MAX,
                description=("vehicle i listens on base_port + i; null: the first free block of 14600 + 300 k"),
            ),
        ],
        None,
    ] = None
    gcs: Annotated[UdpEndpoint, Meta(description="where ground-station telemetry goes; none: no ground station")] = (
        "udpout:127.0.0.1:14550"
    )
    via: Union[Via, None] = None
    fanout: Annotated[
        Literal["unicast", "multicast"],
        Meta(
            description=(
                "transport mavlink without via: each frame sent once to the run's multicast group (239.255.0.1:base_port) "
                "that every vehicle joins (measured the steadier at 40 vehicles), or to every vehicle's port"
            )
        ),
    ] = "multicast"
    gcs_control: Annotated[
        Literal["signed", "open"],
        Meta(
            description=(
                "who may change a vehicle from its MAVLink port (PARAM_SET, MAV_CMD_INJECT_FAILURE): signed, frames "
                "signed with signing.key_file (with no key: nobody, the port is read only); open: anyone who can send "
                "to it. Reading (telemetry, parameters, REQUEST_MESSAGE) is always open"
            )
        ),
    ] = "signed"
    origin: Origin = Origin()
    swarm_link: Union[SwarmLink, None] = None

    def __post_init__(self) -> None:
        for key in ("host", "gcs", "via"):  # (the octets and ports a pattern cannot check: _base.check_address)
            check_address(key, getattr(self, key))

    @property
    def gcs_addr(self) -> "tuple[str, int] | None":
        """The ground station's (host, port); None if there is none."""
        if self.gcs == "none":
            return None
        _, host, port = parse_udp_endpoint(self.gcs)
        return host, port

    @property
    def via_addr(self) -> "tuple[str, int] | None":
        if self.via is None:
            return None
        _, host, port = parse_udp_endpoint(self.via)
        return host, port


class ParamSet(_Section):
    """A parameter set on one vehicle at a stated time, as a ground station's PARAM_SET would (a run's
    live ones are written this way to its scenario-replay.yaml, so the run reproduces)."""

    at_s: _num("sim time (s): the first step at or after it runs with the new value", ge=0.0, le=1e6)
    vehicle: _int("the vehicle's id", ge=1)
    name: Annotated[
        str,
        Meta(
            description="a parameter, as ground stations see it: FORM_A, LINK_RANGE_M, "
            "LIM_SPEED_MPS, ... (docs/mavlink.md)"
        ),
    ]
    value: _num("its new value, in the parameter's units")


# link.cells over UDP: the cells' groups (link.cells.group_of) on base_port + this, past every sysid's port
CELLS_PORT_OFFSET = 256
MULTICAST_GROUP = "239.255.0.1"  # mavlink.fanout multicast: the group; its port is the run's base_port (one a run)


class Signing(_Section):
    """MAVLink 2 message signing, on both transports: every frame sent signed with the key in
    ``key_file`` (32 bytes, never inline), every frame received checked."""

    key_file: Union[Annotated[str, Meta(description="a file of the 32-byte secret: raw, or 64 hex digits")], None] = (
        None
    )
    require: Annotated[bool, Meta(description="refuse unsigned frames (false: accept them, check the signed)")] = True


class Record(_Section):
    """What the run folder records of the trajectory."""

    rate_hz: _opt("samples recorded per second; null: every step", gt=0.0) = None


# -- the scenario --------------------------------------------------------------------------------
class Scenario(_Section, kw_only=True, dict=True):
    """A run, described: frozen, validated data (describe first, realise second).

    Below the keys, derived views for the rest of the program, in its units (``link_spec``,
    ``gains``, ``core_limits``, ``offsets``, ``steps`` ...); the file it came from is ``source``
    (not a key).
    """

    name: Annotated[str, Meta(pattern=NAME_RE.pattern, description="run name: 1-64 of A-Z a-z 0-9 _ -")]
    description: str = ""
    seed: _int("seeds the initial draw and every link's random streams", ge=0, le=2**63 - 1) = 0
    duration_s: _num("simulated time (s)", gt=0.0, le=1e6)
    rate_hz: _num("control and integration rate (Hz)", gt=0.0, le=1000.0) = 50.0
    vehicles: Vehicles
    formation: Formation
    control: Control = Control()
    limits: Limits = Limits()
    link: Link = Link()
    transport: Transport = Transport.ZENOH
    clock: Clock = Clock.REALTIME
    faults: Annotated[
        list[Fault], Meta(max_length=MAX_FAULTS, description=("scheduled faults (swarm_emu/scenario/faultspec.py)"))
    ] = []
    convergence: Convergence = Convergence()
    expect: Expect = Expect()
    record: Record = Record()
    access: Access = Access()
    # (each host's list checked by scenario.members, which can name the host: a type here could not)
    placement: Annotated[
        dict[str, Any],
        Meta(
            description=(
                "across hosts (up --scheduler): host name -> the list of vehicle ids it runs; the rest are dealt to the "
                "hosts in order (docs/hosts.md)"
            )
        ),
    ] = {}
    mavlink: Mavlink = Mavlink()
    signing: Signing = Signing()
    parameters: Annotated[
        list[ParamSet], Meta(max_length=MAX_PARAMETER_SETS, description=("parameters set at stated times"))
    ] = []

    # -- derived views (not keys) -----------------------------------------------------------------
    @property
    def source(self) -> str:
        """The file this scenario was read from ("<memory>" if none)."""
        return self.__dict__.get("source", "<memory>")

    @property
    def count(self) -> int:
        return self.vehicles.count

    @property
    def ids(self) -> list[int]:
        """The vehicles' ids (MAVLink sysids in `up`): 1..count."""
        return list(range(1, self.vehicles.count + 1))

    @property
    def h_s(self) -> float:
        """The control/integration step (s)."""
        return 1.0 / self.rate_hz

    @property
    def steps(self) -> int:
        return int(round(self.duration_s * self.rate_hz))

    @property
    def gcs_control(self) -> str:
        """What a vehicle's MAVLink port lets change the vehicle (vehicle.gcs_access.CONTROL_MODES): open if
        ``mavlink.gcs_control`` says so, else signed frames with a signing key, else nothing (read_only)."""
        if self.mavlink.gcs_control == "open":
            return "open"
        return "signed" if self.signing.key_file is not None else "read_only"

    @property
    def record_every(self) -> int:
        """Record one sample every this many steps."""
        hz = self.record.rate_hz
        return 1 if hz is None else max(1, int(round(self.rate_hz / hz)))

    @property
    def tx_every(self) -> int:
        """A state frame every this many steps."""
        hz = self.link.tx_rate_hz
        return 1 if hz is None else max(1, int(round(self.rate_hz / hz)))

    def stale_s(self, clock: "Clock | str") -> float:
        """How old (sim time) a neighbour's state may be and still be used, under ``clock`` ("sim",
        lockstep or realtime).

        Unset: over an ideal link in lockstep (and in ``sim``) only this step's states count, which is
        the paper's N_i(t); in real time three transmit periods; over any other link the larger of
        1 s and three transmit periods.
        """
        if self.link.stale_after_s is not None:
            return self.link.stale_after_s
        period = self.tx_every * self.h_s
        if self.link_spec.ideal and self.tx_every == 1 and self.link.external is None:  # (a stack: not ideal)
            return 0.0 if clock in ("sim", Clock.LOCKSTEP) else 3 * period
        return max(1.0, 3 * period)

    @functools.cached_property
    def offsets(self) -> np.ndarray:
        """H (N, 3): each vehicle's offset from the virtual leader (NED, m)."""
        f = self.formation
        if f.offsets_m is not None:
            return np.array(f.offsets_m, dtype=float).reshape(-1, 3)
        return offsets(cast(str, f.shape), self.count, f.unit_m)  # (the spec gives one of offsets_m and shape)

    @property
    def gains(self) -> Gains:
        c = self.control
        return Gains(a=c.a, b=c.b, chi_x=c.chi_x, chi_v=c.chi_v)

    @property
    def core_limits(self) -> CoreLimits:
        """The limits in the dynamics' units (rad, rad/s; inf: unlimited)."""
        lim, inf = self.limits, math.inf
        return CoreLimits(
            max_speed_mps=lim.max_speed_mps or inf,
            max_rate_rad_s=math.radians(lim.max_rate_dps) if lim.max_rate_dps else inf,
            max_accel_mps2=lim.max_accel_mps2 or inf,
            max_pitch_rad=math.radians(lim.max_pitch_deg),
        )

    @functools.cached_property
    def link_spec(self) -> LinkSpec:
        """The link as the link model takes it: default parameters, the pairs' overrides, the seed."""
        return _link_spec(self.link, self.seed, self.faults, self.ids, self.h_s, self.duration_s)

"""The ``faults:`` keys of a scenario: each fault a mapping tagged on ``type``, declared once (as spec.py does).

Every fault has ``at_s`` and then ``duration_s`` or ``until_s`` (neither: to the end of the run), an
optional ``name`` (default: its type and index) and its own ``expect``.  PX4's failure vocabulary
where it fits:

    link faults, decided by the link model at the receiver (so they are in the reason-coded link events)
      blackout     vehicles hear nothing (rx), send nothing that arrives (tx), or both
      partition    groups of vehicles that cannot hear each other
      one_way      frames from src to dst are dropped: dst no longer hears src; src still hears dst
      loss_burst   frames to the vehicles (default all) are lost with probability ``loss``
      delay_spike  frames to the vehicles (default all) take ``extra_delay_ms`` longer
      duplicate    frames to the vehicles come twice with ``probability``, the copy ``gap_ms`` later
      reorder      frames to the vehicles are held back ``extra_delay_ms`` with ``probability``: later overtake
    vehicle faults, applied by the vehicle itself (in ``sim`` the same code)
      thruster     its acceleration limit cut to ``fraction`` of limits.max_accel_mps2 (which must be set)
      wrong        what it broadcasts of its position is off by ``bias_m`` (NED, m)
      stuck        it keeps broadcasting the state it had when the fault began
    process faults, carried out by ``up``'s orchestrator on the vehicles' OS processes (not in ``sim``)
      kill         SIGKILL of the process; when the window ends (duration_s or until_s) a new process
                   rejoins, from the last state recorded (``restart_from: last``) or its initial one
      restart      SIGKILL and at once a new process that rejoins (a crash and reboot): kill with no down time
      freeze       SIGSTOP, then SIGCONT at the end (real time only): a silent, stale vehicle that resumes
                   where it stopped, at the current time
    adversaries, each an extra OS process on the run's real transport (transport: mavlink) while it lasts
      babble       floods every vehicle with well-formed frames claiming ``sysid`` at ``rate_hz``
      spoof        forges ``sysid``'s state (its own latest moved by ``offset_m``, default [10, 0, 0]; or a
                   fixed point ``at_m``, at rest), stamped to win over the real
      replay       re-sends frames captured from ``sysid`` (its tlog) as they were

A fault starts on the first step at or after ``at_s`` and ends on the first step at or after its end:
in lockstep exactly on its tick, in ``sim`` the same, so lockstep ``up`` equals ``sim`` with faults.
"""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal, Union, get_args

from msgspec import Meta

__all__ = [
    "FaultExpect",
    "Fault",
    "FAULT_TYPES",
    "LINK_FAULTS",
    "LIVE_LINK_FAULTS",
    "VEHICLE_FAULTS",
    "PROCESS_FAULTS",
    "ADVERSARY_FAULTS",
    "UP_ONLY",
]

# (the section base and helpers of spec.py, which imports this module after defining them)
from swarm_emu.scenario._base import Probability, Section, Vec3, num, opt, require

SPOOF_OFFSET_M = (10.0, 0.0, 0.0)  # a spoof with no offset_m or at_m: the victim moved 10 m north

Ids = Annotated[list[Annotated[int, Meta(ge=1)]], Meta(min_length=1, description="vehicle ids")]


class FaultExpect(Section):
    """How a fault is judged (null: not judged): each a case of its own in the JUnit report."""

    recovers_within_s: opt(
        "the formation error back below convergence.position_tol_m within this long after the fault ends (s)", ge=0.0
    ) = None
    max_formation_error_m_during: opt("the formation error never above this during the fault (m)", gt=0.0) = None
    others_max_formation_error_m: opt(
        "the vehicles the fault does not target keep their formation within this during it (m)", gt=0.0
    ) = None
    max_drift_m_during: opt(
        "the swarm's centroid moves at most this far from where it was when the fault began, "
        "during it (m): what a believed spoofer does",
        gt=0.0,
    ) = None
    min_separation_m: opt("no two vehicles closer than this during the fault (m)", gt=0.0) = None


class _Fault(Section, kw_only=True):
    at_s: num("when the fault begins (s of sim time)", ge=0.0, le=1e6)
    duration_s: opt("how long it lasts (s); or until_s; neither: to the end", gt=0.0) = None
    until_s: opt("when it ends (s); or duration_s", gt=0.0) = None
    name: Union[Annotated[str, Meta(pattern=r"^[A-Za-z0-9_.-]{1,64}$", description="a name for reports")], None] = None
    expect: FaultExpect = FaultExpect()

    def __post_init__(self) -> None:
        require(self.duration_s is None or self.until_s is None, "until_s", "give duration_s or until_s, not both")
        require(self.until_s is None or self.until_s > self.at_s, "until_s", f"must be after at_s ({self.at_s:g})")

    def end_s(self, run_s: float) -> float:
        if self.duration_s is not None:
            return self.at_s + self.duration_s
        return self.until_s if self.until_s is not None else max(run_s, self.at_s) + 1.0


class _LinkFault(_Fault, kw_only=True):
    """Decided by the link model at the receiver (link.model.FAULT_KINDS).  ``live``: `swarm-emu inject` can
    begin it on a running swarm."""

    live: ClassVar[bool] = True


class _VehicleFault(_Fault, kw_only=True):
    """Applied by the vehicle itself (in ``sim`` the same code); each can be injected live."""


class _ProcessFault(_Fault, kw_only=True):
    """Carried out by ``up``'s orchestrator on the vehicles' OS processes."""


class Blackout(_LinkFault, tag_field="type", tag="blackout"):
    vehicles: Ids
    direction: Annotated[
        Literal["rx", "tx", "both"], Meta(description="hears nothing (rx), is heard by no one (tx), or both")
    ] = "both"


class Partition(_LinkFault, tag_field="type", tag="partition"):
    groups: Annotated[
        list[Ids],
        Meta(min_length=1, description="groups that cannot hear each other; vehicles in no group form one more"),
    ]


class OneWay(_LinkFault, tag_field="type", tag="one_way"):
    src: Ids
    dst: Ids


class LossBurst(_LinkFault, tag_field="type", tag="loss_burst"):
    loss: Annotated[Probability, Meta(description="probability that a frame is lost")]
    vehicles: Union[Ids, None] = None


class DelaySpike(_LinkFault, tag_field="type", tag="delay_spike"):
    extra_delay_ms: num("added to every frame's delay (ms)", gt=0.0, le=60_000.0)
    vehicles: Union[Ids, None] = None


class Duplicate(_LinkFault, tag_field="type", tag="duplicate"):
    live: ClassVar[bool] = False  # (scheduled only)
    probability: Annotated[Probability, Meta(description="the share of frames delivered twice")]
    gap_ms: num("how long after the first the copy comes (ms)", ge=0.0, le=60_000.0) = 20.0
    vehicles: Union[Ids, None] = None


class Reorder(_LinkFault, tag_field="type", tag="reorder"):
    live: ClassVar[bool] = False  # (scheduled only)
    probability: Annotated[Probability, Meta(description="the share of frames held back (later ones overtake them)")]
    extra_delay_ms: num("how long a held-back frame is held (ms)", gt=0.0, le=60_000.0) = 100.0
    vehicles: Union[Ids, None] = None


class Thruster(_VehicleFault, tag_field="type", tag="thruster"):
    vehicles: Ids
    fraction: num("the share of limits.max_accel_mps2 left", ge=0.0, le=1.0)


class Wrong(_VehicleFault, tag_field="type", tag="wrong"):
    vehicles: Ids
    bias_m: Vec3


class Stuck(_VehicleFault, tag_field="type", tag="stuck"):
    vehicles: Ids


RestartFrom = Annotated[
    Literal["last", "initial"],
    Meta(description="the state a new process starts from: the last one recorded, or the initial one"),
]


class Kill(_ProcessFault, tag_field="type", tag="kill"):
    vehicles: Ids
    restart_from: RestartFrom = "last"


class Restart(_ProcessFault, tag_field="type", tag="restart"):
    vehicles: Ids
    restart_from: RestartFrom = "last"

    def end_s(self, run_s: float) -> float:  # no down time: the new process is started at once
        return self.at_s + (self.duration_s or 0.0) if self.until_s is None else self.until_s


class Freeze(_ProcessFault, tag_field="type", tag="freeze"):
    vehicles: Ids


class _Adversary(_Fault, kw_only=True):
    sysid: Annotated[int, Meta(ge=1, le=250, description="the sysid it claims (a vehicle's, or another)")]
    rate_hz: num("datagrams a second to each vehicle", gt=0.0, le=20_000.0) = 50.0
    to: Union[Ids, None] = None  # the vehicles it reaches (default: every one but sysid)


class Babble(_Adversary, tag_field="type", tag="babble"):
    rate_hz: num("datagrams a second to each vehicle", gt=0.0, le=20_000.0) = 2000.0


class Spoof(_Adversary, tag_field="type", tag="spoof"):
    offset_m: Union[
        Annotated[
            Vec3,
            Meta(
                description=(
                    f"the victim's own latest state moved by this (NED, m); with neither this nor at_m, {list(SPOOF_OFFSET_M)}"
                )
            ),
        ],
        None,
    ] = None
    at_m: Union[Annotated[Vec3, Meta(description="or a fixed point it claims, at rest (NED, m)")], None] = None

    def __post_init__(self) -> None:
        super().__post_init__()
        require(self.offset_m is None or self.at_m is None, "at_m", "give offset_m or at_m, not both")

    @property
    def offset(self) -> "tuple[float, float, float] | None":
        """How far from the victim it claims to be: offset_m, else the default, unless it claims a fixed point."""
        if self.at_m is not None:
            return None
        if self.offset_m is None:
            return SPOOF_OFFSET_M
        x, y, z = self.offset_m
        return x, y, z


class Replay(_Adversary, tag_field="type", tag="replay"):
    pass


Fault = Union[
    Blackout,
    Partition,
    OneWay,
    LossBurst,
    DelaySpike,
    Duplicate,
    Reorder,
    Thruster,
    Wrong,
    Stuck,
    Kill,
    Restart,
    Freeze,
    Babble,
    Spoof,
    Replay,
]


def _tags(base: type, **flags) -> tuple[str, ...]:
    """The ``type`` of every fault of the union that is a ``base`` (and has these class flags), in its order."""
    return tuple(
        c.__struct_config__.tag
        for c in get_args(Fault)
        if issubclass(c, base) and all(getattr(c, k) == v for k, v in flags.items())
    )


# the kinds, each list derived from the one declaration above (held to link.model.FAULT_KINDS by a test)
LINK_FAULTS = _tags(_LinkFault)
LIVE_LINK_FAULTS = _tags(_LinkFault, live=True)  # what `swarm-emu inject` can begin on a running swarm
VEHICLE_FAULTS = _tags(_VehicleFault)
PROCESS_FAULTS = _tags(_ProcessFault)
ADVERSARY_FAULTS = _tags(_Adversary)
FAULT_TYPES = LINK_FAULTS + VEHICLE_FAULTS + PROCESS_FAULTS + ADVERSARY_FAULTS
UP_ONLY = PROCESS_FAULTS + ADVERSARY_FAULTS  # carried out on OS processes: `up` only


def check_runnable(sc, mode: str) -> None:
    """The faults of ``sc`` can be carried out by ``mode`` (``sim`` or ``up``, with the scenario's clock and
    transport as resolved, flags included), or ScenarioError naming the fault's key."""
    from swarm_emu.errors import ScenarioError

    for i, f in enumerate(sc.faults):
        kind = f.__struct_config__.tag
        why = valid = None
        if mode == "sim" and kind in UP_ONLY:
            why = (
                "is carried out on the vehicles' OS processes: run the scenario with `swarm-emu up` "
                "(sim runs every other fault)"
            )
            valid = ", ".join(LINK_FAULTS + VEHICLE_FAULTS)
        elif mode == "up" and kind == "freeze" and sc.clock == "lockstep":
            why = (
                "needs clock: realtime (in lockstep a stopped process holds every vehicle's step; kill "
                "with a duration is the lockstep way to silence one)"
            )
        elif mode == "up" and kind in ADVERSARY_FAULTS and sc.transport != "mavlink":
            why = "sends datagrams to the vehicles' UDP ports: it needs transport: mavlink (or --transport mavlink)"
        if why:
            raise ScenarioError(sc.source, ("faults", i, "type"), why, value=kind, has_value=True, valid=valid)
    if sc.vehicles.external and mode == "sim":
        raise ScenarioError(
            sc.source,
            ("vehicles", "external"),
            "are real vehicles: the in-process simulator has "
            "none to run (run the scenario with `swarm-emu up`; `sim` of the same scenario without "
            "vehicles.external runs the project's law for them)",
            value="...",
            has_value=True,
        )

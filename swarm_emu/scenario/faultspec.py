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
    vehicle faults, applied by the vehicle itself (in ``sim`` the same code)
      thruster     its acceleration limit cut to ``fraction`` of limits.max_accel_mps2 (which must be set)
      wrong        what it broadcasts of its position is off by ``bias_m`` (NED, m)
      stuck        it keeps broadcasting the state it had when the fault began

A fault starts on the first step at or after ``at_s`` and ends on the first step at or after its end:
in lockstep exactly on its tick, in ``sim`` the same, so lockstep ``up`` equals ``sim`` with faults.
"""

from __future__ import annotations

from typing import Annotated, Literal, Union

from msgspec import Meta

__all__ = ["FaultExpect", "Fault", "FAULT_TYPES", "LINK_FAULTS", "VEHICLE_FAULTS"]

# (the section base and helpers of spec.py, which imports this module after defining them)
from swarm_emu.scenario._base import Probability, Section, Vec3, num, opt, require

Ids = Annotated[list[Annotated[int, Meta(ge=1)]], Meta(min_length=1, description="vehicle ids")]


class FaultExpect(Section):
    """How a fault is judged (null: not judged): each a case of its own in the JUnit report."""

    recovers_within_s: opt("the formation error back below convergence.position_tol_m within this long after "
                           "the fault ends (s)", ge=0.0) = None
    max_formation_error_m_during: opt("the formation error never above this during the fault (m)", gt=0.0) = None
    others_max_formation_error_m: opt("the vehicles the fault does not target keep their formation within this "
                                      "during it (m)", gt=0.0) = None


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


class Blackout(_Fault, tag_field="type", tag="blackout"):
    vehicles: Ids
    direction: Annotated[Literal["rx", "tx", "both"], Meta(description="hears nothing (rx), is heard by no one "
                                                                       "(tx), or both")] = "both"


class Partition(_Fault, tag_field="type", tag="partition"):
    groups: Annotated[list[Ids], Meta(min_length=1, description="groups that cannot hear each other; vehicles in "
                                                                 "no group form one more")]


class OneWay(_Fault, tag_field="type", tag="one_way"):
    src: Ids
    dst: Ids


class LossBurst(_Fault, tag_field="type", tag="loss_burst"):
    loss: Annotated[Probability, Meta(description="probability that a frame is lost")]
    vehicles: Union[Ids, None] = None


class DelaySpike(_Fault, tag_field="type", tag="delay_spike"):
    extra_delay_ms: num("added to every frame's delay (ms)", gt=0.0, le=60_000.0)
    vehicles: Union[Ids, None] = None


class Thruster(_Fault, tag_field="type", tag="thruster"):
    vehicles: Ids
    fraction: num("the share of limits.max_accel_mps2 left", ge=0.0, le=1.0)


class Wrong(_Fault, tag_field="type", tag="wrong"):
    vehicles: Ids
    bias_m: Vec3


class Stuck(_Fault, tag_field="type", tag="stuck"):
    vehicles: Ids


Fault = Union[Blackout, Partition, OneWay, LossBurst, DelaySpike, Thruster, Wrong, Stuck]
LINK_FAULTS = ("blackout", "partition", "one_way", "loss_burst", "delay_spike")
VEHICLE_FAULTS = ("thruster", "wrong", "stuck")
FAULT_TYPES = LINK_FAULTS + VEHICLE_FAULTS

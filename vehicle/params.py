"""A vehicle's parameters as a ground station sees them (PARAM_VALUE / PARAM_SET), read from and set on its Node.

    FORM_A, FORM_B, FORM_CHI_X, FORM_CHI_V   the gains a, b, chi_x, chi_v of eq. (1.2)
    LINK_RANGE_M                             the range this vehicle hears at (pairs with their own range
                                             keep theirs); 0: unlimited
    FORM_H_N, FORM_H_E, FORM_H_D             its offset H_i (m, NED): read only (every vehicle holds every
                                             H_j, so one vehicle's alone cannot change; set the scenario's)
    LIM_SPEED_MPS, LIM_RATE_DPS,
    LIM_ACCEL_MPS2, LIM_PITCH_DEG            its limits; 0: unlimited (pitch: 0 < value < 90)
    SYSID_THISMAV                            its MAVLink system id: read only

A value set takes effect at the next step boundary (the loop applies it between steps), within BOUNDS:
the one declaration of each parameter's range, which the scenario's keys (control.a, limits.*,
link.range_m) take theirs from, so a value refused in a file is refused on the wire too.  A value
out of range is refused and the value in force stays.  A
scenario's ``parameters`` schedule sets them the same way at a stated step (``Node.step`` applies
it, in ``sim`` and in every vehicle alike), which is how a run with live PARAM_SETs is reproduced.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Callable, NamedTuple

if TYPE_CHECKING:
    from vehicle.node import Node

__all__ = ["NAMES", "read", "apply", "check", "READ_ONLY", "BOUNDS", "Bound"]


class Bound(NamedTuple):
    """A parameter's range: above ``lo`` (or at it, if ``lo_in``), below ``hi`` (or at it, if ``hi_in``);
    ``zero`` if 0 also stands for "unlimited" (a limit or a range that a scenario leaves null or .inf)."""

    lo: float
    lo_in: bool
    hi: float
    hi_in: bool
    zero: bool = False

    def holds(self, x: float) -> bool:
        if self.zero and x == 0:
            return True
        return (x >= self.lo if self.lo_in else x > self.lo) and (x <= self.hi if self.hi_in else x < self.hi)

    def text(self) -> str:
        span = f"{'[' if self.lo_in else '('}{self.lo:g}, {self.hi:g}{']' if self.hi_in else ')'}"
        return span + (" or 0 (unlimited)" if self.zero else "")

    def meta(self) -> dict[str, float]:
        """The range as JSON Schema / msgspec bounds (the scenario key's, where 0 is not a value)."""
        return {"ge" if self.lo_in else "gt": self.lo, "le" if self.hi_in else "lt": self.hi}


# The one declaration of what each settable parameter may be (swarm_emu.scenario.spec takes its keys' bounds
# from here).  Gains as the paper's law allows them, limits wide of any vehicle but far inside what the
# integration and the MAVLink fields carry.
BOUNDS: dict[str, Bound] = {
    "FORM_A": Bound(0.0, False, 100.0, True),
    "FORM_B": Bound(0.0, False, 100.0, True),
    "FORM_CHI_X": Bound(0.0, False, 1.0, False),
    "FORM_CHI_V": Bound(0.0, False, 1.0, False),
    "LINK_RANGE_M": Bound(0.0, False, 1e7, True, zero=True),
    "LIM_SPEED_MPS": Bound(0.0, False, 1000.0, True, zero=True),
    "LIM_RATE_DPS": Bound(0.0, False, 36000.0, True, zero=True),
    "LIM_ACCEL_MPS2": Bound(0.0, False, 1000.0, True, zero=True),
    "LIM_PITCH_DEG": Bound(0.0, False, 89.0, True),
}


def _inf_as_zero(x: float) -> float:
    return 0.0 if math.isinf(x) else float(x)


def _zero_as_inf(x: float) -> float:
    return math.inf if x == 0 else float(x)


_GETTERS: dict[str, Callable[["Node"], float]] = {
    "FORM_A": lambda n: n.cfg.gains.a,
    "FORM_B": lambda n: n.cfg.gains.b,
    "FORM_CHI_X": lambda n: n.cfg.gains.chi_x,
    "FORM_CHI_V": lambda n: n.cfg.gains.chi_v,
    "LINK_RANGE_M": lambda n: _inf_as_zero(n.cfg.link.default.range_m),
    "FORM_H_N": lambda n: float(n.cfg.offsets_m[n.vid][0]),
    "FORM_H_E": lambda n: float(n.cfg.offsets_m[n.vid][1]),
    "FORM_H_D": lambda n: float(n.cfg.offsets_m[n.vid][2]),
    "LIM_SPEED_MPS": lambda n: _inf_as_zero(n.cfg.limits.max_speed_mps),
    "LIM_RATE_DPS": lambda n: _inf_as_zero(math.degrees(n.cfg.limits.max_rate_rad_s)),
    "LIM_ACCEL_MPS2": lambda n: _inf_as_zero(n.cfg.limits.max_accel_mps2),
    "LIM_PITCH_DEG": lambda n: math.degrees(n.cfg.limits.max_pitch_rad),
    "SYSID_THISMAV": lambda n: float(n.vid),
}
NAMES = tuple(_GETTERS)  # in this order, indices 0.. (PARAM_VALUE.param_index)
READ_ONLY = frozenset({"FORM_H_N", "FORM_H_E", "FORM_H_D", "SYSID_THISMAV"})
_GAIN = {"FORM_A": "a", "FORM_B": "b", "FORM_CHI_X": "chi_x", "FORM_CHI_V": "chi_v"}


def read(node: "Node") -> dict[str, float]:
    """Every parameter's current value, in NAMES order."""
    return {name: float(get(node)) for name, get in _GETTERS.items()}


def check(name: str, value: float) -> str | None:
    """Why ``value`` cannot be set on parameter ``name`` (None if it can), without a vehicle at hand."""
    if name not in _GETTERS:
        return f"no parameter {name!r}; valid: {', '.join(n for n in NAMES if n not in READ_ONLY)}"
    if name in READ_ONLY:
        return f"{name} is read only"
    if not math.isfinite(value):
        return f"{name} must be a finite number, not {value!r}"
    bound = BOUNDS[name]
    if not bound.holds(value):
        gain = f" (the gain {_GAIN[name]})" if name in _GAIN else ""
        return f"{name}{gain} must be in {bound.text()}, not {value:g}"
    return None


def apply(node: "Node", name: str, value: float) -> str | None:
    """Set parameter ``name`` on ``node`` (now: call it between steps); None if done, else why not (``check``)."""
    why = check(name, value)
    if why is not None:
        return why
    cfg = node.cfg
    try:
        if name in _GAIN:
            cfg = dataclasses.replace(cfg, gains=dataclasses.replace(cfg.gains, **{_GAIN[name]: value}))
        elif name == "LINK_RANGE_M":
            link = cfg.link
            cfg = dataclasses.replace(
                cfg,
                link=dataclasses.replace(link, default=dataclasses.replace(link.default, range_m=_zero_as_inf(value))),
            )
        else:
            lim = cfg.limits
            if name == "LIM_PITCH_DEG":
                lim = dataclasses.replace(lim, max_pitch_rad=math.radians(value))
            elif name == "LIM_SPEED_MPS":
                lim = dataclasses.replace(lim, max_speed_mps=_zero_as_inf(value))
            elif name == "LIM_RATE_DPS":
                lim = dataclasses.replace(lim, max_rate_rad_s=math.radians(_zero_as_inf(value)))
            else:
                lim = dataclasses.replace(lim, max_accel_mps2=_zero_as_inf(value))
            cfg = dataclasses.replace(cfg, limits=lim)
    except ValueError as e:
        return str(e)
    node.reconfigure(cfg)
    return None

"""A vehicle's parameters as a ground station sees them (PARAM_VALUE / PARAM_SET), read from and set on its Node.

    FORM_A, FORM_B, FORM_CHI_X, FORM_CHI_V   the gains a, b, chi_x, chi_v of eq. (1.2)
    LINK_RANGE_M                             the range this vehicle hears at (pairs with their own range
                                             keep theirs); 0: unlimited
    FORM_H_N, FORM_H_E, FORM_H_D             its offset H_i (m, NED): read only (every vehicle holds every
                                             H_j, so one vehicle's alone cannot change; set the scenario's)
    LIM_SPEED_MPS, LIM_RATE_DPS,
    LIM_ACCEL_MPS2, LIM_PITCH_DEG            its limits; 0: unlimited (pitch: 0 < value < 90)
    SYSID_THISMAV                            its MAVLink system id: read only

A value set takes effect at the next step boundary (the loop applies it between steps), with the
checks the scenario's keys have: a gain out of its range is refused and the value stays.  A
scenario's ``parameters`` schedule sets them the same way at a stated step (``Node.step`` applies
it, in ``sim`` and in every vehicle alike), which is how a run with live PARAM_SETs is reproduced.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Callable


if TYPE_CHECKING:
    from vehicle.node import Node

__all__ = ["NAMES", "read", "apply", "check", "READ_ONLY"]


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
    if name in ("FORM_A", "FORM_B") and not value > 0:
        return f"{name} must be > 0"
    if name in ("FORM_CHI_X", "FORM_CHI_V") and not 0 < value < 1:
        return f"{name} (the gain {_GAIN[name]}) must be in (0, 1)"
    if name == "LIM_PITCH_DEG" and not 0 < value < 90:
        return "LIM_PITCH_DEG must be in (0, 90)"
    if name not in _GAIN and name != "LIM_PITCH_DEG" and value < 0:
        return f"{name} must be >= 0 (0: unlimited)"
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
            cfg = dataclasses.replace(cfg, link=dataclasses.replace(
                link, default=dataclasses.replace(link.default, range_m=_zero_as_inf(value))))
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
    _install(node, cfg)
    return None


def _install(node: "Node", cfg) -> None:
    """The node's derived state made again from its new configuration."""
    from vehicle import kernels

    node.cfg = cfg
    g, lim = cfg.gains, cfg.limits
    node._params = kernels.StepParams(g.a, g.b, g.chi_x, g.chi_v, cfg.h_s, lim.max_speed_mps, lim.max_rate_rad_s,
                                      lim.max_accel_mps2, lim.max_pitch_rad)
    node.link.spec = cfg.link
    node._range_from_m = cfg.link.ranges_to(node.vid, node.ids)

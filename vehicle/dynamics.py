"""The vehicle model of the paper, eq. (1.1), and its fixed-step integration.

    d/dt eta     = eta_dot
    d/dt eta_dot = u                (a double integrator in the inertial frame)

``double_integrator(t, x, u)`` is the model as a function (python-control's
``updfcn`` form); ``step`` is the integrator, kept apart from the model, and
applies the speed/rate/acceleration limits of the paper's second case and the
pitch limit that keeps T_Theta away from its singularity.

Semi-implicit (symplectic) Euler is the default: it is what the finite-time
law tolerates best at a fixed step (adaptive solvers crawl on a non-Lipschitz
right-hand side), and it is cheap enough for 10^4 vehicles.

Shapes: ``eta``, ``eta_dot``, ``u`` are (..., 6).  Nothing is mutated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vehicle.kinematics import wrap_angle

__all__ = ["Limits", "double_integrator", "saturate_accel", "saturate_rates", "step"]


@dataclass(frozen=True)
class Limits:
    """Actuation limits; ``inf`` means unlimited.

    max_speed_mps   bound on the inertial speed ||eta_dot[0:3]|| (m/s)
    max_rate_rad_s  bound on each Euler rate |eta_dot[3+k]| (rad/s)
    max_accel_mps2  bound on ||u[0:3]|| (m/s^2)
    max_pitch_rad   |theta| is held at or below this (rad), < pi/2
    """

    max_speed_mps: float = math.inf
    max_rate_rad_s: float = math.inf
    max_accel_mps2: float = math.inf
    max_pitch_rad: float = math.radians(80.0)

    def __post_init__(self) -> None:
        for name in ("max_speed_mps", "max_rate_rad_s", "max_accel_mps2", "max_pitch_rad"):
            if not getattr(self, name) > 0:
                raise ValueError(f"Limits.{name} must be > 0, got {getattr(self, name)!r}")
        if not self.max_pitch_rad < math.pi / 2:
            raise ValueError(f"Limits.max_pitch_rad must be < pi/2, got {self.max_pitch_rad!r}")


def double_integrator(t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Eq. (1.1) as xdot = f(t, x, u) with x = [eta, eta_dot] (..., 12), u (..., 6)."""
    x = np.asarray(x, dtype=float)
    return np.concatenate([x[..., 6:], np.asarray(u, dtype=float)], axis=-1)


def _norm3(v: np.ndarray) -> np.ndarray:
    return np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1] + v[..., 2] * v[..., 2])


def _clip_norm3(v: np.ndarray, bound: float) -> np.ndarray:
    if math.isinf(bound):
        return v
    n = _norm3(v)
    scale = np.where(n > bound, bound / np.where(n > 0, n, 1.0), 1.0)
    return v * scale[..., None]


def saturate_accel(u: np.ndarray, limits: Limits) -> np.ndarray:
    """Scale u[0:3] so that ||u[0:3]|| <= max_accel_mps2 (direction kept)."""
    u = np.asarray(u, dtype=float)
    if math.isinf(limits.max_accel_mps2):
        return u
    out = u.copy()
    out[..., :3] = _clip_norm3(u[..., :3], limits.max_accel_mps2)
    return out


def saturate_rates(eta_dot: np.ndarray, limits: Limits) -> np.ndarray:
    """Scale the linear velocity to max_speed_mps and clip each Euler rate to max_rate_rad_s."""
    eta_dot = np.asarray(eta_dot, dtype=float)
    out = eta_dot.copy()
    out[..., :3] = _clip_norm3(eta_dot[..., :3], limits.max_speed_mps)
    if not math.isinf(limits.max_rate_rad_s):
        out[..., 3:] = np.clip(eta_dot[..., 3:], -limits.max_rate_rad_s, limits.max_rate_rad_s)
    return out


def step(
    eta: np.ndarray, eta_dot: np.ndarray, u: np.ndarray, h: float, limits: Limits
) -> tuple[np.ndarray, np.ndarray]:
    """One semi-implicit Euler step of eq. (1.1) of length h (s) under ``limits``.

        eta_dot' = sat(eta_dot + h sat(u));   eta' = eta + h eta_dot'

    Roll and yaw are wrapped to (-pi, pi]; pitch is held inside +-max_pitch_rad
    and a pitch rate that would push it further out is zeroed, so J(eta) is
    always defined.  Returns new arrays (eta', eta_dot').
    """
    eta = np.asarray(eta, dtype=float)
    v = saturate_rates(np.asarray(eta_dot, dtype=float) + h * saturate_accel(u, limits), limits)
    new = eta + h * v
    new[..., 3] = wrap_angle(new[..., 3])
    new[..., 5] = wrap_angle(new[..., 5])
    lim = limits.max_pitch_rad
    over = np.abs(new[..., 4]) > lim
    if np.any(over):
        new[..., 4] = np.clip(new[..., 4], -lim, lim)
        outward = over & (np.sign(v[..., 4]) == np.sign(new[..., 4]))
        v[..., 4] = np.where(outward, 0.0, v[..., 4])
    return new, v

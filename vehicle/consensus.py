"""The finite-time consensus formation law of Yuan et al., eq. (1.2).

For vehicle i and its neighbours N_i (those whose state its link delivered):

    x_i  = [p_i - H_i, Theta_i]                       (6,)  virtual-leader position, attitude
    e_x  = [x_j[0:3] - x_i[0:3], wrap(Theta_j - Theta_i)]
    e_v  = eta_dot_j - eta_dot_i
    u_i  = sum_{j in N_i} a sig(e_x)^chi_x + b sig(e_v)^chi_v,    sig(s)^rho = sign(s)|s|^rho

One implementation serves both the in-process simulator (every vehicle at
once, over a directed edge list) and a vehicle process (itself and the
neighbours it heard): ``control_single`` is ``control_edges`` with one
receiver.  The per-receiver sum runs in edge order (``np.bincount`` adds
sequentially), so a simulator whose edges are sorted by (receiver, sender)
and a vehicle that sorts its neighbours by id add the same terms in the same
order and agree bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "Gains",
    "sig",
    "wrap_diff",
    "formation_coords",
    "stack_state",
    "edge_terms",
    "control_edges",
    "control_single",
    "lyapunov",
]


@dataclass(frozen=True)
class Gains:
    """Gains of eq. (1.2): 0 < a, b and 0 < chi_x, chi_v < 1 (paper: a = b = 1, chi = 0.3)."""

    a: float
    b: float
    chi_x: float
    chi_v: float

    def __post_init__(self) -> None:
        for name in ("a", "b"):
            if not getattr(self, name) > 0:
                raise ValueError(f"Gains.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("chi_x", "chi_v"):
            if not 0 < getattr(self, name) < 1:
                raise ValueError(f"Gains.{name} must be in (0, 1), got {getattr(self, name)!r}")


def sig(s: np.ndarray, rho: float) -> np.ndarray:
    """sig(s)^rho = sign(s) |s|^rho, elementwise; odd, so sig(-s) == -sig(s) exactly.

    Zeros are lifted before the power and restored after: numpy's SIMD power
    falls back to a slow path on exact zeros (4x slower on a swarm at rest).
    """
    return _sig_into(np.asarray(s, dtype=float), rho, None)


def _sig_into(s: np.ndarray, rho: float, out: np.ndarray | None) -> np.ndarray:
    """sig(s)^rho written into ``out`` (a new array if None); ``out`` must not be ``s``."""
    a = np.abs(s, out=out)
    if s.all():
        np.power(a, rho, out=a)
        return np.copysign(a, s, out=a)
    zero = s == 0
    np.maximum(a, 1e-300, out=a)
    np.power(a, rho, out=a)
    np.copysign(a, s, out=a)
    np.copyto(a, 0.0, where=zero)
    return a


def wrap_diff(d: np.ndarray) -> np.ndarray:
    """Wrap differences of two angles in (-pi, pi] to (-pi, pi] (cheaper than wrap_angle). A new array."""
    out = np.array(d, dtype=float)
    _wrap_diff_inplace(out)
    return out


def _wrap_diff_inplace(d: np.ndarray) -> None:
    np.subtract(d, _TWO_PI, out=d, where=d > np.pi)
    np.add(d, _TWO_PI, out=d, where=d <= -np.pi)


_TWO_PI = 2.0 * np.pi


def formation_coords(eta: np.ndarray, offsets_m: np.ndarray) -> np.ndarray:
    """x = [p - H, Theta] for each vehicle: (..., 6) from eta (..., 6) and H (..., 3)."""
    eta = np.asarray(eta, dtype=float)
    x = eta.copy()
    x[..., :3] = eta[..., :3] - np.asarray(offsets_m, dtype=float)
    return x


def stack_state(x: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The (12, N) column layout of the law: rows [x (6), eta_dot (6)], one column per vehicle."""
    return np.ascontiguousarray(
        np.concatenate([np.asarray(x, dtype=float), np.asarray(v, dtype=float)], axis=-1).reshape(-1, 12).T
    )


def edge_terms(own: np.ndarray, nb: np.ndarray, gains: Gains) -> np.ndarray:
    """The summand of eq. (1.2) per directed edge (own <- neighbour).

    own, nb: (12, E) stacked states (see stack_state), one column per edge.
    Returns (6, E).  Column layout keeps every row contiguous (fast ufuncs and bincount).
    """
    d = np.subtract(nb, own)
    _wrap_diff_inplace(d[3:6])
    s = np.empty_like(d)
    if gains.chi_x == gains.chi_v:
        _sig_into(d, gains.chi_x, s)
    else:
        _sig_into(d[:6], gains.chi_x, s[:6])
        _sig_into(d[6:], gains.chi_v, s[6:])
    if gains.a != 1.0:
        s[:6] *= gains.a
    if gains.b != 1.0:
        s[6:] *= gains.b
    return np.add(s[:6], s[6:], out=s[:6])


def control_edges(recv: np.ndarray, terms: np.ndarray, n: int) -> np.ndarray:
    """u (n, 6): the terms (6, E) summed per receiver index recv (E,), sequentially in edge order."""
    recv = np.asarray(recv, dtype=np.intp)
    u = np.empty((n, 6))
    for k in range(6):
        u[:, k] = np.bincount(recv, weights=terms[k], minlength=n)
    return u


def control_single(
    x_own: np.ndarray, v_own: np.ndarray, x_nb: np.ndarray, v_nb: np.ndarray, gains: Gains
) -> np.ndarray:
    """u_i (6,) for one vehicle from its own x, v (6,) and its neighbours' (M, 6), in the given order.

    Pass neighbours sorted by id to match the simulator bit for bit.
    """
    nb = stack_state(np.asarray(x_nb, dtype=float).reshape(-1, 6), np.asarray(v_nb, dtype=float).reshape(-1, 6))
    m = nb.shape[1]
    if m == 0:
        return np.zeros(6)
    own = np.repeat(stack_state(x_own, v_own), m, axis=1)
    return control_edges(np.zeros(m, dtype=np.intp), edge_terms(own, nb, gains), 1)[0]


def lyapunov(x: np.ndarray, v: np.ndarray, pairs: np.ndarray, gains: Gains) -> float:
    """The Lyapunov function of section 1.3 over the position part of a fixed graph.

        V = 1/2 sum_{(i,j)} a |x_j - x_i|^{1+chi_x} / (1+chi_x) (elementwise, summed)
            + sum_i |v_i|^2 / 2

    ``pairs`` (P, 2) lists each ordered pair (i, j) and (j, i).  With chi_x ==
    chi_v, dV/dt = -1/2 sum b |v_j - v_i|^{1+chi} <= 0 along eq. (1.2).
    Only the first three components are used (attitudes wrap).
    """
    i, j = pairs[:, 0], pairs[:, 1]
    e = x[j, :3] - x[i, :3]
    pot = 0.5 * gains.a * np.sum(np.abs(e) ** (1 + gains.chi_x)) / (1 + gains.chi_x)
    return float(pot + 0.5 * np.sum(v[:, :3] ** 2))

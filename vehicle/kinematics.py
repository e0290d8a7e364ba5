"""Rigid-body kinematics in Fossen's notation (Handbook of Marine Craft
Hydrodynamics, 2011, ch. 2), vectorised over any leading shape.

    eta = [x, y, z, phi, theta, psi]   NED position (m), ZYX Euler angles (rad)
    nu  = [u, v, w, p, q, r]           body (FRD) linear (m/s) and angular (rad/s) velocity
    eta_dot = J(eta) nu,   J = diag(R_zyx(Theta), T_Theta(Theta))     (Fossen eq. 2.40)

The paper's T_i^{-1} is J; its T_vi / T_wi are R_zyx / T_Theta with the angle
names mixed up by OCR.

Every product is written out element by element instead of going through
``matmul``/``einsum``: BLAS may reorder or fuse the sums, and the in-process
simulator (N vehicles at once) must agree bit for bit with a vehicle process
(one at a time).  Nothing here mutates its arguments.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "PITCH_SINGULAR_RAD",
    "wrap_angle",
    "rzyx",
    "t_theta",
    "t_theta_inv",
    "J",
    "eta_dot_from_nu",
    "nu_from_eta_dot",
    "euler_to_quat",
    "quat_to_euler",
    "KinematicsError",
]

#: T_Theta is singular at theta = +-90 deg; callers must keep |theta| below this.
PITCH_SINGULAR_RAD = np.pi / 2


class KinematicsError(ValueError):
    """Raised when the Euler representation is used at its singularity."""


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles (rad) to (-pi, pi]; odd-symmetric except at exactly pi."""
    a = np.asarray(a, dtype=float)
    w = np.remainder(a + np.pi, 2.0 * np.pi) - np.pi  # [-pi, pi)
    return np.where(w == -np.pi, np.pi, w)


def _check_pitch(theta: np.ndarray) -> None:
    if np.any(np.abs(theta) >= PITCH_SINGULAR_RAD - 1e-9):
        bad = float(np.asarray(theta).flat[np.argmax(np.abs(theta))])
        raise KinematicsError(
            f"pitch {np.degrees(bad):.3f} deg is at the Euler singularity (|theta| = 90 deg); "
            "T_Theta is undefined there: limit pitch (limits.max_pitch_deg) below 90"
        )


def _mat3_vec(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(...,3,3) @ (...,3) with a fixed left-to-right summation order."""
    out = np.empty(np.broadcast_shapes(m.shape[:-1], v.shape), dtype=float)
    for i in range(3):
        out[..., i] = m[..., i, 0] * v[..., 0] + m[..., i, 1] * v[..., 1] + m[..., i, 2] * v[..., 2]
    return out


def _mat3t_vec(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(...,3,3)^T @ (...,3) with a fixed summation order."""
    out = np.empty(np.broadcast_shapes(m.shape[:-1], v.shape), dtype=float)
    for i in range(3):
        out[..., i] = m[..., 0, i] * v[..., 0] + m[..., 1, i] * v[..., 1] + m[..., 2, i] * v[..., 2]
    return out


def rzyx(phi, theta, psi) -> np.ndarray:
    """Rotation body -> NED, R = Rz(psi) Ry(theta) Rx(phi) (Fossen eq. 2.18). Shape (...,3,3)."""
    phi, theta, psi = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (phi, theta, psi)))
    cphi, sphi = np.cos(phi), np.sin(phi)
    cth, sth = np.cos(theta), np.sin(theta)
    cpsi, spsi = np.cos(psi), np.sin(psi)
    r = np.empty(phi.shape + (3, 3))
    r[..., 0, 0] = cpsi * cth
    r[..., 0, 1] = -spsi * cphi + cpsi * sth * sphi
    r[..., 0, 2] = spsi * sphi + cpsi * cphi * sth
    r[..., 1, 0] = spsi * cth
    r[..., 1, 1] = cpsi * cphi + sphi * sth * spsi
    r[..., 1, 2] = -cpsi * sphi + sth * spsi * cphi
    r[..., 2, 0] = -sth
    r[..., 2, 1] = cth * sphi
    r[..., 2, 2] = cth * cphi
    return r


def t_theta(phi, theta) -> np.ndarray:
    """Euler-rate transform, Theta_dot = T_Theta omega_b (Fossen eq. 2.28.b). Shape (...,3,3).

    Raises KinematicsError at |theta| = 90 deg instead of returning inf/NaN.
    """
    phi, theta = np.broadcast_arrays(np.asarray(phi, dtype=float), np.asarray(theta, dtype=float))
    _check_pitch(theta)
    cphi, sphi = np.cos(phi), np.sin(phi)
    cth, tth = np.cos(theta), np.tan(theta)
    t = np.zeros(phi.shape + (3, 3))
    t[..., 0, 0] = 1.0
    t[..., 0, 1] = sphi * tth
    t[..., 0, 2] = cphi * tth
    t[..., 1, 1] = cphi
    t[..., 1, 2] = -sphi
    t[..., 2, 1] = sphi / cth
    t[..., 2, 2] = cphi / cth
    return t


def t_theta_inv(phi, theta) -> np.ndarray:
    """Inverse of T_Theta, omega_b = T_Theta^{-1} Theta_dot (Fossen eq. 2.29). Shape (...,3,3)."""
    phi, theta = np.broadcast_arrays(np.asarray(phi, dtype=float), np.asarray(theta, dtype=float))
    cphi, sphi = np.cos(phi), np.sin(phi)
    cth, sth = np.cos(theta), np.sin(theta)
    t = np.zeros(phi.shape + (3, 3))
    t[..., 0, 0] = 1.0
    t[..., 0, 2] = -sth
    t[..., 1, 1] = cphi
    t[..., 1, 2] = cth * sphi
    t[..., 2, 1] = -sphi
    t[..., 2, 2] = cth * cphi
    return t


def J(eta) -> np.ndarray:
    """J(eta) = diag(R_zyx, T_Theta), shape (...,6,6)."""
    eta = np.asarray(eta, dtype=float)
    out = np.zeros(eta.shape[:-1] + (6, 6))
    out[..., :3, :3] = rzyx(eta[..., 3], eta[..., 4], eta[..., 5])
    out[..., 3:, 3:] = t_theta(eta[..., 3], eta[..., 4])
    return out


def eta_dot_from_nu(eta, nu) -> np.ndarray:
    """eta_dot = J(eta) nu, shapes (...,6) -> (...,6)."""
    eta = np.asarray(eta, dtype=float)
    nu = np.asarray(nu, dtype=float)
    out = np.empty(np.broadcast_shapes(eta.shape, nu.shape))
    out[..., :3] = _mat3_vec(rzyx(eta[..., 3], eta[..., 4], eta[..., 5]), nu[..., :3])
    out[..., 3:] = _mat3_vec(t_theta(eta[..., 3], eta[..., 4]), nu[..., 3:])
    return out


def nu_from_eta_dot(eta, eta_dot) -> np.ndarray:
    """nu = J(eta)^{-1} eta_dot (R^T for the linear part, T_Theta^{-1} for the angular)."""
    eta = np.asarray(eta, dtype=float)
    eta_dot = np.asarray(eta_dot, dtype=float)
    _check_pitch(eta[..., 4])
    out = np.empty(np.broadcast_shapes(eta.shape, eta_dot.shape))
    out[..., :3] = _mat3t_vec(rzyx(eta[..., 3], eta[..., 4], eta[..., 5]), eta_dot[..., :3])
    out[..., 3:] = _mat3_vec(t_theta_inv(eta[..., 3], eta[..., 4]), eta_dot[..., 3:])
    return out


def euler_to_quat(phi, theta, psi) -> np.ndarray:
    """Unit quaternion [w, x, y, z] of the ZYX Euler angles (MAVLink's q order). Shape (...,4)."""
    phi, theta, psi = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (phi, theta, psi)))
    cr, sr = np.cos(phi / 2), np.sin(phi / 2)
    cp, sp = np.cos(theta / 2), np.sin(theta / 2)
    cy, sy = np.cos(psi / 2), np.sin(psi / 2)
    q = np.empty(phi.shape + (4,))
    q[..., 0] = cr * cp * cy + sr * sp * sy
    q[..., 1] = sr * cp * cy - cr * sp * sy
    q[..., 2] = cr * sp * cy + sr * cp * sy
    q[..., 3] = cr * cp * sy - sr * sp * cy
    return q


def quat_to_euler(q) -> np.ndarray:
    """ZYX Euler angles (phi, theta, psi) of a quaternion [w, x, y, z]; normalises first. Shape (...,3)."""
    q = np.asarray(q, dtype=float)
    n = np.sqrt(q[..., 0] * q[..., 0] + q[..., 1] * q[..., 1] + q[..., 2] * q[..., 2] + q[..., 3] * q[..., 3])
    w, x, y, z = (q[..., k] / n for k in range(4))
    out = np.empty(q.shape[:-1] + (3,))
    out[..., 0] = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    out[..., 1] = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    out[..., 2] = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return out

"""What a receiver learns of a sender's state from one ODOMETRY frame (pure numpy).

The frame carries position x, y, z (NED, m), the attitude quaternion q and the
body velocities nu, all as float32 (MAVLink ODOMETRY, DESIGN.md section 3).
The receiver rebuilds eta_hat = [p, euler(q)] and eta_dot_hat = J(eta_hat) nu.

``wire_view`` applies that round trip to many states at once, so the
in-process simulator shows each receiver exactly the values a vehicle process
decodes from the real frame; a test holds it equal, bit for bit, to the
pymavlink codec.
"""

from __future__ import annotations

import numpy as np

from vehicle.kinematics import eta_dot_from_nu, euler_to_quat, nu_from_eta_dot, quat_to_euler

__all__ = ["to_wire", "from_wire", "wire_view"]


def to_wire(eta: np.ndarray, eta_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pos (...,3), q (...,4), nu (...,6)) as float32, as packed into ODOMETRY."""
    eta = np.asarray(eta, dtype=float)
    pos = eta[..., :3].astype(np.float32)
    q = euler_to_quat(eta[..., 3], eta[..., 4], eta[..., 5]).astype(np.float32)
    nu = nu_from_eta_dot(eta, eta_dot).astype(np.float32)
    return pos, q, nu


def from_wire(pos, q, nu) -> tuple[np.ndarray, np.ndarray]:
    """(eta_hat, eta_dot_hat) (...,6) float64 from the decoded frame fields."""
    pos = np.asarray(pos, dtype=float)
    eta = np.concatenate([pos, quat_to_euler(np.asarray(q, dtype=float))], axis=-1)
    return eta, eta_dot_from_nu(eta, np.asarray(nu, dtype=float))


def wire_view(eta: np.ndarray, eta_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The sender state (eta, eta_dot) as a receiver decodes it."""
    return from_wire(*to_wire(eta, eta_dot))

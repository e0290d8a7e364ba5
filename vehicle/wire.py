"""What a receiver learns of a sender's state from one ODOMETRY frame (pure numpy).

The frame carries position x, y, z (NED, m), the attitude quaternion q and the
body velocities nu, all as float32 (MAVLink ODOMETRY, docs/architecture.md section 3).
The receiver rebuilds eta_hat = [p, euler(q)] and eta_dot_hat = J(eta_hat) nu.

``wire_view`` applies that round trip to many states at once, so the
in-process simulator shows each receiver exactly the values a vehicle process
decodes from the real frame; a test holds it equal, bit for bit, to the
pymavlink codec.  The work is done by ``vehicle.kernels``; the ``*_reference``
functions are the same maths in numpy, built from ``vehicle.kinematics``.
"""

from __future__ import annotations

import numpy as np

from vehicle import kernels
from vehicle.kinematics import eta_dot_from_nu, euler_to_quat, nu_from_eta_dot, quat_to_euler

__all__ = ["to_wire", "from_wire", "wire_view", "to_wire_reference", "from_wire_reference"]


def to_wire(eta: np.ndarray, eta_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pos (N,3), q (N,4), nu (N,6)) as float32, as packed into ODOMETRY (the compiled kernel)."""
    f = kernels.to_wire_k(
        np.ascontiguousarray(np.asarray(eta, dtype=float).reshape(-1, 6)),
        np.ascontiguousarray(np.asarray(eta_dot, dtype=float).reshape(-1, 6)),
    )
    return f[:, 0:3], f[:, 3:7], f[:, 7:13]


def from_wire(pos, q, nu) -> tuple[np.ndarray, np.ndarray]:
    """(eta_hat, eta_dot_hat) (N,6) float64 from the decoded frame fields (the compiled kernel)."""
    f = np.concatenate(
        [
            np.asarray(pos, dtype=float).reshape(-1, 3),
            np.asarray(q, dtype=float).reshape(-1, 4),
            np.asarray(nu, dtype=float).reshape(-1, 6),
        ],
        axis=1,
    )
    return kernels.from_wire_k(f)


def wire_view(eta: np.ndarray, eta_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The sender states (eta, eta_dot) (N, 6) as a receiver decodes them."""
    return kernels.wire_view_k(
        np.ascontiguousarray(np.asarray(eta, dtype=float).reshape(-1, 6)),
        np.ascontiguousarray(np.asarray(eta_dot, dtype=float).reshape(-1, 6)),
    )


def to_wire_reference(eta: np.ndarray, eta_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """numpy reference of to_wire, from vehicle.kinematics (tests hold the kernel to it)."""
    eta = np.asarray(eta, dtype=float)
    pos = eta[..., :3].astype(np.float32)
    q = euler_to_quat(eta[..., 3], eta[..., 4], eta[..., 5]).astype(np.float32)
    nu = nu_from_eta_dot(eta, eta_dot).astype(np.float32)
    return pos, q, nu


def from_wire_reference(pos, q, nu) -> tuple[np.ndarray, np.ndarray]:
    """numpy reference of from_wire."""
    pos = np.asarray(pos, dtype=float)
    eta = np.concatenate([pos, quat_to_euler(np.asarray(q, dtype=float))], axis=-1)
    return eta, eta_dot_from_nu(eta, np.asarray(nu, dtype=float))

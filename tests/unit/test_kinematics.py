"""Fossen kinematics: J(eta) against R_zyx and T_Theta built independently, and the paper's T_vi / T_wi."""

import math

import numpy as np
import pytest

from vehicle.kinematics import (
    J,
    KinematicsError,
    eta_dot_from_nu,
    euler_to_quat,
    nu_from_eta_dot,
    quat_to_euler,
    rzyx,
    t_theta,
    wrap_angle,
)


def rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


ANGLES = [(0.0, 0.0, 0.0), (0.3, -0.2, 1.1), (-2.5, 1.2, -3.0), (1.0, -1.4, 2.9)]


@pytest.mark.parametrize("phi,theta,psi", ANGLES)
def test_rzyx_is_rz_ry_rx(phi, theta, psi):
    np.testing.assert_allclose(rzyx(phi, theta, psi), rz(psi) @ ry(theta) @ rx(phi), atol=1e-14)


@pytest.mark.parametrize("phi,theta,psi", ANGLES)
def test_t_theta_maps_body_rates_to_euler_rates(phi, theta, psi):
    # Fossen eq. 2.27: omega_b = Rx(phi)^T [dphi,0,0] + Rx^T Ry(theta)^T [0,dtheta,0] + Rx^T Ry^T [0,0,dpsi]
    # so T_Theta^{-1} has those columns, and T_Theta must invert it.
    t_inv = np.column_stack([[1, 0, 0], rx(phi).T @ [0, 1, 0], rx(phi).T @ ry(theta).T @ [0, 0, 1]])
    np.testing.assert_allclose(t_theta(phi, theta) @ t_inv, np.eye(3), atol=1e-12)


def test_paper_tvi_twi_are_fossen_with_ocr_mixed_angle_names():
    # Section 1.2 prints T_vi with alpha in the pitch slot, beta in the yaw slot and gamma in the roll slot,
    # and T_wi with beta as pitch, gamma as roll (docs/architecture.md section 1: Fossen's notation).
    phi, theta, psi = 0.4, -0.3, 2.0
    a, b, g = theta, psi, phi
    ca, sa, cb, sb, cg, sg = math.cos(a), math.sin(a), math.cos(b), math.sin(b), math.cos(g), math.sin(g)
    t_vi = np.array(
        [
            [cb * ca, -sb * cg + cb * sg * sa, sb * sg + cb * cg * sa],
            [sb * ca, cb * cg + sb * sg * sa, -cb * sg + sb * cg * sa],
            [-sa, sg * ca, cg * ca],
        ]
    )
    np.testing.assert_allclose(rzyx(phi, theta, psi), t_vi, atol=1e-14)
    b, g = theta, phi
    t_wi = np.array(
        [
            [1, math.tan(b) * math.sin(g), math.tan(b) * math.cos(g)],
            [0, math.cos(g), -math.sin(g)],
            [0, math.sin(g) / math.cos(b), math.cos(g) / math.cos(b)],
        ]
    )
    np.testing.assert_allclose(t_theta(phi, theta), t_wi, atol=1e-14)


def test_j_inverse_times_j_is_identity_away_from_singularity():
    rng = np.random.default_rng(0)
    for _ in range(50):
        eta = np.r_[rng.normal(size=3) * 10, rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3)]
        j = J(eta)
        np.testing.assert_allclose(np.linalg.inv(j) @ j, np.eye(6), atol=1e-9)
        nu = rng.normal(size=6)
        np.testing.assert_allclose(eta_dot_from_nu(eta, nu), j @ nu, atol=1e-12)
        np.testing.assert_allclose(nu_from_eta_dot(eta, eta_dot_from_nu(eta, nu)), nu, atol=1e-9)


def test_vectorised_equals_one_at_a_time_bit_for_bit():
    rng = np.random.default_rng(1)
    eta = np.column_stack([rng.normal(size=(64, 3)), rng.uniform(-1, 1, size=(64, 3))])
    nu = rng.normal(size=(64, 6))
    many = eta_dot_from_nu(eta, nu)
    for i in range(64):
        assert np.array_equal(eta_dot_from_nu(eta[i], nu[i]), many[i])


def test_singular_pitch_is_a_clear_error_not_nan():
    with pytest.raises(KinematicsError, match="singularity"):
        t_theta(0.0, math.pi / 2)
    with pytest.raises(KinematicsError):
        eta_dot_from_nu(np.array([0, 0, 0, 0, -math.pi / 2, 0]), np.ones(6))


def test_quaternion_round_trip_and_wrap():
    rng = np.random.default_rng(2)
    ang = np.column_stack([rng.uniform(-3.1, 3.1, 100), rng.uniform(-1.5, 1.5, 100), rng.uniform(-3.1, 3.1, 100)])
    q = euler_to_quat(ang[:, 0], ang[:, 1], ang[:, 2])
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(quat_to_euler(q), ang, atol=1e-9)
    w = wrap_angle(np.array([math.pi, -math.pi, 3 * math.pi, 0.5, -7.0]))
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    np.testing.assert_allclose(w, [math.pi, math.pi, math.pi, 0.5, -7.0 + 2 * math.pi], atol=1e-12)

"""Eq. (1.1) and the integrator: limits hold, pitch never reaches the singularity, no argument mutated."""

import math

import numpy as np

from vehicle.dynamics import Limits, double_integrator, saturate_accel, step


def test_double_integrator_is_eq_1_1():
    x = np.arange(12.0)
    u = np.arange(6.0) * 10
    np.testing.assert_array_equal(double_integrator(0.0, x, u), np.r_[x[6:], u])


def test_limits_are_never_exceeded():
    rng = np.random.default_rng(0)
    lim = Limits(max_speed_mps=1.5, max_rate_rad_s=math.radians(20), max_accel_mps2=0.5, max_pitch_rad=math.radians(60))
    eta = np.zeros((50, 6))
    eta_dot = np.zeros((50, 6))
    for _ in range(300):
        u = rng.normal(size=(50, 6)) * 20
        v_before = eta_dot
        eta, eta_dot = step(eta, eta_dot, u, 0.02, lim)
        assert np.all(np.linalg.norm(eta_dot[:, :3], axis=1) <= 1.5 + 1e-12)
        assert np.all(np.abs(eta_dot[:, 3:]) <= math.radians(20) + 1e-12)
        assert np.all(np.abs(eta[:, 4]) <= math.radians(60) + 1e-12)
        dv = np.linalg.norm(eta_dot[:, :3] - v_before[:, :3], axis=1) / 0.02
        assert np.all(dv <= 0.5 + 1e-9)
    assert np.all(np.isfinite(eta))


def test_saturate_accel_keeps_direction():
    u = np.array([3.0, 4.0, 0.0, 1.0, 1.0, 1.0])
    s = saturate_accel(u, Limits(max_accel_mps2=1.0))
    np.testing.assert_allclose(s[:3], [0.6, 0.8, 0.0])
    np.testing.assert_array_equal(s[3:], u[3:])


def test_step_does_not_mutate_its_arguments():
    eta, eta_dot, u = np.ones(6), np.ones(6), np.ones(6)
    copies = eta.copy(), eta_dot.copy(), u.copy()
    step(eta, eta_dot, u, 0.1, Limits(max_speed_mps=0.5))
    for a, b in zip((eta, eta_dot, u), copies):
        np.testing.assert_array_equal(a, b)


def test_pitch_pushed_outward_is_held_and_rate_zeroed():
    eta = np.array([0, 0, 0, 0, math.radians(79.9), 0.0])
    eta_dot = np.array([0, 0, 0, 0, 1.0, 0.0])
    new, v = step(eta, eta_dot, np.zeros(6), 0.1, Limits(max_pitch_rad=math.radians(80)))
    assert new[4] == math.radians(80) and v[4] == 0.0

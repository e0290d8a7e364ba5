"""The consensus law (eq. 1.2): oddness, one-vs-many equality, conservation, Lyapunov, wrap-around."""

import math

import numpy as np

from vehicle.consensus import (
    Gains,
    control_edges,
    control_single,
    edge_terms,
    formation_coords,
    lyapunov,
    sig,
    stack_state,
)
from vehicle.dynamics import Limits, step

PAPER = Gains(a=1.0, b=1.0, chi_x=0.3, chi_v=0.3)


def all_pairs(n):
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    m = i != j
    return i[m], j[m]


def law(x, v, recv, send, gains=PAPER):
    """u (N, 6) with every receiver hearing exact states (no wire)."""
    s = stack_state(x, v)
    return control_edges(recv, edge_terms(np.take(s, recv, axis=1), np.take(s, send, axis=1), gains), len(x))


def test_sig_is_odd_and_matches_definition():
    s = np.array([-8.0, -1.0, -1e-12, 0.0, 1e-12, 1.0, 8.0])
    np.testing.assert_allclose(sig(s, 1 / 3), np.sign(s) * np.abs(s) ** (1 / 3))
    assert np.array_equal(sig(-s, 0.3), -sig(s, 0.3))
    assert sig(np.zeros(3), 0.3).tolist() == [0.0, 0.0, 0.0]


def test_single_vehicle_equals_vectorised_bit_for_bit():
    rng = np.random.default_rng(4)
    n = 9
    x = rng.normal(size=(n, 6)) * 5
    v = rng.normal(size=(n, 6))
    recv, send = all_pairs(n)
    keep = rng.random(len(recv)) < 0.6
    recv, send = recv[keep], send[keep]
    u = law(x, v, recv, send)
    for i in range(n):
        nbrs = send[recv == i]  # already ascending
        ui = control_single(x[i], v[i], x[nbrs], v[nbrs], PAPER)
        assert np.array_equal(ui, u[i])


def test_symmetric_topology_conserves_mean_velocity():
    rng = np.random.default_rng(5)
    n = 7
    eta = np.column_stack([rng.uniform(-10, 10, (n, 3)), rng.uniform(-0.5, 0.5, (n, 3))])
    eta_dot = rng.normal(size=(n, 6))
    H = rng.normal(size=(n, 3)) * 3
    recv, send = all_pairs(n)
    mean0 = eta_dot.mean(axis=0)
    for _ in range(500):
        u = law(formation_coords(eta, H), eta_dot, recv, send)
        np.testing.assert_allclose(u.sum(axis=0), 0.0, atol=1e-10)
        eta, eta_dot = step(eta, eta_dot, u, 0.02, Limits(max_pitch_rad=1.5))
    np.testing.assert_allclose(eta_dot[:, :3].mean(axis=0), mean0[:3], atol=1e-9)


def test_lyapunov_function_is_non_increasing_on_a_fixed_connected_graph():
    rng = np.random.default_rng(6)
    n = 6
    x = np.zeros((n, 6))
    x[:, :3] = rng.uniform(-10, 10, (n, 3))
    v = np.zeros((n, 6))
    v[:, :3] = rng.normal(size=(n, 3))
    recv, send = all_pairs(n)
    ring = np.abs(recv - send) % (n - 1) <= 1  # a connected ring-ish graph, symmetric
    recv, send = recv[ring], send[ring]
    pairs = np.column_stack([recv, send])
    h = 0.001
    values = []
    for k in range(4000):
        if k % 50 == 0:
            values.append(lyapunov(x, v, pairs, PAPER))
        u = law(x, v, recv, send)
        v = v + h * u  # the continuous-time claim, integrated finely
        x = x + h * v
    values = np.array(values)
    assert values[-1] < 0.5 * values[0]  # it really decreases
    assert np.all(np.diff(values) <= 1e-6 * values[0]), np.diff(values).max()


def test_yaw_consensus_across_pi_goes_the_short_way():
    eta = np.zeros((2, 6))
    eta[0, 5] = math.radians(179.0)
    eta[1, 5] = math.radians(-179.0)
    eta_dot = np.zeros((2, 6))
    recv, send = all_pairs(2)
    u = law(eta, eta_dot, recv, send)
    assert u[0, 5] > 0 and u[1, 5] < 0  # 179 deg turns up through 180, -179 turns down through -180
    for _ in range(1500):
        u = law(eta, eta_dot, recv, send)
        eta, eta_dot = step(eta, eta_dot, u, 0.02, Limits())
    for yaw in eta[:, 5]:
        assert abs(abs(math.degrees(yaw)) - 180.0) < 1.0  # met near +-180, not at 0

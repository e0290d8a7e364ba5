"""The compiled kernels equal their numpy references (vehicle.kinematics, consensus, dynamics), and give
the same bits whether they compute one vehicle or ten thousand."""

import math

import numpy as np
import pytest

from vehicle import kernels as K
from vehicle.consensus import Gains, control_edges, edge_terms, formation_coords, stack_state
from vehicle.dynamics import Limits, step
from vehicle.wire import from_wire_reference, to_wire_reference


@pytest.fixture(scope="module")
def states():
    rng = np.random.default_rng(11)
    n = 400
    eta = np.column_stack(
        [
            rng.uniform(-300, 300, (n, 3)),
            rng.uniform(-3.1, 3.1, n),
            rng.uniform(-1.4, 1.4, n),
            rng.uniform(-3.1, 3.1, n),
        ]
    )
    return eta, rng.normal(size=(n, 6)), rng


def test_wire_kernels_match_the_numpy_reference(states):
    eta, eta_dot, _ = states
    f = K.to_wire_k(eta, eta_dot)
    pos, q, nu = to_wire_reference(eta, eta_dot)
    np.testing.assert_allclose(f[:, 0:3], pos, rtol=0, atol=0)  # a float32 cast either way
    np.testing.assert_allclose(f[:, 3:7], q, rtol=0, atol=2e-7)  # at most an ulp apart (libm vs numpy trig)
    np.testing.assert_allclose(f[:, 7:13], nu, rtol=1e-6, atol=1e-6)
    e1, d1 = K.from_wire_k(f.astype(np.float64))
    e2, d2 = from_wire_reference(f[:, 0:3], f[:, 3:7], f[:, 7:13])
    np.testing.assert_allclose(e1, e2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(d1, d2, rtol=1e-12, atol=1e-12)


def test_law_kernel_matches_the_numpy_law(states):
    eta, eta_dot, rng = states
    n = len(eta)
    H = rng.normal(size=(n, 3)) * 5
    recv = np.repeat(np.arange(n), 6)
    send = (recv + rng.integers(1, n, len(recv))) % n
    order = np.lexsort((send, recv))
    recv, send = recv[order], send[order]
    # what receivers heard differs from the senders' own states (as the wire view does): a kernel that
    # took a sender's term from ``own`` instead of ``heard`` would fail here
    eta_h = eta + rng.normal(size=eta.shape) * 0.5
    eta_dot_h = eta_dot + rng.normal(size=eta_dot.shape) * 0.5
    for g in (Gains(a=1.0, b=1.0, chi_x=0.3, chi_v=0.3), Gains(a=0.7, b=0.4, chi_x=0.2, chi_v=0.5)):
        s_own = stack_state(formation_coords(eta, H), eta_dot)
        s_heard = stack_state(formation_coords(eta_h, H), eta_dot_h)
        ref = control_edges(recv, edge_terms(np.take(s_own, recv, axis=1), np.take(s_heard, send, axis=1), g), n)
        own = np.concatenate([formation_coords(eta, H), eta_dot], axis=1)
        heard = np.concatenate([formation_coords(eta_h, H), eta_dot_h], axis=1)
        got = K.law_k(recv, send, own, heard, g.a, g.b, g.chi_x, g.chi_v, n)
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
        swapped = K.law_k(recv, send, heard, own, g.a, g.b, g.chi_x, g.chi_v, n)
        assert not np.allclose(swapped, ref, rtol=1e-6, atol=1e-6)


def test_the_simulators_one_call_law_gives_law_ks_bits_and_an_ideal_links_books(states):
    """sim_law_k (the simulator's step: offsets taken off inside, the edges counted in the same loop)
    equals formation_coords + law_k + count_edges_k to the bit, books or none; the sender's heard state,
    not its own, is what it uses."""
    eta, eta_dot, rng = states
    n = len(eta)
    H = rng.normal(size=(n, 3)) * 5
    recv = np.repeat(np.arange(n), 6)
    send = (recv + rng.integers(1, n, len(recv))) % n
    eta_h = eta + rng.normal(size=eta.shape) * 0.5
    eta_dot_h = eta_dot + rng.normal(size=eta_dot.shape) * 0.5
    own = np.concatenate([formation_coords(eta, H), eta_dot], axis=1)
    heard = np.concatenate([formation_coords(eta_h, H), eta_dot_h], axis=1)
    ref = K.law_k(recv, send, own, heard, 0.7, 0.4, 0.2, 0.5, n)
    books_ref = np.zeros(n * n, dtype=np.int64)
    K.count_edges_k(recv, send, n, books_ref)
    books = np.zeros(n * n, dtype=np.int64)
    got = K.sim_law_k(recv, send, eta, eta_dot, eta_h, eta_dot_h, H, 0.7, 0.4, 0.2, 0.5, books)
    assert np.array_equal(got, ref) and np.array_equal(books, books_ref) and books.sum() == len(recv)
    none = K.sim_law_k(recv, send, eta, eta_dot, eta_h, eta_dot_h, H, 0.7, 0.4, 0.2, 0.5, np.zeros(0, dtype=np.int64))
    assert np.array_equal(none, ref)
    mixed = K.sim_law_k(recv, send, eta, eta_dot, eta, eta_dot, H, 0.7, 0.4, 0.2, 0.5, np.zeros(0, dtype=np.int64))
    assert not np.allclose(mixed, ref, rtol=1e-6, atol=1e-6)


def test_step_kernel_matches_the_numpy_integrator(states):
    eta, eta_dot, rng = states
    u = rng.normal(size=eta.shape) * 3
    for lim in (Limits(), Limits(max_speed_mps=1.0, max_rate_rad_s=0.2, max_accel_mps2=0.5, max_pitch_rad=1.0)):
        ref = step(eta, eta_dot, u, 0.05, lim)
        got = K.step_k(
            eta, eta_dot, u, 0.05, lim.max_speed_mps, lim.max_rate_rad_s, lim.max_accel_mps2, lim.max_pitch_rad
        )
        np.testing.assert_allclose(got[0], ref[0], rtol=0, atol=1e-14)
        np.testing.assert_allclose(got[1], ref[1], rtol=0, atol=1e-14)


def test_one_vehicle_gives_the_same_bits_as_many(states):
    eta, eta_dot, rng = states
    ew, edw = K.wire_view_k(eta, eta_dot)
    u = rng.normal(size=eta.shape)
    ne, nv = K.step_k(eta, eta_dot, u, 0.02, 2.0, 0.5, math.inf, 1.4)
    for i in range(0, len(eta), 7):
        a, b = K.wire_view_k(eta[i : i + 1], eta_dot[i : i + 1])
        assert np.array_equal(a[0], ew[i]) and np.array_equal(b[0], edw[i])
        c, d = K.step_k(eta[i : i + 1], eta_dot[i : i + 1], u[i : i + 1], 0.02, 2.0, 0.5, math.inf, 1.4)
        assert np.array_equal(c[0], ne[i]) and np.array_equal(d[0], nv[i])

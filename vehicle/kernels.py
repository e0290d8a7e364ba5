"""Compiled kernels of the hot path: the wire round trip, the consensus law, the integrator, the range test.

One implementation, called by the in-process simulator (all vehicles at once) and by each vehicle
process (itself and its neighbours), so lockstep runs of both agree bit for bit.  They are loops of
scalar IEEE arithmetic and libm calls compiled by numba (no fast-math, no SVML vector maths), so a
value does not depend on how many others are computed with it.  The numpy functions of
``kinematics``, ``consensus`` and ``dynamics`` are the readable reference; tests hold the kernels to
them.

Shapes: eta, eta_dot (N, 6); stacked law state (N, 12) = [p - H, Theta, eta_dot]; wire fields (N, 13)
= x, y, z, q (w, x, y, z), nu as float32 values.

A vehicle's whole step is one call (``control_k``: the ideal link on the frames held, the law, the
integrator and the book-keeping); the MAVLink side is compiled in ``vehicle.framing``.
"""

from __future__ import annotations

import vehicle.jitenv  # noqa: F401 - before numba: scalar libm, a cheap BLAS probe (see there)

# isort: split
import math
from typing import Callable, NamedTuple

import numpy as np
from numba import njit

__all__ = [
    "StepParams",
    "count_kernel_loads",
    "to_wire_k",
    "from_wire_k",
    "wire_view_k",
    "law_k",
    "law_rows_k",
    "sim_law_k",
    "step_k",
    "edges_in_range_k",
    "settle_ideal_k",
    "control_k",
    "count_edges_k",
    "KERNELS",
    "warm_up",
]


class StepParams(NamedTuple):
    """What a vehicle's step needs besides its state: the gains of eq. (1.2), the step (s) and the limits
    (inf: none).  A tuple of floats, so a compiled kernel reads it by name at no cost."""

    a: float
    b: float
    chi_x: float
    chi_v: float
    h_s: float
    max_speed_mps: float
    max_rate_rad_s: float
    max_accel_mps2: float
    max_pitch_rad: float


_PI = math.pi
_TWO_PI = 2.0 * math.pi


@njit(cache=True)
def _wrap(a):
    w = (a + _PI) % _TWO_PI - _PI  # [-pi, pi)
    return _PI if w == -_PI else w


@njit(cache=True)
def to_wire_k(eta, eta_dot):
    """(N, 13) float32: position, quaternion of the ZYX Euler angles, body velocities nu = J^-1 eta_dot."""
    n = eta.shape[0]
    out = np.empty((n, 13), dtype=np.float32)
    for i in range(n):
        phi, th, psi = eta[i, 3], eta[i, 4], eta[i, 5]
        cr, sr = math.cos(phi * 0.5), math.sin(phi * 0.5)
        cp, sp = math.cos(th * 0.5), math.sin(th * 0.5)
        cy, sy = math.cos(psi * 0.5), math.sin(psi * 0.5)
        out[i, 0], out[i, 1], out[i, 2] = eta[i, 0], eta[i, 1], eta[i, 2]
        out[i, 3] = cr * cp * cy + sr * sp * sy
        out[i, 4] = sr * cp * cy - cr * sp * sy
        out[i, 5] = cr * sp * cy + sr * cp * sy
        out[i, 6] = cr * cp * sy - sr * sp * cy
        c1, s1 = math.cos(phi), math.sin(phi)
        c2, s2 = math.cos(th), math.sin(th)
        c3, s3 = math.cos(psi), math.sin(psi)
        r00, r01, r02 = c3 * c2, -s3 * c1 + c3 * s2 * s1, s3 * s1 + c3 * c1 * s2
        r10, r11, r12 = s3 * c2, c3 * c1 + s1 * s2 * s3, -c3 * s1 + s2 * s3 * c1
        r20, r21, r22 = -s2, c2 * s1, c2 * c1
        vx, vy, vz = eta_dot[i, 0], eta_dot[i, 1], eta_dot[i, 2]
        out[i, 7] = r00 * vx + r10 * vy + r20 * vz  # R^T v
        out[i, 8] = r01 * vx + r11 * vy + r21 * vz
        out[i, 9] = r02 * vx + r12 * vy + r22 * vz
        dphi, dth, dpsi = eta_dot[i, 3], eta_dot[i, 4], eta_dot[i, 5]
        out[i, 10] = dphi - s2 * dpsi  # T_Theta^-1 Theta_dot
        out[i, 11] = c1 * dth + c2 * s1 * dpsi
        out[i, 12] = -s1 * dth + c2 * c1 * dpsi
    return out


@njit(cache=True)
def from_wire_k(f):
    """(eta_hat, eta_dot_hat), each (N, 6), rebuilt from wire fields (N, 13) as a receiver does.

    Pass float64 (holding the float32 values exactly): one specialisation for every caller.
    """
    n = f.shape[0]
    eta = np.empty((n, 6))
    ed = np.empty((n, 6))
    for i in range(n):
        w, x, y, z = float(f[i, 3]), float(f[i, 4]), float(f[i, 5]), float(f[i, 6])
        nq = math.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w / nq, x / nq, y / nq, z / nq
        phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        s = 2.0 * (w * y - z * x)
        th = math.asin(min(1.0, max(-1.0, s)))
        psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        eta[i, 0], eta[i, 1], eta[i, 2] = float(f[i, 0]), float(f[i, 1]), float(f[i, 2])
        eta[i, 3], eta[i, 4], eta[i, 5] = phi, th, psi
        c1, s1 = math.cos(phi), math.sin(phi)
        c2, s2 = math.cos(th), math.sin(th)
        c3, s3 = math.cos(psi), math.sin(psi)
        u, v, ww = float(f[i, 7]), float(f[i, 8]), float(f[i, 9])
        ed[i, 0] = c3 * c2 * u + (-s3 * c1 + c3 * s2 * s1) * v + (s3 * s1 + c3 * c1 * s2) * ww
        ed[i, 1] = s3 * c2 * u + (c3 * c1 + s1 * s2 * s3) * v + (-c3 * s1 + s2 * s3 * c1) * ww
        ed[i, 2] = -s2 * u + c2 * s1 * v + c2 * c1 * ww
        p, q, r = float(f[i, 10]), float(f[i, 11]), float(f[i, 12])
        t2 = s2 / c2
        ed[i, 3] = p + s1 * t2 * q + c1 * t2 * r
        ed[i, 4] = c1 * q - s1 * r
        ed[i, 5] = s1 / c2 * q + c1 / c2 * r
    return eta, ed


@njit(cache=True)
def wire_view_k(eta, eta_dot):
    # always float64 into from_wire_k: a float32 specialisation computes differently
    return from_wire_k(to_wire_k(eta, eta_dot).astype(np.float64))


@njit(cache=True)
def _sig(s, rho):
    if s == 0.0:
        return 0.0
    return math.copysign(math.pow(abs(s), rho), s)


@njit(cache=True, inline="always")
def _add_edge(u, i, j, own, heard, a, b, chi_x, chi_v):
    """u[i] += the term of eq. (1.2) of edge (i <- j): a sig(x_j - x_i)^chi_x + b sig(v_j - v_i)^chi_v
    (attitude differences wrapped).  The law's one formula: law_k and law_rows_k both add it."""
    for k in range(6):
        dx = heard[j, k] - own[i, k]
        if k >= 3:
            if dx > _PI:
                dx -= _TWO_PI
            elif dx <= -_PI:
                dx += _TWO_PI
        dv = heard[j, 6 + k] - own[i, 6 + k]
        u[i, k] += a * _sig(dx, chi_x) + b * _sig(dv, chi_v)


@njit(cache=True)
def law_k(recv, send, own, heard, a, b, chi_x, chi_v, n):
    """u (n, 6) of eq. (1.2): for each edge (recv <- send), in edge order, add
    a sig(x_j - x_i)^chi_x + b sig(v_j - v_i)^chi_v (attitude differences wrapped)."""
    u = np.zeros((n, 6))
    for e in range(recv.shape[0]):
        _add_edge(u, recv[e], send[e], own, heard, a, b, chi_x, chi_v)
    return u


@njit(cache=True)
def law_rows_k(recv, send, own, heard, gains, n):
    """law_k with each receiver's own gains: gains (n, 4) rows (a, b, chi_x, chi_v) (a batch of swarms
    whose gains differ, sim.engine.simulate_batch); the same terms in the same order."""
    u = np.zeros((n, 6))
    for e in range(recv.shape[0]):
        i = recv[e]
        _add_edge(u, i, send[e], own, heard, gains[i, 0], gains[i, 1], gains[i, 2], gains[i, 3])
    return u


@njit(cache=True, inline="always")
def _stacked(eta, eta_dot, offsets_m):
    """[p - H, Theta, eta_dot] (N, 12): the law's state, as ``consensus.formation_coords`` and a
    vehicle's ``control_k`` make it (the same subtraction, so the same value to the bit)."""
    n = eta.shape[0]
    x = np.empty((n, 12))
    for i in range(n):
        for k in range(3):
            x[i, k] = eta[i, k] - offsets_m[i, k]
        for k in range(3, 6):
            x[i, k] = eta[i, k]
        for k in range(6):
            x[i, 6 + k] = eta_dot[i, k]
    return x


@njit(cache=True)
def sim_law_k(recv, send, eta, eta_dot, eta_w, eta_dot_w, offsets_m, a, b, chi_x, chi_v, counts):
    """The simulator's step of the law in one call: ``law_k`` between each receiver's own state (eta,
    eta_dot) and each sender's as heard (its wire view, eta_w, eta_dot_w), both less their offsets
    (N, 3), and, if ``counts`` has N x N entries, each edge counted in counts[recv * N + send] (an
    ideal link's books: ``count_edges_k``).  Four numpy calls and two kernels a step were a third of a
    small swarm's step in Python glue."""
    n = eta.shape[0]
    own = _stacked(eta, eta_dot, offsets_m)
    heard = _stacked(eta_w, eta_dot_w, offsets_m)
    u = np.zeros((n, 6))
    books = counts.shape[0] == n * n
    for e in range(recv.shape[0]):
        i, j = recv[e], send[e]
        _add_edge(u, i, j, own, heard, a, b, chi_x, chi_v)
        if books:
            counts[i * n + j] += 1
    return u


@njit(cache=True)
def step_k(eta, eta_dot, u, h_s, max_speed_mps, max_rate_rad_s, max_accel_mps2, max_pitch_rad):
    """Semi-implicit Euler step of eq. (1.1) over h_s (s) under the limits (inf = none): ||u[0:3]|| to
    max_accel_mps2, ||eta_dot[0:3]|| to max_speed_mps, each Euler rate to max_rate_rad_s, |pitch| to
    max_pitch_rad.  New (eta, eta_dot), each (N, 6)."""
    n = eta.shape[0]
    ne = np.empty((n, 6))
    nv = np.empty((n, 6))
    for i in range(n):
        ax, ay, az = u[i, 0], u[i, 1], u[i, 2]
        an = math.sqrt(ax * ax + ay * ay + az * az)
        if an > max_accel_mps2:
            sc = max_accel_mps2 / an
            ax, ay, az = ax * sc, ay * sc, az * sc
        vx, vy, vz = eta_dot[i, 0] + h_s * ax, eta_dot[i, 1] + h_s * ay, eta_dot[i, 2] + h_s * az
        sp = math.sqrt(vx * vx + vy * vy + vz * vz)
        if sp > max_speed_mps:
            sc = max_speed_mps / sp
            vx, vy, vz = vx * sc, vy * sc, vz * sc
        nv[i, 0], nv[i, 1], nv[i, 2] = vx, vy, vz
        for k in range(3, 6):
            w = eta_dot[i, k] + h_s * u[i, k]
            nv[i, k] = min(max_rate_rad_s, max(-max_rate_rad_s, w))
        for k in range(6):
            ne[i, k] = eta[i, k] + h_s * nv[i, k]
        ne[i, 3] = _wrap(ne[i, 3])
        ne[i, 5] = _wrap(ne[i, 5])
        if abs(ne[i, 4]) > max_pitch_rad:
            ne[i, 4] = max_pitch_rad if ne[i, 4] > 0 else -max_pitch_rad
            if (nv[i, 4] > 0) == (ne[i, 4] > 0) and nv[i, 4] != 0.0:
                nv[i, 4] = 0.0
    return ne, nv


@njit(cache=True, inline="always")
def _within(ax, ay, az, bx, by, bz, r2):
    """The range test of the simulator and of every vehicle: the heard sender a within sqrt(r2) of the
    receiver b, compared squared (one definition, so both decide alike to the bit)."""
    dx = ax - bx
    dy = ay - by
    dz = az - bz
    return dx * dx + dy * dy + dz * dz <= r2


@njit(cache=True)
def edges_in_range_k(recv, send, p_own, p_heard, range_m):
    """Mask of the candidate edges (recv <- send) whose heard sender is within range_m[e] (m, each
    edge its own range) of the receiver."""
    n = recv.shape[0]
    out = np.empty(n, dtype=np.bool_)
    for e in range(n):
        i, j = recv[e], send[e]
        r = range_m[e]
        out[e] = _within(p_heard[j, 0], p_heard[j, 1], p_heard[j, 2], p_own[i, 0], p_own[i, 1], p_own[i, 2], r * r)
    return out


@njit(cache=True)
def count_edges_k(recv, send, n, counts):
    """counts[recv[e] * n + send[e]] += 1 for every edge e (the per-pair books of an ideal link, a step at
    a time, without an N x N array made per step)."""
    for e in range(recv.shape[0]):
        counts[recv[e] * n + send[e]] += 1


@njit(cache=True)
def control_k(
    eta,
    eta_dot,
    t_k,
    offset_own_m,
    cur_usec,
    cur_fields,
    offsets_m,
    now_us,
    stale_us,
    params,
    aoi,
    aoi_ring,
    aoi_lag,
    row,
    lag_s,
    sample,
    held_usec,
    held_slot,
    held_fields,
    n_held,
    range_from_m,
    delivered,
    out_of_range,
    newest,
    silence_us,
):
    """One vehicle's step on the states it holds, in one call.  First the ideal link on the n_held frames
    held (held_*[:n_held]: settle_ideal_k with range_from_m (slots,), each sender's range to this
    receiver; the frames still held moved to the front; none for other links),
    then: the senders (slots) whose current state
    is at most stale_us old, their states rebuilt from the wire fields (from_wire_k), eq. (1.2) summed
    in slot order (law_k), the integrator (step_k), with ``params`` (a StepParams).  offset_own_m (3,) is
    this vehicle's H, offsets_m (slots, 3) every sender's.

    Book-keeping in the same call: each used state's age (s) goes to the age-of-information tallies
    aoi (3, slots: count, sum, max) and to aoi_ring[row] (NaN for slots not used), lag_s (how late the
    step ran, real time) to aoi_lag[row]; sample (13,) gets (t_k, eta, eta_dot) before the step.
    silence_us (slots,) keeps the longest each sender heard once (``newest``: its newest sample's time,
    -1 before any) has gone unheard.
    Returns (eta, eta_dot) after the step, the number of neighbours used, the number of frames held."""
    for j in range(newest.shape[0]):
        if newest[j] >= 0 and now_us - newest[j] > silence_us[j]:
            silence_us[j] = now_us - newest[j]
    if n_held:
        keep = settle_ideal_k(
            held_usec[:n_held],
            held_slot[:n_held],
            held_fields[:n_held],
            now_us,
            eta,
            range_from_m,
            cur_usec,
            cur_fields,
            delivered,
            out_of_range,
        )
        n_held = 0
        for i in range(keep.shape[0]):
            if keep[i]:
                held_usec[n_held] = held_usec[i]
                held_slot[n_held] = held_slot[i]
                for k in range(13):
                    held_fields[n_held, k] = held_fields[i, k]
                n_held += 1
    n = cur_usec.shape[0]
    sample[0] = t_k
    for k in range(6):
        sample[1 + k] = eta[k]
        sample[7 + k] = eta_dot[k]
    m = 0
    for j in range(n):
        if cur_usec[j] >= 0 and now_us - cur_usec[j] <= stale_us:
            m += 1
    sel = np.empty(m, dtype=np.int64)
    f = np.empty((m, 13))
    r = 0
    for j in range(n):
        aoi_ring[row, j] = np.nan
        if cur_usec[j] >= 0 and now_us - cur_usec[j] <= stale_us:
            sel[r] = j
            for k in range(13):
                f[r, k] = cur_fields[j, k]
            r += 1
    aoi_lag[row] = lag_s
    e_nb, ed_nb = from_wire_k(f)
    own = np.empty((1, 12))
    for k in range(3):
        own[0, k] = eta[k] - offset_own_m[k]
    for k in range(3, 6):
        own[0, k] = eta[k]
    for k in range(6):
        own[0, 6 + k] = eta_dot[k]
    heard = np.empty((m, 12))
    for r in range(m):
        j = sel[r]
        for k in range(3):
            heard[r, k] = e_nb[r, k] - offsets_m[j, k]
        for k in range(3, 6):
            heard[r, k] = e_nb[r, k]
        for k in range(6):
            heard[r, 6 + k] = ed_nb[r, k]
        a = (now_us - cur_usec[j]) * 1e-6
        aoi[0, j] += 1.0
        aoi[1, j] += a
        if a > aoi[2, j]:
            aoi[2, j] = a
        aoi_ring[row, j] = a
    p = params
    u = law_k(np.zeros(m, dtype=np.int64), np.arange(m), own, heard, p.a, p.b, p.chi_x, p.chi_v, 1)
    ne, nv = step_k(
        eta.reshape(1, 6),
        eta_dot.reshape(1, 6),
        u,
        p.h_s,
        p.max_speed_mps,
        p.max_rate_rad_s,
        p.max_accel_mps2,
        p.max_pitch_rad,
    )
    return ne[0], nv[0], m, n_held


@njit(cache=True)
def settle_ideal_k(
    p_usec, p_slot, p_fields, now_us, p_own, range_from_m, cur_usec, cur_fields, delivered, out_of_range
):
    """An ideal link at a step: every held frame sampled by now_us is delivered if its sender was within
    range_from_m[slot] (m, that sender's range to this receiver) of the receiver (p_own), else counted
    out of range; the newest delivered per slot becomes its current state.  The range test is the
    simulator's (_within).  Returns the mask of frames still held."""
    n = p_usec.shape[0]
    keep = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        if p_usec[i] > now_us:
            keep[i] = True
            continue
        s = p_slot[i]
        r = range_from_m[s]
        if not _within(p_fields[i, 0], p_fields[i, 1], p_fields[i, 2], p_own[0], p_own[1], p_own[2], r * r):
            out_of_range[s] += 1
            continue
        delivered[s] += 1
        if p_usec[i] > cur_usec[s]:
            cur_usec[s] = p_usec[i]
            for k in range(13):
                cur_fields[s, k] = p_fields[i, k]
    return keep


@njit(cache=True)
def ring_lags_k(ring, count, now_us, at_us):
    """``now_us * 1e-6 - at_us[i] * 1e-6`` (s) for each i into ``ring`` (a loopstats.Ring's values) from
    position ``count`` on, round; returns the new count (the step's delivery errors in one call, not
    five numpy operations on a cold cache)."""
    size = ring.shape[0]
    t_s = now_us * 1e-6
    for i in range(at_us.shape[0]):
        ring[(count + i) % size] = t_s - at_us[i] * 1e-6
    return count + at_us.shape[0]


KERNELS = (
    "to_wire_k",
    "from_wire_k",
    "wire_view_k",
    "law_k",
    "law_rows_k",
    "sim_law_k",
    "step_k",
    "edges_in_range_k",
    "settle_ideal_k",
    "control_k",
    "count_edges_k",
    "ring_lags_k",
)


_LOADS: list[int] = []  # [count]: once count_kernel_loads has installed its listener


def count_kernel_loads() -> Callable[[], int]:
    """From now on, count the times this process takes numba's compiler lock: compiling a kernel or
    loading it from the on-disk cache takes it (a few times each, and tens of milliseconds of CPU); a
    call to a kernel loaded already never does.  A vehicle forked warm takes it none: a load mid-run is
    a stall at a deadline.  Returns a reader of the count since the first call."""
    if not _LOADS:
        from numba.core import event

        class Loads(event.Listener):
            def on_start(self, ev) -> None:
                _LOADS[0] += 1

            def on_end(self, ev) -> None:
                pass

        _LOADS.append(0)
        event.register("numba:compiler_lock", Loads())
    return lambda: _LOADS[0]


def warm_up() -> None:
    """Compile (or load from the cache) every kernel once; the orchestrator calls it before spawning
    when the cache is cold, so forty children do not all compile at once."""
    eta = np.zeros((2, 6))
    f = to_wire_k(eta, eta)
    from_wire_k(f.astype(np.float64))
    wire_view_k(eta, eta)
    idx = np.zeros(1, dtype=np.int64)
    law_k(idx, idx + 1, np.zeros((2, 12)), np.zeros((2, 12)), 1.0, 1.0, 0.3, 0.3, 2)
    law_rows_k(idx, idx + 1, np.zeros((2, 12)), np.zeros((2, 12)), np.ones((2, 4)), 2)
    for books in (np.zeros(0, dtype=np.int64), np.zeros(4, dtype=np.int64)):
        sim_law_k(idx, idx + 1, eta, eta, eta, eta, np.zeros((2, 3)), 1.0, 1.0, 0.3, 0.3, books)
    step_k(eta, eta, eta, 0.02, math.inf, math.inf, math.inf, 1.0)
    edges_in_range_k(idx, idx + 1, np.zeros((2, 3)), np.zeros((2, 3)), np.ones(1))
    count_edges_k(idx.astype(np.intp), idx.astype(np.intp) + 1, 2, np.zeros(4, dtype=np.int64))
    z = np.zeros(2, dtype=np.int64)
    tus, slots, fields = np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64), np.zeros((1, 13))
    settle_ideal_k(
        tus, slots, fields, 0, np.zeros(3), np.full(2, math.inf), z.copy(), np.zeros((2, 13)), z.copy(), z.copy()
    )
    unit_q = np.zeros((2, 13))
    unit_q[:, 3] = 1.0
    control_k(
        np.zeros(6),
        np.zeros(6),
        0.0,
        np.zeros(3),
        np.array([0, -1]),
        unit_q,
        np.zeros((2, 3)),
        0,
        1e6,
        StepParams(1.0, 1.0, 0.3, 0.3, 0.02, math.inf, math.inf, math.inf, 1.0),
        np.zeros((3, 2)),
        np.zeros((1, 2), dtype=np.float32),
        np.zeros(1),
        0,
        0.0,
        np.zeros(13),
        np.zeros(1, dtype=np.int64),
        np.zeros(1, dtype=np.int64),
        unit_q[:1].copy(),
        1,
        np.full(2, math.inf),
        z.copy(),
        z.copy(),
        np.array([0, -1]),
        z.copy(),
    )
    ring_lags_k(np.zeros(4), 0, 1.0, np.zeros(2, dtype=np.int64))

"""The general link model compiled, for many directed pairs at once: one frame's fate at every receiver.

``link.model.LinkReceiver`` decides one frame at one receiver in Python (~7 us).  A comms stack that
emulates the link out of process (``swarm_emu.stack.channel``) decides every frame at every other
vehicle: at 40 vehicles x 50 Hz that is 78,000 decisions a second, more than one Python process can
make and send.  ``LinkTable`` makes them in one compiled call per frame, with the same parameters
(overrides applied, per pair), the same random streams (``link.model.pair_stream``, six uniforms per
frame whatever its fate), the same Gilbert-Elliott chains, modems, faults and order of operations, so
its fates and delays are LinkReceiver's to the bit (tests hold the two equal).  Scalar IEEE arithmetic
and libm calls (no SVML, as in ``vehicle.kernels``).

    LinkTable(spec, ids).decide(src, t_send_s, nbytes, p_src, p_dst, dst_idx)
        -> (reason codes into link.model.REASONS, delay_s, copy_s): for the receivers ids[dst_idx],
           delay_s NaN when dropped, copy_s the extra delay of a duplicate (NaN: none)
"""

from __future__ import annotations

import vehicle.jitenv  # noqa: F401 - before numba: scalar libm, a cheap BLAS probe (see there)

# isort: split
import math
from typing import cast

import numpy as np
from numba import njit

from link.model import (
    DROP_FAULTS,
    JITTER_DISTRIBUTIONS,
    LOSS_MODELS,
    REASONS,
    U_PER_FRAME,
    LinkParams,
    LinkSpec,
    Modem,
    pair_stream,
)

__all__ = ["LinkTable", "decide_k", "fate_k", "row", "warm_up"]

_B = 64  # frames of uniforms held per pair (the stream is the same however it is drawn: one double each)
# parameter table columns
_RANGE, _BASE, _JIT, _DIST, _SOUND, _LOSS, _P, _R, _LBAD, _LGOOD, _LSTART, _LAT, _RATE, _QUEUE, _NCOL = range(15)
_FAULT = {"blackout": 0, "partition": 1, "one_way": 2, "loss_burst": 3, "delay_spike": 4, "reorder": 5, "duplicate": 6}
_R_DELIVERED, _R_OOR, _R_LOST, _R_QFULL, _R_BURST = (
    REASONS.index(r) for r in ("delivered", "out_of_range", "lost", "queue_full", "loss_burst")
)
_PARETO_A = 3.0
_PARETO_MEAN = 1.0 / (_PARETO_A - 1.0)
_PARETO_STD = math.sqrt(_PARETO_A / ((_PARETO_A - 1.0) ** 2 * (_PARETO_A - 2.0)))
_SQRT_075 = math.sqrt(0.75)
assert [REASONS.index(k) for k in DROP_FAULTS] == [REASONS.index("blackout") + i for i in range(3)]
_R_DROP0 = REASONS.index("blackout")  # blackout, partition, one_way: codes _R_DROP0 + fault code


@njit(cache=True)
def _normal(u1, u2):
    return math.sqrt(-2.0 * math.log(1.0 - u1)) * math.cos(2.0 * math.pi * u2)


@njit(cache=True)
def _pareto(u3):
    return ((1.0 - u3) ** (-1.0 / _PARETO_A) - 1.0 - _PARETO_MEAN) / _PARETO_STD


@njit(cache=True)
def _jitter(code, u1, u2, u3):
    if code == 0:
        return 2.0 * u1 - 1.0
    if code == 1:
        return _normal(u1, u2)
    if code == 2:
        return _pareto(u3)
    return 0.5 * _normal(u1, u2) + _SQRT_075 * _pareto(u3)


@njit(cache=True)
def fate_k(
    prm, p, bad, u_loss, u_ge, u1, u2, u3, u_fault, t, dist, d2, serial, qfull, fkind, fwin, fprob, fextra, fmask, col
):
    """One frame's fate at one receiver, LinkReceiver.decide's order of operations: parameter row ``p``
    of ``prm``, the pair's Gilbert-Elliott state ``bad``, its six uniforms, the send time ``t`` (s), the
    distance (m, and squared), the modem's serialisation delay (s) or a full queue, and the faults
    (fmask[f, col]: fault f hits this pair).  Returns (reason code, delay s, duplicate delay s, bad):
    delays NaN when there are none."""
    nan = np.nan
    if qfull:  # (before the loss model: a frame the modem refused moves no chain)
        return _R_QFULL, nan, nan, bad
    rng_m = prm[p, _RANGE]
    model = int(prm[p, _LOSS])
    lost = 0  # 0 kept, 1 lost, 2 loss_burst
    if model == 1:  # bernoulli
        lost = 1 if u_loss < prm[p, _P] else 0
    elif model == 2:  # gilbert-elliott
        if bad:
            lost = 1 if u_loss < prm[p, _LBAD] else 0
            bad = u_ge >= prm[p, _R]
        else:
            lost = 1 if u_loss < prm[p, _LGOOD] else 0
            bad = u_ge < prm[p, _P]
    elif model == 3:  # range ramp
        lo = prm[p, _LSTART]
        if not (dist <= lo or dist > rng_m):
            lost = 1 if u_loss < prm[p, _LAT] * (dist - lo) / (rng_m - lo) else 0
    spike = 0.0
    copy = nan
    for f in range(fkind.shape[0]):
        if not (fwin[f, 0] <= t < fwin[f, 1] and fmask[f, col]):
            continue
        kind = fkind[f]
        if kind <= 2:
            return _R_DROP0 + kind, nan, nan, bad
        if kind == 4:
            spike += fextra[f]
        elif kind == 3:
            if lost == 0 and u_fault < fprob[f]:
                lost = 2
        elif (u_fault * 4096.0) % 1.0 < fprob[f]:
            if kind == 5:
                spike += fextra[f]
            else:
                copy = fextra[f] * 1e-3
    if d2 > rng_m * rng_m:
        return _R_OOR, nan, nan, bad
    if lost:
        return (_R_LOST if lost == 1 else _R_BURST), nan, nan, bad
    jit_ms = prm[p, _JIT]
    jit = 0.0 if jit_ms == 0.0 else _jitter(int(prm[p, _DIST]), u1, u2, u3) * jit_ms
    dl = serial + (prm[p, _BASE] + spike + jit) * 1e-3
    sound = prm[p, _SOUND]
    if not math.isnan(sound):
        dl += dist / sound
    return _R_DELIVERED, max(dl, serial), copy, bad


@njit(cache=True)
def decide_k(
    s,
    dis,
    t,
    psrc,
    pdst,
    buf,
    pos,
    bad,
    pidx,
    prm,
    serial,
    qfull,
    fkind,
    fwin,
    fprob,
    fextra,
    fmask,
    reason,
    delay,
    copy,
):
    """Decide the frame of sender index ``s`` sent at ``t`` at receivers ``dis``: reason codes, delays and
    duplicate delays into the outputs.  False (nothing done) if a pair's uniforms must be drawn first.
    fmask (faults, n * n): fault f hits pair (s, d) at column s * n + d."""
    m = dis.shape[0]
    n = pos.shape[1]
    for e in range(m):
        if pos[s, dis[e]] >= buf.shape[2]:
            return False
    for e in range(m):
        d = dis[e]
        k = pos[s, d]
        pos[s, d] = k + 1
        dx, dy, dz = psrc[0] - pdst[e, 0], psrc[1] - pdst[e, 1], psrc[2] - pdst[e, 2]
        d2 = dx * dx + dy * dy + dz * dz
        reason[e], delay[e], copy[e], bad[s, d] = fate_k(
            prm,
            pidx[s, d],
            bad[s, d],
            buf[s, d, k, 0],
            buf[s, d, k, 1],
            buf[s, d, k, 2],
            buf[s, d, k, 3],
            buf[s, d, k, 4],
            buf[s, d, k, 5],
            t,
            math.sqrt(d2),
            d2,
            serial[e],
            qfull[e],
            fkind,
            fwin,
            fprob,
            fextra,
            fmask,
            s * n + d,
        )
    return True


def row(prm: LinkParams) -> list[float]:
    d, lo = prm.delay, prm.loss
    nan = math.nan
    return [
        prm.range_m,
        d.base_ms,
        d.jitter_ms,
        JITTER_DISTRIBUTIONS.index(d.distribution) if d.distribution is not None else 0,
        nan if d.sound_speed_mps is None else d.sound_speed_mps,
        LOSS_MODELS.index(lo.model),
        *(nan if v is None else v for v in (lo.p, lo.r, lo.loss_bad, lo.loss_good, lo.loss_start_m, lo.loss_at_range)),
        nan if prm.bit_rate_bps is None else prm.bit_rate_bps,
        nan if prm.queue_frames is None else prm.queue_frames,
    ]


class LinkTable:
    """Every directed pair of ``ids`` under ``spec``: parameters, random streams, Gilbert-Elliott states,
    modems and faults as arrays, for ``decide_k``."""

    def __init__(self, spec: LinkSpec, ids):
        assert list(JITTER_DISTRIBUTIONS) == ["uniform", "normal", "pareto", "paretonormal"]
        assert list(LOSS_MODELS) == ["none", "bernoulli", "gilbert-elliott", "range"]
        self.spec, self.ids = spec, [int(v) for v in ids]
        self.index = {v: i for i, v in enumerate(self.ids)}
        n = len(self.ids)
        rows: list[LinkParams] = []
        self.pidx = np.zeros((n, n), dtype=np.int64)
        for i, a in enumerate(self.ids):
            for j, b in enumerate(self.ids):
                p = spec.params(a, b)
                if p not in rows:
                    rows.append(p)
                self.pidx[i, j] = rows.index(p)
        self.params = rows
        self.prm = np.array([row(p) for p in rows], dtype=np.float64).reshape(len(rows), _NCOL)
        self.modem_rows = {k for k, p in enumerate(rows) if p.bit_rate_bps is not None}
        self.modems: dict[tuple[int, int], Modem] = {}
        faults = spec.faults
        self.fkind = np.array([_FAULT[f.kind] for f in faults], dtype=np.int64)
        self.fwin = np.array([[f.t0_s, f.t1_s] for f in faults], dtype=np.float64).reshape(len(faults), 2)
        self.fprob = np.array([f.loss for f in faults], dtype=np.float64)
        self.fextra = np.array([f.extra_delay_ms for f in faults], dtype=np.float64)
        self.fmask = np.zeros((len(faults), n * n), dtype=np.bool_)  # (fault, s * n + d)
        for k, f in enumerate(faults):
            for a, b in f.pairs:
                if a in self.index and b in self.index:
                    self.fmask[k, self.index[a] * n + self.index[b]] = True
        self.buf = np.zeros((n, n, _B, U_PER_FRAME))
        self.pos = np.full((n, n), _B, dtype=np.int64)
        self.bad = np.zeros((n, n), dtype=np.bool_)
        self._streams: dict[tuple[int, int], np.random.Generator] = {}

    def _draw(self, s: int, dis: np.ndarray) -> None:
        for d in dis[self.pos[s, dis] >= _B].tolist():
            key = (s, d)
            rng = self._streams.get(key)
            if rng is None:
                rng = self._streams[key] = pair_stream(self.spec.seed, self.ids[s], self.ids[d])
            self.buf[s, d] = rng.random((_B, U_PER_FRAME))
            self.pos[s, d] = 0

    def _modem(self, s: int, dis: np.ndarray, t_send_s: float, nbytes: int) -> tuple[np.ndarray, np.ndarray]:
        m = dis.shape[0]
        serial, qfull = np.zeros(m), np.zeros(m, dtype=np.bool_)
        for e, d in enumerate(dis.tolist()):
            k = int(self.pidx[s, d])
            if k in self.modem_rows:
                p = self.params[k]
                modem = self.modems.get((s, d))
                if modem is None:
                    modem = self.modems[(s, d)] = Modem()
                end = modem.transmit(t_send_s, nbytes * 8.0 / cast(float, p.bit_rate_bps), cast(int, p.queue_frames))
                if end is None:
                    qfull[e] = True
                else:
                    serial[e] = end - t_send_s
        return serial, qfull

    def decide(
        self, src: int, t_send_s: float, nbytes: int, p_src: np.ndarray, p_dst: np.ndarray, dis: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The frame of vehicle ``src`` sent at t_send_s (s), ``nbytes`` long, at the receivers ids[dis]
        (p_dst: their positions, (len(dis), 3) m): reason codes (into REASONS), delays (s) and duplicate
        delays (s; NaN: no copy)."""
        s, m = self.index[src], dis.shape[0]
        if self.modem_rows:
            serial, qfull = self._modem(s, dis, t_send_s, nbytes)
        else:
            serial, qfull = np.zeros(m), np.zeros(m, dtype=np.bool_)
        reason, delay, copy = np.empty(m, dtype=np.int64), np.empty(m), np.empty(m)
        args = (
            s,
            dis,
            float(t_send_s),
            p_src,
            p_dst,
            self.buf,
            self.pos,
            self.bad,
            self.pidx,
            self.prm,
            serial,
            qfull,
            self.fkind,
            self.fwin,
            self.fprob,
            self.fextra,
            self.fmask,
            reason,
            delay,
            copy,
        )
        if not decide_k(*args):
            self._draw(s, dis)
            decide_k(*args)
        return reason, delay, copy


def warm_up() -> None:
    """Compile ``decide_k`` (or load it from the cache) before the first frame comes."""
    t = LinkTable(LinkSpec(), [1, 2])
    dis = np.array([1], dtype=np.int64)
    t.decide(1, 0.0, 100, np.zeros(3), np.zeros((1, 3)), dis)

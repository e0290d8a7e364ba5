"""MAVLink 2 ODOMETRY framing, compiled: a vehicle's frames packed, and a poll's worth of frames
decoded, checked and admitted in one call each.

Forty vehicles at 50 Hz take in 78 000 frames a second; a few microseconds of Python per frame
(pymavlink's parser, the checks, the book-keeping) were most of what a vehicle process cost.  These
kernels do what pymavlink does, byte for byte (test_wire holds them to it): the packer writes the
frame pymavlink's encoder writes, the decoder accepts what pymavlink's parser accepts and rejects
the rest with the same reasons.  Anything that is not a MAVLink 2 ODOMETRY or HEARTBEAT frame (other
messages, MAVLink 1, garbage) is left to pymavlink (code OTHER).  ``signed_k`` turns an unsigned frame
into the frame that a signature is appended to (the signed flag set, the CRC made again).
"""

from __future__ import annotations

import vehicle.jitenv  # noqa: F401 - before numba: scalar libm, a cheap BLAS probe (see there)

# isort: split
import math
from typing import Sequence

import numpy as np
from numba import njit

from vehicle.kernels import to_wire_k

__all__ = [
    "END_TO_END",
    "cut",
    "laid",
    "pack",
    "odometry_k",
    "odometry_frame_k",
    "signed_k",
    "frames_k",
    "ingest_k",
    "receive_k",
    "missing_k",
    "KERNELS",
    "warm_up",
    "N_CODES",
    "OK",
    "OTHER",
    "BAD_CRC",
    "WRONG_FRAME",
    "NON_FINITE",
    "BAD_QUATERNION",
    "SINGULAR",
    "SYSID_MISMATCH",
    "OWN",
    "UNKNOWN_SENDER",
    "OLD",
    "HEARTBEAT",
    "FROM_FUTURE",
    "OVERSIZE",
    "FLOOD",
    "MAX_FRAME_BYTES",
    "budget_k",
]

# codes per frame (REASONS in vehicle.codec names the rejections)
(
    OK,
    OTHER,
    BAD_CRC,
    WRONG_FRAME,
    NON_FINITE,
    BAD_QUATERNION,
    SINGULAR,
    SYSID_MISMATCH,
    OWN,
    UNKNOWN_SENDER,
    OLD,
    HEARTBEAT,
    FROM_FUTURE,
    OVERSIZE,
    FLOOD,
) = range(15)
N_CODES = 15
MAX_FRAME_BYTES = 280  # the longest MAVLink 2 frame: 10 header + 255 payload + 2 CRC + 13 signature
_HEARTBEAT_ID = 0
_HEARTBEAT_LEN = 9
_ODO_ID = 331
_ODO_LEN = 233  # payload bytes, before MAVLink 2 trailing-zero truncation
_MAV_FRAME_LOCAL_NED = 1
_MAV_FRAME_BODY_FRD = 12
_SIN_89_9 = math.sin(math.radians(89.9))


def _crc_tables() -> np.ndarray:
    """Slicing-by-8 tables of MAVLink's CRC-16/MCRF4XX (X.25 step: tmp = b ^ crc_lo; tmp ^= tmp << 4;
    crc = crc >> 8 ^ tmp << 8 ^ tmp << 3 ^ tmp >> 4): T[0] for one byte, T[k] for a byte followed by k
    zero bytes.  4 KB; three times faster than a byte at a time."""
    t = np.zeros((8, 256), dtype=np.uint16)
    for b in range(256):
        tmp = (b ^ (b << 4)) & 0xFF
        t[0, b] = ((tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    for k in range(1, 8):
        for i in range(256):
            v = int(t[k - 1, i])
            t[k, i] = (v >> 8) ^ int(t[0, v & 0xFF])
    return t


_CRC_T = _crc_tables()


@njit(cache=True)
def _crc_x25(buf, lo, hi, crc):
    """MAVLink's CRC-16/MCRF4XX of buf[lo:hi], continuing from crc (slicing by 8)."""
    t = _CRC_T
    i = lo
    while i + 8 <= hi:
        c = crc ^ (np.int64(buf[i]) | (np.int64(buf[i + 1]) << 8))
        crc = (
            np.int64(t[7, c & 0xFF])
            ^ np.int64(t[6, c >> 8])
            ^ np.int64(t[5, buf[i + 2]])
            ^ np.int64(t[4, buf[i + 3]])
            ^ np.int64(t[3, buf[i + 4]])
            ^ np.int64(t[2, buf[i + 5]])
            ^ np.int64(t[1, buf[i + 6]])
            ^ np.int64(t[0, buf[i + 7]])
        )
        i += 8
    while i < hi:
        crc = (crc >> 8) ^ np.int64(t[0, (buf[i] ^ crc) & 0xFF])
        i += 1
    return crc


@njit(cache=True)
def odometry_k(buf, starts, lens, crc_extra):
    """Decode the frames buf[starts[i]:starts[i] + lens[i]] that are MAVLink 2 ODOMETRY or HEARTBEAT;
    crc_extra holds the two messages' CRC extras (ODOMETRY, HEARTBEAT).  A signed frame is decoded as
    an unsigned one: its signature is ``vehicle.signing``'s to check, before this is called.

    Returns (code, sysid, seq, time_usec, fields (M, 13) float64 holding the float32 values).  code is
    OK (an ODOMETRY), HEARTBEAT, a rejection (BAD_CRC, WRONG_FRAME, NON_FINITE, BAD_QUATERNION,
    SINGULAR: the checks of vehicle.codec.Decoder) or OTHER: anything else (MAVLink 1, other messages,
    short, garbage), for pymavlink's robust parser.  Little-endian hosts only (the float32
    view).
    """
    m = starts.shape[0]
    code = np.full(m, OTHER, dtype=np.int64)
    sysid = np.zeros(m, dtype=np.int64)
    seq = np.zeros(m, dtype=np.int64)
    tus = np.zeros(m, dtype=np.int64)
    fields = np.zeros((m, 13))
    scratch = np.zeros(52, dtype=np.uint8)
    f32 = scratch.view(np.float32)
    for i in range(m):
        a, n = starts[i], lens[i]
        if n < 12 or buf[a] != 0xFD or buf[a + 2] > 1:  # incompat_flags: none, or signed
            continue
        plen = np.int64(buf[a + 1])
        msgid = buf[a + 7] | (np.int64(buf[a + 8]) << 8) | (np.int64(buf[a + 9]) << 16)
        if n != plen + 12 + 13 * np.int64(buf[a + 2]):  # the 13 bytes of a signature, if signed
            continue
        if msgid == _HEARTBEAT_ID and plen <= _HEARTBEAT_LEN:
            extra = 1
        elif msgid == _ODO_ID and plen <= _ODO_LEN:
            extra = 0
        else:
            continue
        crc = _crc_x25(buf, a + 1, a + 10 + plen, 0xFFFF)
        crc = _crc_x25(crc_extra, extra, extra + 1, crc)
        sysid[i] = buf[a + 5]
        seq[i] = buf[a + 4]
        if crc != (buf[a + 10 + plen] | (np.int64(buf[a + 11 + plen]) << 8)):
            code[i] = BAD_CRC
            continue
        if extra == 1:
            code[i] = HEARTBEAT
            continue
        p = a + 10
        t = np.int64(0)
        for b in range(8):  # time_usec, little-endian; bytes past a truncated payload are zero
            if b < plen:
                t |= np.int64(buf[p + b]) << (8 * b)
        tus[i] = t
        if t < 0:  # a uint64 stamp of 2^63 us or more: ahead of any receiver's clock (pymavlink's answer too)
            code[i] = FROM_FUTURE
            continue
        for b in range(52):
            scratch[b] = buf[p + 8 + b] if 8 + b < plen else 0
        frame_id = buf[p + 228] if 228 < plen else 0
        child_id = buf[p + 229] if 229 < plen else 0
        finite = True
        for k in range(13):
            v = np.float64(f32[k])
            fields[i, k] = v
            if not math.isfinite(v):
                finite = False
        if frame_id != _MAV_FRAME_LOCAL_NED or child_id != _MAV_FRAME_BODY_FRD:
            code[i] = WRONG_FRAME
            continue
        if not finite:
            code[i] = NON_FINITE
            continue
        w, x, y, z = fields[i, 3], fields[i, 4], fields[i, 5], fields[i, 6]
        qn = math.sqrt(w * w + x * x + y * y + z * z)
        if abs(qn - 1.0) > 1e-3:
            code[i] = BAD_QUATERNION
        elif abs(2.0 * (w * y - z * x)) / (qn * qn) >= _SIN_89_9:
            code[i] = SINGULAR
        else:
            code[i] = OK
    return code, sysid, seq, tus, fields


@njit(cache=True)
def _frame_into(out, pos, payload, lo, plen, msgid, seq, sysid, compid, crc_extra):
    """Write the unsigned MAVLink 2 frame of payload[lo:lo + plen] (trailing zero bytes dropped, as
    MAVLink 2 senders do) at out[pos:]; returns the frame's length.  out needs 12 + plen bytes there."""
    while plen > 1 and payload[lo + plen - 1] == 0:
        plen -= 1
    out[pos] = 0xFD
    out[pos + 1] = plen
    out[pos + 2] = 0
    out[pos + 3] = 0
    out[pos + 4] = seq & 0xFF
    out[pos + 5] = sysid & 0xFF
    out[pos + 6] = compid & 0xFF
    out[pos + 7] = msgid & 0xFF
    out[pos + 8] = (msgid >> 8) & 0xFF
    out[pos + 9] = (msgid >> 16) & 0xFF
    for b in range(plen):
        out[pos + 10 + b] = payload[lo + b]
    crc = _crc_x25(out, pos + 1, pos + 10 + plen, 0xFFFF)
    crc = (crc >> 8) ^ np.int64(_CRC_T[0, (crc_extra ^ crc) & 0xFF])
    out[pos + 10 + plen] = crc & 0xFF
    out[pos + 11 + plen] = (crc >> 8) & 0xFF
    return 12 + plen


@njit(cache=True)
def odometry_frame_k(eta, eta_dot, time_usec, seq, sysid, compid, tail, crc_extra):
    """One MAVLink 2 ODOMETRY frame (unsigned) of a vehicle's state, as pymavlink packs it: header,
    payload (time_usec, the 13 wire fields of to_wire_k, then ``tail``: the 173 payload bytes after
    them, laid out by pymavlink once), trailing zero bytes dropped, CRC with crc_extra.  uint8 array."""
    f = to_wire_k(eta.reshape(1, 6), eta_dot.reshape(1, 6)).reshape(13)
    fb = f.view(np.uint8)
    payload = np.empty(_ODO_LEN, dtype=np.uint8)
    t = np.int64(time_usec)
    for b in range(8):
        payload[b] = (t >> (8 * b)) & 0xFF
    for b in range(52):
        payload[8 + b] = fb[b]
    for b in range(_ODO_LEN - 60):
        payload[60 + b] = tail[b]
    out = np.empty(12 + _ODO_LEN, dtype=np.uint8)
    n = _frame_into(out, 0, payload, 0, _ODO_LEN, _ODO_ID, seq, sysid, compid, crc_extra[0])
    return out[:n]


@njit(cache=True)
def signed_k(frame, crc_extra):
    """A copy of the unsigned MAVLink 2 ``frame`` with the signed flag set and its CRC (which covers the
    flag) made again, and 13 bytes more for the signature (link id, timestamp, signature: zero here)."""
    plen = np.int64(frame[1])
    out = np.zeros(plen + 25, dtype=np.uint8)
    out[: plen + 10] = frame[: plen + 10]
    out[2] = frame[2] | 1
    crc = _crc_x25(out, 1, plen + 10, 0xFFFF)
    crc = (crc >> 8) ^ np.int64(_CRC_T[0, (crc_extra ^ crc) & 0xFF])
    out[plen + 10] = crc & 0xFF
    out[plen + 11] = (crc >> 8) & 0xFF
    return out


@njit(cache=True)
def frames_k(payloads, plens, msgids, crc_extras, seq, sysid, compid):
    """Unsigned MAVLink 2 frames of the payloads laid end to end in ``payloads`` (lengths plens; message
    ids, CRC extras), with sequence numbers from seq on, laid end to end; returns them and their lengths."""
    m = plens.shape[0]
    out = np.empty(payloads.shape[0] + 12 * m, dtype=np.uint8)
    lens = np.empty(m, dtype=np.int64)
    lo = pos = 0
    for i in range(m):
        lens[i] = _frame_into(out, pos, payloads, lo, plens[i], msgids[i], seq + i, sysid, compid, crc_extras[i])
        lo += plens[i]
        pos += lens[i]
    return out[:pos], lens


@njit(cache=True)
def ingest_k(
    code,
    sysid,
    tus,
    key_vid,
    self_vid,
    slot_of,
    newest,
    rx,
    now_us,
    future_us,
    rejoin_us,
    accepted_at,
    rejoins,
    admitted,
):
    """Admit decoded frames in arrival order, each judged on its own against the receiver's clock now_us:

        a sysid that is not the key's (key_vid < 0: not known)        SYSID_MISMATCH
        this vehicle's own frames                                     OWN
        a sysid outside the swarm                                     UNKNOWN_SENDER
        stamped after now_us + future_us                              FROM_FUTURE (changes nothing)
        not newer than the sender's newest                            OLD, unless the sender is back:
            nothing of it accepted for rejoin_us and this frame stamped within rejoin_us of now: its
            time base restarts here (rejoins[slot] counts it)

    So a frame can make its sender's later frames look old only by being accepted, and it is accepted
    only if stamped at most future_us ahead: a forged stamp silences nobody for longer than that.
    Updates code, newest, rx, accepted_at (the receiver's time of each sender's last accepted frame),
    rejoins and admitted (per slot: frames accepted, each then the link model's) in place; returns the
    slot of each frame (-1 if none)."""
    m = code.shape[0]
    slot = np.full(m, -1, dtype=np.int64)
    for i in range(m):
        if code[i] != OK:
            continue
        s = sysid[i]
        if key_vid[i] >= 0 and s != key_vid[i]:
            code[i] = SYSID_MISMATCH
            continue
        if s == self_vid:
            code[i] = OWN
            continue
        j = slot_of[s] if 0 <= s < slot_of.shape[0] else -1
        if j < 0:
            code[i] = UNKNOWN_SENDER
            continue
        t = tus[i]
        if t > now_us + future_us:
            code[i] = FROM_FUTURE
            continue
        rx[j] += 1
        if t <= newest[j]:
            if now_us - accepted_at[j] > rejoin_us and t >= now_us - rejoin_us:
                rejoins[j] += 1
            else:
                code[i] = OLD
                continue
        newest[j] = t
        accepted_at[j] = now_us
        admitted[j] += 1
        slot[i] = j
    return slot


@njit(cache=True)
def budget_k(key_vid, lens, slot_of, tokens, keep, code, steps, per_step, burst):
    """Per source (the vehicle its key names; every key that names none shares the last bucket): first
    the refill of the ``steps`` steps since the last call (per_step tokens a step, at most burst: the
    same as a refill at every step, without a call at every step), then take a token for each frame, in
    arrival order.  A frame longer than MAX_FRAME_BYTES is OVERSIZE, one
    that finds its source's bucket empty FLOOD; neither is parsed.  keep[i] is set for the rest.
    Writes the code of each frame to code[i] (OK for those kept); returns how many are kept."""
    if steps > 0:
        for b in range(tokens.shape[0]):
            tokens[b] = min(burst, tokens[b] + steps * per_step)
    m = lens.shape[0]
    other = tokens.shape[0] - 1
    kept = 0
    for i in range(m):
        keep[i] = False
        code[i] = OK
        if lens[i] > MAX_FRAME_BYTES:
            code[i] = OVERSIZE
            continue
        v = key_vid[i]
        b = slot_of[v] if 0 <= v < slot_of.shape[0] else -1
        if b < 0:
            b = other
        if tokens[b] < 1.0:
            code[i] = FLOOD
            continue
        tokens[b] -= 1.0
        keep[i] = True
        kept += 1
    return kept


@njit(cache=True)
def missing_k(newest, want_slots, want_usec):
    """How many of want_slots (-1: a sender outside the swarm, never heard) have sent nothing sampled
    at want_usec or later."""
    n = 0
    for j in want_slots:
        if j < 0 or newest[j] < want_usec:
            n += 1
    return n


@njit(cache=True)
def receive_k(
    buf,
    starts,
    lens,
    key_vid,
    crc_extra,
    self_vid,
    slot_of,
    newest,
    rx,
    out_code,
    out_slot,
    out_sysid,
    out_seq,
    out_tus,
    out_fields,
    counts,
    hold,
    held_usec,
    held_slot,
    held_fields,
    n_held,
    want_slots,
    want_usec,
    now_us,
    future_us,
    rejoin_us,
    accepted_at,
    rejoins,
    admitted,
):
    """odometry_k then ingest_k on the frames in buf (frame i: lens[i] bytes from starts[i]; an empty
    ``starts``: laid end to end), in one call (a poll
    of forty frames is one dispatch).  Per frame, into out_* (sized for them): code, slot, sysid, seq,
    time_usec, fields; the frames of each code into counts.  If ``hold`` (an ideal link) the admitted
    frames are also appended to the held_* buffers from n_held (sized for them).  Returns the number
    of frames held after, and how many of want_slots have sent nothing sampled at want_usec or later.
    The frames' clock checks are ingest_k's (now_us, future_us, rejoin_us, accepted_at, rejoins)."""
    m = lens.shape[0]
    if starts.shape[0] != m:  # (none given: the frames laid end to end)
        starts = np.zeros(m, dtype=np.int64)
        for i in range(1, m):
            starts[i] = starts[i - 1] + lens[i - 1]
    code, sysid, seq, tus, fields = odometry_k(buf, starts, lens, crc_extra)
    slot = ingest_k(
        code,
        sysid,
        tus,
        key_vid,
        self_vid,
        slot_of,
        newest,
        rx,
        now_us,
        future_us,
        rejoin_us,
        accepted_at,
        rejoins,
        admitted,
    )
    counts[:] = 0
    for i in range(m):
        c = code[i]
        counts[c] += 1
        out_code[i], out_slot[i], out_sysid[i], out_seq[i], out_tus[i] = c, slot[i], sysid[i], seq[i], tus[i]
        for k in range(13):
            out_fields[i, k] = fields[i, k]
        if hold and c == OK:
            held_usec[n_held], held_slot[n_held] = tus[i], slot[i]
            for k in range(13):
                held_fields[n_held, k] = fields[i, k]
            n_held += 1
    return n_held, missing_k(newest, want_slots, want_usec)


END_TO_END = np.zeros(0, dtype=np.int64)  # receive_k's starts of frames laid one after another


def laid(starts: np.ndarray, lens: np.ndarray) -> np.ndarray:
    """Where each frame of a batch starts: ``starts``, or (``END_TO_END``) one after another."""
    if len(starts) == len(lens):
        return starts
    out = np.zeros(len(lens), dtype=np.int64)
    np.cumsum(lens[:-1], out=out[1:])
    return out


def pack(frames: Sequence[bytes], key_ids: Sequence[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Frames as ``receive_k`` (and ``Node.receive_packed``) take them: laid end to end in one read-only
    buffer, their lengths and key ids.  Nothing in a receive writes to them: the simulator packs a
    step's frames once for every node."""
    lens = np.fromiter(map(len, frames), dtype=np.int64, count=len(frames))
    return np.frombuffer(b"".join(frames), dtype=np.uint8), END_TO_END, lens, np.array(key_ids, dtype=np.int64)


def cut(buf: np.ndarray, starts: np.ndarray, lens: np.ndarray, which) -> list[bytes]:
    """Frames ``which`` of a batch laid in ``buf`` (frame i: ``lens[i]`` bytes from ``starts[i]``) as bytes."""
    return [buf[starts[i] : starts[i] + lens[i]].tobytes() for i in which]


KERNELS = ("odometry_k", "odometry_frame_k", "signed_k", "frames_k", "ingest_k", "receive_k", "missing_k", "budget_k")


def warm_up() -> None:
    """Compile (or load from the cache) every kernel once, with the argument types of real use."""
    idx = np.zeros(1, dtype=np.int64)
    u8 = np.frombuffer(bytes(12), dtype=np.uint8)
    crc_extra = np.frombuffer(bytes(2), dtype=np.uint8)
    code, sysid, seq, tus, fields = odometry_k(u8, idx, idx + 12, crc_extra)
    z = np.zeros(2, dtype=np.int64)
    ingest_k(
        code,
        sysid,
        tus,
        idx - 1,
        1,
        np.full(2, -1, dtype=np.int64),
        z.copy(),
        z.copy(),
        0,
        1,
        1,
        z.copy(),
        z.copy(),
        z.copy(),
    )
    receive_k(
        u8,
        idx,
        idx + 12,
        idx - 1,
        crc_extra,
        1,
        np.full(2, -1, dtype=np.int64),
        z.copy(),
        z.copy(),
        z.copy(),
        z.copy(),
        z.copy(),
        z.copy(),
        z.copy(),
        np.zeros((2, 13)),
        np.zeros(N_CODES, dtype=np.int64),
        True,
        z.copy(),
        z.copy(),
        np.zeros((2, 13)),
        0,
        z.copy(),
        0,
        0,
        1,
        1,
        z.copy(),
        z.copy(),
        z.copy(),
    )
    tokens = np.ones(3)
    budget_k(
        idx, idx + 12, np.full(2, -1, dtype=np.int64), tokens, np.zeros(1, dtype=np.bool_), idx.copy(), 1, 1.0, 4.0
    )
    odometry_frame_k(np.zeros(6), np.zeros(6), 0, 0, 1, 1, np.zeros(173, dtype=np.uint8), crc_extra)
    frames_k(u8, idx + 12, idx, np.zeros(1, dtype=np.int64), 0, 1, 1)
    signed_k(np.frombuffer(bytes(12), dtype=np.uint8), 0)  # read-only, as np.frombuffer of a frame is

"""An MCAP writer for ``run.mcap`` (``swarm_emu.results.mcapfile``): the file the ``mcap`` package's own
``Writer`` writes with its defaults (zstd chunks of 1 MiB, message and chunk indexes, schemas and
channels repeated in the summary, statistics, summary offsets, CRCs of chunks and summary), byte for
byte, at a fraction of its cost per message.

A lockstep run of seven vehicles has some 28,000 messages (poses, transforms, the tlogs' frames).  The
package builds a dataclass and makes a dozen calls into its record builder for each: 0.3 s of the
~0.45 s that writing run.mcap took, paid by every run a user waits for.  Here a message is one struct
pack and two list appends; every record's layout is the MCAP specification's
(https://mcap.dev/spec), and ``tests/unit/test_mcapwriter.py`` holds this writer to the package's,
byte for byte, over random calls across chunk boundaries.  Reading stays the package's
(``mcap.reader``).
"""

from __future__ import annotations

import concurrent.futures
import struct
import zlib
from typing import BinaryIO

import numpy as np
import zstandard

__all__ = ["McapWriter", "MAGIC", "CHUNK_BYTES"]

MAGIC = b"\x89MCAP0\r\n"
CHUNK_BYTES = 1024 * 1024  # a chunk is closed once its records pass this (the package's default)

# opcodes (MCAP specification, "Records")
_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _MESSAGE_INDEX, _CHUNK_INDEX = 1, 2, 3, 4, 5, 6, 7, 8
_ATTACHMENT_INDEX, _STATISTICS, _METADATA_INDEX, _SUMMARY_OFFSET, _DATA_END = 0x0A, 0x0B, 0x0D, 0x0E, 0x0F

_MSG = struct.Struct("<BQHIQQ")  # opcode, length, channel id, sequence, log time, publish time (then data)
_MSG_HEAD = _MSG.size  # 31
_MSG_DTYPE = np.dtype(  # the same head as numpy records, packed (add_messages)
    [("op", "u1"), ("length", "<u8"), ("channel", "<u2"), ("sequence", "<u4"), ("log", "<u8"), ("publish", "<u8")]
)


def _s(text: str) -> bytes:
    b = text.encode()
    return struct.pack("<I", len(b)) + b


def _pack(raw: bytes) -> tuple[bytes, int]:
    """A chunk's records compressed, and their CRC (both let go of the GIL)."""
    return zstandard.compress(raw), zlib.crc32(raw)


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


class McapWriter:
    """``start``, ``register_schema`` / ``register_channel`` (ids from 1, in order), ``add_message`` in
    any order, ``finish``: as ``mcap.writer.Writer`` (compression zstd, everything indexed)."""

    def __init__(self, stream: BinaryIO, chunk_size: int = CHUNK_BYTES) -> None:
        self._f = stream
        self._pos = stream.tell()
        self._chunk_size = chunk_size
        self._schemas: list[bytes] = []  # their records, for the summary
        self._channels: list[bytes] = []
        self._chunk_indexes: list[bytes] = []
        self._counts: dict[int, int] = {}  # messages per channel, in the order channels first had one
        self._n = 0
        self._t0 = self._t1 = 0  # the file's first and last log times
        self._chunks = 0
        self._pool: concurrent.futures.ThreadPoolExecutor | None = None
        self._pending: tuple | None = None  # a closed chunk being compressed, not yet written
        self._reset_chunk()

    def _reset_chunk(self) -> None:
        self._parts: list[bytes] = []  # the open chunk's records, uncompressed
        self._size = 0  # their bytes
        self._in_chunk = 0  # its messages
        self._index: dict[int, list[int]] = {}  # channel -> [log time, offset in the chunk, ...]

    def _write(self, data: bytes) -> None:
        self._f.write(data)
        self._pos += len(data)

    def start(self, profile: str = "", library: str = "swarm-emu") -> None:
        self._write(MAGIC + _record(_HEADER, _s(profile) + _s(library)))

    def _into_chunk(self, record: bytes) -> None:
        self._parts.append(record)
        self._size += len(record)
        if self._size > self._chunk_size:
            self._close_chunk()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self._schemas) + 1
        rec = _record(_SCHEMA, struct.pack("<H", sid) + _s(name) + _s(encoding) + struct.pack("<I", len(data)) + data)
        self._schemas.append(rec)
        self._into_chunk(rec)
        return sid

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str] | None = None
    ) -> int:
        cid = len(self._channels) + 1
        meta = b"".join(_s(k) + _s(v) for k, v in (metadata or {}).items())
        body = struct.pack("<HH", cid, schema_id) + _s(topic) + _s(message_encoding)
        rec = _record(_CHANNEL, body + struct.pack("<I", len(meta)) + meta)
        self._channels.append(rec)
        self._into_chunk(rec)
        return cid

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        """(The times and counts of the statistics and the chunk come from its index, when it is closed.)"""
        index = self._index.get(channel_id)
        if index is None:
            index = self._index[channel_id] = []
        index += (log_time, self._size)
        self._parts += (_MSG.pack(_MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time), data)
        self._size += _MSG_HEAD + len(data)
        self._in_chunk += 1
        if self._size > self._chunk_size:
            self._close_chunk()

    def add_messages(self, channel_ids: np.ndarray, log_times: np.ndarray, datas: list[bytes]) -> None:
        """Messages in this order, each as ``add_message(channel_ids[i], log_times[i], datas[i], log_times[i])``
        one after another (publish time = log time, sequence 0), the same bytes: heads packed and indexed
        by numpy, a chunk's share joined at once."""
        n = len(datas)
        if n == 0:
            return
        cids = np.asarray(channel_ids, dtype=np.int64)
        lts = np.asarray(log_times, dtype=np.int64)
        if lts.min() < 0 or cids.min() < 0 or cids.max() > 0xFFFF:  # (add_message's struct.pack refuses them)
            raise ValueError("MCAP log times are unsigned and channel ids 16-bit")
        lens = np.fromiter(map(len, datas), dtype=np.int64, count=n)
        ends = np.cumsum(lens + _MSG_HEAD)  # each record's end, from the first's start
        a = 0
        while a < n:
            # up to and with the first record that takes the open chunk past its size (add_message's rule)
            base = int(ends[a - 1]) if a else 0
            b = min(n, int(np.searchsorted(ends, self._chunk_size - self._size + base, side="right")) + 1)
            self._block(cids[a:b], lts[a:b], datas[a:b], lens[a:b], ends[a:b] - base)
            if self._size > self._chunk_size:
                self._close_chunk()
            a = b

    def _block(self, cids: np.ndarray, lts: np.ndarray, datas: list[bytes], lens: np.ndarray, ends: np.ndarray) -> None:
        m = len(datas)
        head = np.empty(m, dtype=_MSG_DTYPE)
        head["op"], head["length"], head["channel"], head["sequence"] = _MESSAGE, 22 + lens, cids, 0
        head["log"] = head["publish"] = lts
        hb = head.tobytes()
        parts: list[bytes] = [b""] * (2 * m)
        parts[0::2] = [hb[i : i + _MSG_HEAD] for i in range(0, m * _MSG_HEAD, _MSG_HEAD)]
        parts[1::2] = datas
        offsets = self._size + ends - (lens + _MSG_HEAD)  # each record's start in the chunk
        uniq, first = np.unique(cids, return_index=True)
        for cid in uniq[np.argsort(first)].tolist():  # (channels first seen in this block in that order)
            mask = cids == cid
            entries = np.empty(2 * int(mask.sum()), dtype=np.int64)
            entries[0::2], entries[1::2] = lts[mask], offsets[mask]
            index = self._index.get(cid)
            if index is None:
                index = self._index[cid] = []
            index += entries.tolist()
        self._parts.append(b"".join(parts))
        self._size += int(ends[-1])
        self._in_chunk += m

    def _close_chunk(self, last: bool = False) -> None:
        """The open chunk closed: compressed on a thread of its own (zstd lets go of the GIL) while the
        next one is filled, and written once that one closes too, or at ``last`` (then at once)."""
        if not self._in_chunk:  # (schemas and channels alone wait for a message; the summary has them)
            self._write_pending()
            return
        self._chunks += 1
        c0 = min(min(entries[0::2]) for entries in self._index.values())
        c1 = max(0, max(max(entries[0::2]) for entries in self._index.values()))
        self._t0 = c0 if not self._n else min(self._t0, c0)
        self._t1 = max(self._t1, c1)
        self._n += self._in_chunk
        for cid, entries in self._index.items():  # (first seen in this chunk: after those of earlier ones)
            self._counts[cid] = self._counts.get(cid, 0) + len(entries) // 2
        raw = b"".join(self._parts)
        index = self._index
        self._write_pending()
        if last:
            self._write_chunk(c0, c1, raw, _pack(raw), index)
        else:
            if self._pool is None:
                self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="mcap-zstd")
            self._pending = (c0, c1, raw, self._pool.submit(_pack, raw), index)
        self._reset_chunk()

    def _write_pending(self) -> None:
        if self._pending is not None:
            c0, c1, raw, packed, index = self._pending
            self._pending = None
            self._write_chunk(c0, c1, raw, packed.result(), index)

    def _write_chunk(self, c0: int, c1: int, raw: bytes, packed: tuple[bytes, int], index: dict) -> None:
        data, crc = packed
        head = struct.pack("<QQQI", c0, c1, len(raw), crc) + _s("zstd")
        chunk = _record(_CHUNK, head + struct.pack("<Q", len(data)) + data)
        chunk_at = self._pos
        self._write(chunk)
        offsets, records, length = [], [], 0
        for cid, entries in index.items():
            offsets.append(struct.pack("<HQ", cid, self._pos + length))
            rec = _record(_MESSAGE_INDEX, struct.pack(f"<HI{len(entries)}Q", cid, 8 * len(entries), *entries))
            records.append(rec)
            length += len(rec)
        self._write(b"".join(records))
        offs = b"".join(offsets)
        body = struct.pack("<QQQQI", c0, c1, chunk_at, len(chunk), len(offs)) + offs
        body += struct.pack("<Q", length) + _s("zstd") + struct.pack("<QQ", len(data), len(raw))
        self._chunk_indexes.append(_record(_CHUNK_INDEX, body))

    def finish(self) -> None:
        """The last chunk, the summary and the footer (the stream stays open)."""
        try:
            self._close_chunk(last=True)
        finally:
            if self._pool is not None:
                self._pool.shutdown()
                self._pool = None
        self._write(_record(_DATA_END, struct.pack("<I", 0)))
        summary_start = self._pos
        groups: list[tuple[int, bytes]] = [
            (_SCHEMA, b"".join(self._schemas)),
            (_CHANNEL, b"".join(self._channels)),
            (_STATISTICS, self._statistics()),
            (_CHUNK_INDEX, b"".join(self._chunk_indexes)),
            (_ATTACHMENT_INDEX, b""),
            (_METADATA_INDEX, b""),
        ]
        summary, at = [], summary_start
        offsets = []
        for opcode, group in groups:
            summary.append(group)
            offsets.append(_record(_SUMMARY_OFFSET, struct.pack("<BQQ", opcode, at, len(group))))
            at += len(group)
        summary += offsets
        data = b"".join(summary)
        start = summary_start if data else 0
        crc = zlib.crc32(struct.pack("<BQQQ", _FOOTER, 20, start, at), zlib.crc32(data))
        self._write(data + _record(_FOOTER, struct.pack("<QQI", start, at, crc)) + MAGIC)

    def _statistics(self) -> bytes:
        counts = b"".join(struct.pack("<HQ", cid, n) for cid, n in self._counts.items())
        body = struct.pack(
            "<QHIIIIQQI",
            self._n,
            len(self._schemas),
            len(self._channels),
            0,
            0,
            self._chunks,
            self._t0,
            self._t1,
            len(counts),
        )
        return _record(_STATISTICS, body + counts)

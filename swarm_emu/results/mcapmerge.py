"""``run.mcap``'s messages merged in time order (``swarm_emu.results.mcapfile``): each kind of message a
``Source`` taken a window of run time at a time, the window sorted at once and handed to the writer in a
batch (``McapWriter.add_messages``), not a heap step and a writer call per message.  The same bytes as
``heapq.merge`` of the sources into ``add_message``; with the writer's chunks compressed on a thread,
``write_mcap`` of lockstep seven (27,000 messages) took 0.13-0.16 s against 0.21-0.22 s (2026-12-25)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import msgspec
import numpy as np

__all__ = ["MERGE_WINDOW_NS", "Source", "Messages", "Frames", "merge_into", "read_tlog", "tlog_frames", "Message"]

Message = tuple[int, str, "str | None", Any]  # (log time ns, topic, schema name or None for raw, message)
_encode = msgspec.json.Encoder().encode  # (a double's shortest round-trip digits, as json's; ~5x its speed)


def read_tlog(path: Path) -> bytes:
    """A tlog's bytes (bounded), or none if unreadable."""
    from swarm_emu.files import FileRefused, read_bounded
    from swarm_emu.results.runfolder import MAX_RECORD_BYTES

    try:
        return read_bounded(path, MAX_RECORD_BYTES, "tlog") if path.exists() else b""
    except (FileRefused, OSError):
        return b""


def tlog_frames(path: Path) -> Iterator[tuple[int, bytes]]:
    """(time stamp in us, frame) of each MAVLink 2 frame of a tlog (runfolder.tlog_index); none if unreadable."""
    from swarm_emu.results.runfolder import tlog_index

    data = read_tlog(path)
    for us, j, n in tlog_index(data):
        yield us, data[j : j + n]


MERGE_WINDOW_NS = 2_000_000_000  # run.mcap is merged this much run time at a time (what is held at once)


class Source:
    """Messages of one kind in time order, taken a window at a time: (log times, channel ids, data)."""

    def first_ns(self) -> int | None:
        raise NotImplementedError

    def take(self, end_ns: int) -> tuple[list[int], list[int], list[bytes]]:
        """Those before ``end_ns``, from where the last take ended."""
        raise NotImplementedError


class Messages(Source):
    """(log time ns, topic, schema or None, a message: JSON-encoded here, or bytes as they are) in time
    order; ``channel(topic, schema)`` is a topic's channel id."""

    def __init__(self, channel: Callable[[str, str | None], int], messages: Iterable[Message]) -> None:
        self._it = iter(messages)
        self._next = next(self._it, None)
        self._channel = channel

    def first_ns(self) -> int | None:
        return None if self._next is None else self._next[0]

    def take(self, end_ns: int) -> tuple[list[int], list[int], list[bytes]]:
        ts: list[int] = []
        cs: list[int] = []
        ds: list[bytes] = []
        m, it, channel = self._next, self._it, self._channel
        while m is not None and m[0] < end_ns:
            ts.append(m[0])
            cs.append(channel(m[1], m[2]))
            ds.append(m[3] if isinstance(m[3], bytes) else _encode(m[3]))
            m = next(it, None)
        self._next = m
        return ts, cs, ds


class Frames(Source):
    """A vehicle's tlog frames, as sent (in time order: a tlog whose stamps go back is sorted, stably)."""

    def __init__(self, path: Path, vid: int, channel: int) -> None:
        from swarm_emu.results.runfolder import tlog_index

        self._data = read_tlog(path / f"vehicle-{vid}.tlog")
        at = np.array(list(tlog_index(self._data)), dtype=np.int64).reshape(-1, 3)
        at = at[np.argsort(at[:, 0], kind="stable")]
        self._ns, self._j, self._n = at[:, 0] * 1000, at[:, 1].tolist(), at[:, 2].tolist()
        self._i, self._channel = 0, channel

    def first_ns(self) -> int | None:
        return int(self._ns[self._i]) if self._i < len(self._ns) else None

    def take(self, end_ns: int) -> tuple[list[int], list[int], list[bytes]]:
        a = self._i
        b = a + int(np.searchsorted(self._ns[a:], end_ns, side="left"))
        self._i, data = b, self._data
        return (
            self._ns[a:b].tolist(),
            [self._channel] * (b - a),
            [data[j : j + n] for j, n in zip(self._j[a:b], self._n[a:b])],
        )


def merge_into(w: Any, sources: list[Source]) -> None:
    """Every source's messages into ``w`` in time order, ties in the sources' order (as heapq.merge of
    them would), a window of MERGE_WINDOW_NS at a time."""
    while True:
        firsts = [f for f in (s.first_ns() for s in sources) if f is not None]
        if not firsts:
            return
        end = min(firsts) + MERGE_WINDOW_NS
        ts: list[int] = []
        cs: list[int] = []
        ds: list[bytes] = []
        for s in sources:
            t, c, d = s.take(end)
            ts += t
            cs += c
            ds += d
        order = np.argsort(np.asarray(ts, dtype=np.int64), kind="stable")
        w.add_messages(
            np.asarray(cs, dtype=np.int64)[order],
            np.asarray(ts, dtype=np.int64)[order],
            [ds[i] for i in order.tolist()],
        )

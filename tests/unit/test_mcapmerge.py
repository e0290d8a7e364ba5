"""swarm_emu.results.mcapmerge: windows of sorted messages, the order heapq.merge of the sources gives."""

from __future__ import annotations

import heapq
import io

import numpy as np
import pytest

from swarm_emu.results import mcapmerge
from swarm_emu.results.mcapmerge import Messages, merge_into
from swarm_emu.results.mcapwriter import McapWriter


class _Sink:
    def __init__(self) -> None:
        self.got: list[tuple[int, int, bytes]] = []

    def add_messages(self, cids, times, datas) -> None:
        self.got += list(zip(np.asarray(times).tolist(), np.asarray(cids).tolist(), datas))


def _streams(rng: np.random.Generator) -> list[list[tuple[int, str, None, bytes]]]:
    out = []
    for s in range(int(rng.integers(1, 6))):
        n = int(rng.integers(0, 300))
        spread = int(rng.choice([10, 10**9, 10**11]))  # many ties, a few per window, windows apart
        times = np.sort(rng.integers(0, spread, n))
        out.append([(int(t), f"/t/{s}", None, rng.bytes(int(rng.integers(0, 20)))) for t in times])
    return out


@pytest.mark.parametrize("seed", range(10))
def test_the_windows_give_heapq_merge_s_order_ties_by_source(seed, monkeypatch):
    rng = np.random.default_rng(seed)
    monkeypatch.setattr(mcapmerge, "MERGE_WINDOW_NS", int(rng.choice([1, 1000, 2 * 10**9])))
    streams = _streams(rng)
    channel = {f"/t/{s}": s + 1 for s in range(len(streams))}
    sink = _Sink()
    merge_into(sink, [Messages(lambda topic, schema: channel[topic], s) for s in streams])
    want = [(m[0], channel[m[1]], m[3]) for m in heapq.merge(*streams, key=lambda m: m[0])]
    assert sink.got == want


def test_a_window_of_the_merge_is_written_as_the_writer_s_own_messages_one_by_one():
    rng = np.random.default_rng(7)
    streams = _streams(rng)
    files = []
    for batched in (True, False):
        f = io.BytesIO()
        w = McapWriter(f, chunk_size=2048)
        w.start()
        for s in range(len(streams)):
            w.register_channel(f"/t/{s}", "json", 0)
        if batched:
            merge_into(w, [Messages(lambda topic, schema: int(topic[3:]) + 1, s) for s in streams])
        else:
            for t, topic, _, d in heapq.merge(*streams, key=lambda m: m[0]):
                w.add_message(int(topic[3:]) + 1, t, d, t)
        w.finish()
        files.append(f.getvalue())
    assert files[0] == files[1]

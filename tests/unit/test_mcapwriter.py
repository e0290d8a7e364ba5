"""swarm_emu.results.mcapwriter against the mcap package's Writer: the same calls, the same bytes."""

from __future__ import annotations

import io

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from swarm_emu.results.mcapwriter import McapWriter


def _both(calls, chunk_size: int) -> tuple[bytes, bytes]:
    ours, theirs = io.BytesIO(), io.BytesIO()
    a = McapWriter(ours, chunk_size=chunk_size)
    b = Writer(theirs, chunk_size=chunk_size, compression=CompressionType.ZSTD)
    for w in (a, b):
        w.start(profile="", library="swarm-emu")
        for call, args in calls:
            got = getattr(w, call)(*args)
            if call != "add_message":
                assert isinstance(got, int)
        w.finish()
    return ours.getvalue(), theirs.getvalue()


def _random_calls(rng: np.random.Generator, n_messages: int) -> list:
    calls: list = [("register_schema", ("s.One", "jsonschema", b'{"type":"object"}'))]
    channels = 0
    for _ in range(n_messages):
        r = rng.random()
        if channels == 0 or r < 0.03:  # channels registered between messages too, some with metadata
            meta = {"format": "x" * int(rng.integers(0, 5))} if rng.random() < 0.5 else {}
            calls.append(("register_channel", (f"/t/{channels}", "json", int(rng.integers(0, 2)), meta)))
            channels += 1
        elif r < 0.04:
            calls.append(("register_schema", (f"s.{len(calls)}", "jsonschema", b"{}")))
        else:
            t = int(rng.integers(0, 10**12))  # out of order, as merged streams may be
            data = rng.bytes(int(rng.integers(0, 300)))
            cid = int(rng.integers(1, channels + 1))
            calls.append(("add_message", (cid, t, data, t + int(rng.integers(0, 5)), int(rng.integers(0, 2**32)))))
    return calls


@pytest.mark.parametrize("seed", range(6))
def test_the_same_calls_give_the_mcap_package_s_bytes_across_chunk_boundaries(seed):
    rng = np.random.default_rng(seed)
    chunk_size = (64, 700, 4096, 1 << 20)[seed % 4]  # chunks of one message each up to one chunk in all
    calls = _random_calls(rng, int(rng.integers(1, 400)))
    ours, theirs = _both(calls, chunk_size)
    assert ours == theirs
    reader = make_reader(io.BytesIO(ours))  # and the package reads it back, indexes and all
    got = [(c.id, m.log_time, m.data) for _, c, m in reader.iter_messages(log_time_order=False)]
    sent = [(a[0], a[1], a[2]) for call, a in calls if call == "add_message"]
    assert sorted(got) == sorted(sent)
    stats = make_reader(io.BytesIO(ours)).get_summary().statistics
    assert stats.message_count == len(sent)
    assert stats.message_start_time == min(a[1] for a in sent)
    assert (stats.chunk_count > 1) == (chunk_size < 1 << 20)


def test_a_file_of_channels_and_no_message_is_the_package_s_too():
    calls = [("register_schema", ("s", "jsonschema", b"{}")), ("register_channel", ("/a", "json", 1, {}))]
    ours, theirs = _both(calls, 1 << 20)
    assert ours == theirs
    assert make_reader(io.BytesIO(ours)).get_summary().statistics.channel_count == 1


@pytest.mark.parametrize("seed", range(8))
def test_messages_added_in_a_batch_are_the_bytes_of_adding_them_one_by_one(seed):
    rng = np.random.default_rng(100 + seed)
    chunk_size = (64, 700, 4096, 1 << 20)[seed % 4]
    n = int(rng.integers(1, 600))
    cids = rng.integers(1, 6, n)
    times = rng.integers(0, 10**12, n)
    datas = [rng.bytes(int(rng.integers(0, 300))) for _ in range(n)]
    cuts = np.sort(rng.integers(0, n + 1, int(rng.integers(0, 5))))  # batches of any size, empty ones too
    one, many = io.BytesIO(), io.BytesIO()
    for out, batched in ((one, False), (many, True)):
        w = McapWriter(out, chunk_size=chunk_size)
        w.start()
        for c in range(1, 6):
            w.register_channel(f"/t/{c}", "json", 0)
        if batched:
            for a, b in zip([0, *cuts.tolist()], [*cuts.tolist(), n]):
                w.add_messages(cids[a:b], times[a:b], datas[a:b])
        else:
            for c, t, d in zip(cids.tolist(), times.tolist(), datas):
                w.add_message(c, t, d, t)
        w.finish()
    assert many.getvalue() == one.getvalue()
    got = [(c.id, m.log_time, m.data) for _, c, m in make_reader(io.BytesIO(many.getvalue())).iter_messages()]
    assert sorted(got) == sorted(zip(cids.tolist(), times.tolist(), datas))


def test_a_batch_refuses_what_add_message_refuses():
    w = McapWriter(io.BytesIO())
    w.start()
    w.register_channel("/t", "json", 0)
    for cids, times in (([1], [-1]), ([70000], [5])):
        with pytest.raises(ValueError, match="unsigned"):
            w.add_messages(np.array(cids), np.array(times), [b"x"])

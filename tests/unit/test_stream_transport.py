"""A vehicle's swarm link on a byte stream (link/stream_transport.py, link/lines.py, mavlink.swarm_link):
frames cut anywhere and mixed with noise come out whole, filed under their senders; the send side is
held to the line (an injected clock: no timing in the test); RADIO_STATUS backs the pacer off; TCP
lines reconnect; a missing, busy or non-tty device is one line; the scenario's endpoints are checked
with the key path and the value."""

from __future__ import annotations

import os
import socket
import time
import tty

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from link.endpoint import parse_endpoint
from link.lines import SerialLine, TcpClientLine, TcpServerLine
from link.pacing import Pacer
from link.stream_transport import StreamTransport
from link.transport import Keys, TransportError
from swarm_emu.errors import ScenarioError
from swarm_emu.scenario import load_scenario
from swarm_emu.scenario.swarmlink import fill
from vehicle.codec import Encoder

KEYS = Keys("t")


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    name = os.ttyname(slave)
    yield master, name
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass


def _odometry(vid: int, k: int) -> bytes:
    return Encoder(vid).odometry(0.02 * k, np.full(6, 0.1 * k), np.zeros(6))


def _transport(name: str, clock=None, bps: float = 5760.0, **kw) -> StreamTransport:
    line = SerialLine(parse_endpoint(f"serial:{name}:57600"))
    return StreamTransport(
        line,
        frames_key=KEYS.frames(1),
        key_of=KEYS.frames,
        members={1, 2, 3},
        control=None,
        pacer=Pacer(bps, queue_frames=kw.pop("queue_frames", 4)),
        clock=clock or time.monotonic,
        **kw,
    )


def _read_all(fd: int) -> bytes:
    out = b""
    while True:
        try:
            chunk = os.read(fd, 65536)
        except BlockingIOError:
            return out
        if not chunk:
            return out
        out += chunk


@pytest.mark.parametrize("threaded", [False, True])
def test_frames_cut_anywhere_with_noise_between_come_out_whole_under_their_senders(pty_pair, threaded):
    master, name = pty_pair
    tr = _transport(name, stamp=True)
    if threaded:
        tr.start()
    frames = [_odometry(2 + k % 2, k) for k in range(20)]
    foreign = Encoder(200).heartbeat()  # a system outside the swarm
    data = b"".join(b"\x00noise\xfd\x07" + f for f in frames) + foreign
    rng = np.random.default_rng(3)
    cuts = sorted(rng.choice(len(data), size=40, replace=False).tolist())
    got, last = [], 0
    try:
        for c in cuts + [len(data)]:
            os.write(master, data[last:c])
            last = c
            time.sleep(0.002)
            got += tr.drain()
        give_up = time.monotonic() + 5
        while len(got) < len(frames) and time.monotonic() < give_up:
            time.sleep(0.01)
            got += tr.drain()
        time.sleep(0.05)
        got += tr.drain()
    finally:
        tr.close()
    assert [f for f, _ in got] == frames
    assert [s for _, s in got] == [2 + k % 2 for k in range(20)]
    counts = tr.line_counts()
    assert counts["noise_bytes"] >= 20 * 7 and counts["not_member"] == 1
    assert len(tr.take_arrivals()) == 20  # each member's frame kept with its read time


def test_the_send_side_writes_no_faster_than_the_line_and_drops_the_oldest(pty_pair):
    master, name = pty_pair
    clock = FakeClock()
    tr = _transport(name, clock=clock, bps=2450.0, queue_frames=2)  # 10 ODOMETRY frames a second
    sent: list[bytes] = []
    tr.on_written = sent.append
    frames = [_odometry(1, k) for k in range(50)]
    for k, f in enumerate(frames):  # offered at 50 Hz for a second
        clock.t = 0.02 * k
        tr.put(KEYS.frames(1), f)
    clock.t = 1.0
    tr.pump()
    c = tr.line_counts()
    assert 10 <= c["sent"] <= 11  # (the line's time, a frame each 0.1 s, and the first at once)
    assert c["offered"] == 50 and c["offered"] - c["sent"] - c["queue_dropped"] == tr.pacer.queued <= 2  # conserved
    written = _read_all(master)
    assert written == b"".join(sent) and len(sent) == c["sent"]
    assert sent[-1] in frames[-3:]  # the newest states go out; the old ones were dropped
    tr.close()


def test_a_radio_status_with_a_low_buffer_backs_the_pacer_off_and_is_no_vehicle_frame(pty_pair):
    master, name = pty_pair
    tr = _transport(name)
    mav = mavlink2.MAVLink(None, srcSystem=51, srcComponent=68)
    low = mav.radio_status_encode(rssi=100, remrssi=100, txbuf=10, noise=30, remnoise=30, rxerrors=0, fixed=0).pack(mav)
    os.write(master, low + _odometry(3, 1) + low)
    time.sleep(0.02)
    got = tr.drain()
    assert [s for _, s in got] == [3]
    assert tr.pacer.slowdown_ms == 120 and tr.line_counts()["radio_status"] == 2
    tr.close()


def test_tcp_server_and_client_carry_bytes_both_ways_and_the_client_reconnects():
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    server = TcpServerLine(parse_endpoint(f"tcp:{port}"))
    client = TcpClientLine(parse_endpoint(f"tcpclient:127.0.0.1:{port}"))
    try:
        give_up = time.monotonic() + 5
        while not (server.connected and client.connected):
            assert time.monotonic() < give_up
            time.sleep(0.01)
            server.poll()
            client.poll()
        assert client.write(b"abc") == 3
        time.sleep(0.05)
        assert server.read() == b"abc"
        server.write(b"xyz")
        time.sleep(0.05)
        assert client.read() == b"xyz"
        server._lost()  # the modem drops the connection
        time.sleep(0.05)
        client.read()  # (EOF: the client starts again)
        assert not client.connected
        give_up = time.monotonic() + 5
        while not (server.connected and client.connected):
            assert time.monotonic() < give_up
            time.sleep(0.05)
            server.poll()
            client.poll()
        assert client.reconnects == 1
    finally:
        client.close()
        server.close()


def test_a_missing_busy_or_non_tty_device_is_one_line(pty_pair, tmp_path):
    _, name = pty_pair
    with pytest.raises(TransportError, match="does not exist"):
        SerialLine(parse_endpoint(f"serial:{tmp_path}/nothing:57600"))
    first = SerialLine(parse_endpoint(f"serial:{name}:57600"))
    try:
        with pytest.raises(TransportError, match="busy"):
            SerialLine(parse_endpoint(f"serial:{name}:115200"))
    finally:
        first.close()
    (tmp_path / "file").write_text("x")
    with pytest.raises(TransportError, match="not a serial device"):
        SerialLine(parse_endpoint(f"serial:{tmp_path}/file:57600"))
    with pytest.raises(TransportError, match="not a baud rate"):
        SerialLine(parse_endpoint(f"serial:{name}:12345"))


def test_placeholders_fill_ids_ports_and_the_radio_folder():
    assert fill("tcpclient:127.0.0.1:{5760+id}", 3, "r") == "tcpclient:127.0.0.1:5763"
    assert fill("serial:/dev/ttyUSB{id}:57600", 2, "r") == "serial:/dev/ttyUSB2:57600"
    assert fill("serial:{radio}/{id}:57600", 1, "run").endswith("/radio/run/1:57600")
    with pytest.raises(ValueError, match="not a placeholder"):
        fill("serial:/dev/{vid}:57600", 1, "r")


def _stream_scenario(base_scenario, **swarm_link):
    data = dict(base_scenario)
    data.update(transport="mavlink", clock="realtime")
    data["mavlink"] = {"gcs": "none", "swarm_link": swarm_link}
    return data


@pytest.mark.parametrize(
    "change, fragments",
    [
        (
            {"endpoint": "serial:ttyUSB{id}:57600"},
            ["mavlink.swarm_link.endpoint", "serial:ttyUSB{id}:57600", "not a device path"],
        ),
        (
            {"endpoint": "serial:/dev/ttyUSB0:57600"},
            ["mavlink.swarm_link.endpoint", "vehicle 2", "endpoint of vehicle 1", "{id}"],
        ),
        ({"endpoint": "udpclient:127.0.0.1:{14000+id}"}, ["mavlink.swarm_link.endpoint", "byte stream"]),
        ({"endpoint": "tcp:{99999+id}"}, ["mavlink.swarm_link.endpoint", "not a port"]),
        ({"endpoint": "serial:/dev/ttyUSB{vid}:57600"}, ["mavlink.swarm_link.endpoint", "not a placeholder"]),
        ({"endpoints": {1: "tcp:5761"}}, ["mavlink.swarm_link.endpoint", "vehicle 2 has no endpoint"]),
        (
            {"endpoint": "tcp:{5760+id}", "endpoints": {9: "tcp:5799"}},
            ["mavlink.swarm_link.endpoints.9", "not a vehicle id"],
        ),
        ({"endpoint": "tcp:{5760+id}", "queue_frames": 0}, ["mavlink.swarm_link.queue_frames"]),
    ],
)
def test_a_bad_swarm_link_names_the_key_the_value_and_what_is_valid(write_yaml, base_scenario, change, fragments):
    p = write_yaml(_stream_scenario(base_scenario, **change))
    with pytest.raises(ScenarioError) as e:
        load_scenario(p)
    msg = str(e.value)
    assert str(p) in msg
    for f in fragments:
        assert f in msg, msg


@pytest.mark.parametrize(
    "top, fragments",
    [
        ({"transport": "zenoh"}, ["transport", "needs transport: mavlink"]),
        ({"clock": "lockstep"}, ["mavlink.swarm_link", "needs clock: realtime"]),
    ],
)
def test_a_swarm_link_the_rest_cannot_run_is_refused_with_why(write_yaml, base_scenario, top, fragments):
    data = _stream_scenario(base_scenario, endpoint="tcp:{5760+id}")
    data.update(top)
    with pytest.raises(ScenarioError) as e:
        load_scenario(write_yaml(data))
    for f in fragments:
        assert f in str(e.value), str(e.value)


def test_a_stack_on_the_far_end_needs_a_swarm_link(write_yaml, base_scenario):
    data = dict(base_scenario)
    data.update(transport="mavlink", clock="realtime")
    data["link"] = {**data.get("link", {}), "external": {"swarm_link": True}}
    with pytest.raises(ScenarioError, match="mavlink.swarm_link is not set"):
        load_scenario(write_yaml(data))


def test_the_radio_folder_is_made_private_and_a_link_on_its_way_is_refused(tmp_path):
    import stat

    from swarm_emu.errors import RunError
    from swarm_emu.stack.radio import _private_dir

    top = tmp_path / "swarm-emu-1000"
    _private_dir(top / "radio" / "run", top)
    for p in (top, top / "radio", top / "radio" / "run"):  # every folder on the way, not only the last
        assert stat.S_IMODE(os.stat(p).st_mode) == 0o700
    (tmp_path / "theirs").mkdir()
    os.symlink(tmp_path / "theirs", tmp_path / "swarm-emu-1001")  # made first by someone else, in /tmp
    with pytest.raises(RunError, match="not a folder of yours"):
        _private_dir(tmp_path / "swarm-emu-1001" / "radio" / "run", tmp_path / "swarm-emu-1001")
    assert not (tmp_path / "theirs" / "radio").exists()

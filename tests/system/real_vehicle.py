"""Plays a real vehicle for tests/system/test_member.py: a MAVLink system on UDP that runs the project's own
law and dynamics (vehicle.node.Node) on its own clock, as a companion computer would.

    python real_vehicle.py SCENARIO ID PORT [--silent A B] [--garbage A B]

It sends its ODOMETRY to 127.0.0.1:PORT (the stand-in's udpin endpoint) at the scenario's rate and steers
by the neighbours' ODOMETRY that comes back.  Its clock is set from the first states it hears (a swarm's
sample times are seconds since its start).  ``--silent A B``: it sends nothing from A to B (s of swarm
time); ``--garbage A B``: random bytes between its frames meanwhile.  It stops at the scenario's end.
"""

import argparse
import socket
import time

import numpy as np

from link.stream import FrameStream
from swarm_emu.scenario import initial_states, load_scenario
from swarm_emu.scenario.vehicles import node_config
from vehicle.node import Node


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("scenario")
    ap.add_argument("id", type=int)
    ap.add_argument("port", type=int)
    ap.add_argument("--silent", type=float, nargs=2, default=None)
    ap.add_argument("--garbage", type=float, nargs=2, default=None)
    a = ap.parse_args()
    sc = load_scenario(a.scenario)
    eta0, eta_dot0 = initial_states(sc)
    node = Node(node_config(sc, a.id, clock="realtime"), eta0[a.id - 1], eta_dot0[a.id - 1])
    node.warm_up()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    dst = ("127.0.0.1", a.port)
    frames = FrameStream()
    rng = np.random.default_rng(5)
    h = sc.h_s

    def read() -> list[bytes]:
        out = []
        while True:
            try:
                out += frames.feed(s.recv(65536))
            except BlockingIOError:
                return out

    give_up = time.monotonic() + 60
    heard: list[bytes] = []
    while not heard:  # announce itself until the swarm's states come back: then its clock is the swarm's
        s.sendto(node.frame(), dst)
        time.sleep(0.05)
        heard = read()
        if time.monotonic() > give_up:
            return 1
    newest_s = max(int.from_bytes(f[10:18], "little") for f in heard) * 1e-6
    node.k = int(np.ceil(newest_s / h))
    origin = time.monotonic() - node.k * h
    while node.k < sc.steps:
        deadline = origin + node.k * h
        time.sleep(max(0.0, deadline - time.monotonic()))
        got = heard + read()
        heard = []
        node.wall_us = int((time.monotonic() - origin) * 1e6)
        if got:
            node.receive_batch(got, [f[5] for f in got])
        node.step()
        t = node.t
        if a.silent and a.silent[0] <= t < a.silent[1]:
            continue
        out = node.frame()
        if a.garbage and a.garbage[0] <= t < a.garbage[1]:
            out = rng.bytes(int(rng.integers(1, 80))) + out + b"\xfd\x10\x00" + rng.bytes(5)
        s.sendto(out, dst)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""A real vehicle's stand-in (swarm_emu/up/member.py): its state taken from ODOMETRY, or LOCAL_POSITION_NED
with ATTITUDE (Fossen's Euler rates), from its sysid only; silence and return as events; the states the
link model delivered to it sent on, once each; garbage counted, never raised."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from link.lines import Line
from swarm_emu.scenario import initial_states, parse_scenario
from swarm_emu.scenario.swarmlink import ExternalVehicle
from swarm_emu.scenario.vehicles import node_config
from swarm_emu.up.member import ExternalMember
from vehicle.codec import Encoder
from vehicle.kinematics import t_theta
from vehicle.node import Node


class FakeLine(Line):
    def __init__(self):
        self.fd, self.reconnects, self.inbox, self.sent = None, 0, [], []

    @property
    def connected(self) -> bool:
        return True

    def read(self) -> bytes:
        return self.inbox.pop(0) if self.inbox else b""

    def write(self, data: bytes) -> int:
        self.sent.append(data)
        return len(data)

    def close(self) -> None:
        pass


class Mono:
    t = 100.0

    def __call__(self):
        return self.t


def _node(base_scenario, vid=3):
    base_scenario["clock"] = "realtime"
    sc = parse_scenario(base_scenario)
    eta0, ed0 = initial_states(sc)
    return Node(node_config(sc, vid, clock="realtime"), eta0[vid - 1], ed0[vid - 1])


def test_its_odometry_is_the_nodes_state_and_only_its_own_sysid_counts(base_scenario):
    node = _node(base_scenario)
    line, mono = FakeLine(), Mono()
    m = ExternalMember(ExternalVehicle(id=3, endpoint="udpin:127.0.0.1:14570"), line, node, mono)
    eta = np.array([1.0, 2.0, 3.0, 0.1, -0.2, 0.3])
    eta_dot = np.array([0.5, -0.1, 0.2, 0.01, 0.02, -0.03])
    line.inbox = [b"junk" + Encoder(3).odometry(4.0, eta, eta_dot) + Encoder(9).odometry(4.0, -eta, eta_dot)]
    m.sync(node)
    assert not m.silent and m.counts["states"] == 1 and m.counts["foreign_sysid"] == 1 and m.counts["noise_bytes"] == 4
    np.testing.assert_allclose(node.eta, eta, atol=1e-6)  # (float32 on the wire)
    np.testing.assert_allclose(node.eta_dot, eta_dot, atol=1e-5)
    mono.t += 2.0  # no state for longer than silent_after_s (1 s): a blackout, said once
    m.sync(node)
    m.sync(node)
    assert m.silent and m.counts["blackouts"] == 1 and [e["event"] for e in m.events] == ["external_silent"]
    line.inbox = [Encoder(3).odometry(6.0, eta, eta_dot)]
    mono.t += 0.5
    m.sync(node)
    assert not m.silent and m.events[-1]["event"] == "external_back" and abs(m.events[-1]["silent_s"] - 0.5) < 1e-9


def test_local_position_and_attitude_give_the_euler_rates_of_the_body_rates(base_scenario):
    node = _node(base_scenario)
    line = FakeLine()
    m = ExternalMember(ExternalVehicle(id=3, endpoint="tcp:5770", state="local_position_ned"), line, node)
    mav = mavlink2.MAVLink(None, srcSystem=3, srcComponent=1)
    att = mav.attitude_encode(1000, 0.2, -0.1, 1.0, 0.05, 0.02, -0.04).pack(mav)
    pos = mav.local_position_ned_encode(1000, 4.0, -5.0, 6.0, 0.3, 0.2, -0.1).pack(mav)
    line.inbox = [pos + att + pos]  # (a position before any attitude is not yet a state)
    m.sync(node)
    assert m.counts["states"] == 1
    rates = t_theta(0.2, -0.1) @ np.array([0.05, 0.02, -0.04])
    np.testing.assert_allclose(node.eta, [4.0, -5.0, 6.0, 0.2, -0.1, 1.0], atol=1e-6)
    np.testing.assert_allclose(node.eta_dot, np.concatenate([[0.3, 0.2, -0.1], rates]), atol=1e-6)


def test_what_the_link_delivered_to_it_is_sent_on_once_each(base_scenario):
    node = _node(base_scenario)
    line = FakeLine()
    m = ExternalMember(ExternalVehicle(id=3, endpoint="udpin:127.0.0.1:14570"), line, node)
    s1 = int(node.slot_of[1])
    node.cur_usec[s1] = 2_000_000
    node.cur_fields[s1] = [1, 2, 3, 1, 0, 0, 0, 0.5, 0, 0, 0, 0, 0]
    m.sync(node)
    m.sync(node)  # (nothing new: nothing sent again)
    assert len(line.sent) == 1 and m.counts["forwarded"] == 1
    frame = line.sent[0]
    msg = mavlink2.MAVLink(None).decode(bytearray(frame))
    assert msg.get_type() == "ODOMETRY" and msg.get_srcSystem() == 1 and msg.time_usec == 2_000_000
    assert (msg.x, msg.y, msg.z) == (1.0, 2.0, 3.0)

"""The ground-station side of a vehicle (vehicle.ground): a pymavlink client's requests and their answers."""

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from link.model import LinkParams, LinkSpec
from vehicle import params
from vehicle.consensus import Gains
from vehicle.dynamics import Limits
from vehicle.ground import LINK_LOST_S, GroundStation
from vehicle.node import Node, NodeConfig

GCS = ("127.0.0.1", 14550)
OTHER = ("127.0.0.1", 40000)


class Wire:
    """What the ground station sent, parsed back per address."""

    def __init__(self):
        self.sent: list[tuple[tuple, bytes]] = []

    def __call__(self, addr, frame) -> bool:
        self.sent.append((addr, frame))
        return True

    def messages(self, addr=GCS):
        mav = mavlink2.MAVLink(None)
        out = []
        for a, f in self.sent:
            if a == addr:
                out += mav.parse_buffer(f) or []
        return out


def _node() -> Node:
    cfg = NodeConfig(
        vid=3,
        h_s=0.02,
        steps=1000,
        offsets_m={1: (0, 0, 0), 2: (5, 0, 0), 3: (10, -5, 2)},
        gains=Gains(1.0, 1.0, 0.3, 0.3),
        limits=Limits(max_speed_mps=2.0),
        link=LinkSpec(default=LinkParams(range_m=30.0)),
        stale_s=1.0,
    )
    return Node(cfg, np.zeros(6), np.zeros(6))


@pytest.fixture
def station():
    """A vehicle whose ground-station control is open (what changes it is under test here)."""
    node, wire = _node(), Wire()
    return GroundStation(node, GCS, wire, control="open"), node, wire


@pytest.fixture
def guarded():
    """A vehicle as a default run has it: no signing key, so read only."""
    node, wire = _node(), Wire()
    return GroundStation(node, GCS, wire), node, wire


def gcs(msg_builder, sysid=255):
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=190)
    return msg_builder(mav).pack(mav)


def test_parameters_download_whole_with_the_vehicles_values(station):
    g, node, wire = station
    g.handle([(gcs(lambda m: m.param_request_list_encode(3, 1)), GCS)], 0.0)
    values = {m.param_id: m.param_value for m in wire.messages() if m.get_type() == "PARAM_VALUE"}
    assert len(values) == len(params.NAMES) == 13
    assert all(m.param_count == 13 for m in wire.messages())
    assert sorted(m.param_index for m in wire.messages()) == list(range(13))
    assert values["FORM_A"] == 1.0 and values["FORM_CHI_X"] == pytest.approx(0.3)
    assert values["LINK_RANGE_M"] == 30.0 and values["LIM_SPEED_MPS"] == 2.0 and values["LIM_ACCEL_MPS2"] == 0.0
    assert (values["FORM_H_N"], values["FORM_H_E"], values["FORM_H_D"]) == (10.0, -5.0, 2.0)
    assert struct.unpack("<i", struct.pack("<f", values["SYSID_THISMAV"]))[0] == 3  # (an INT32, bytewise)


def test_read_by_name_and_index(station):
    g, _, wire = station
    g.handle(
        [
            (gcs(lambda m: m.param_request_read_encode(3, 1, b"LINK_RANGE_M", -1)), GCS),
            (gcs(lambda m: m.param_request_read_encode(3, 1, b"", 1)), GCS),
            (gcs(lambda m: m.param_request_read_encode(3, 1, b"NO_SUCH", -1)), GCS),
        ],
        0.0,
    )
    got = [(m.param_id, m.param_value, m.param_index) for m in wire.messages()]
    assert got == [("LINK_RANGE_M", 30.0, 4), ("FORM_B", 1.0, 1)]


def test_param_set_takes_effect_is_echoed_and_recorded(station):
    g, node, wire = station
    node.k = 42
    g.handle(
        [
            (gcs(lambda m: m.param_set_encode(3, 1, b"FORM_A", 0.5, mavlink2.MAV_PARAM_TYPE_REAL32)), GCS),
            (gcs(lambda m: m.param_set_encode(3, 1, b"LINK_RANGE_M", 12.0, mavlink2.MAV_PARAM_TYPE_REAL32)), GCS),
        ],
        0.0,
    )
    assert node.cfg.gains.a == 0.5 and node.params.a == 0.5
    assert node.cfg.link.default.range_m == 12.0 and list(node._range_from_m) == [12.0, 12.0, math.inf]
    echo = [(m.param_id, m.param_value) for m in wire.messages()]
    assert echo == [("FORM_A", 0.5), ("LINK_RANGE_M", 12.0)]
    sets = [e for e in g.events if e["event"] == "param_set"]
    assert [(e["name"], e["value"], e["k"], e["by_sysid"]) for e in sets] == [
        ("FORM_A", 0.5, 42, 255),
        ("LINK_RANGE_M", 12.0, 42, 255),
    ]


@pytest.mark.parametrize(
    "name,value,why",
    [
        ("FORM_CHI_X", 1.5, "chi_x"),
        ("FORM_H_N", 3.0, "read only"),
        ("LIM_PITCH_DEG", 95.0, "(0, 89]"),
        ("LIM_PITCH_DEG", 89.5, "(0, 89]"),
        ("LINK_RANGE_M", -1.0, "or 0 (unlimited)"),
        ("FORM_A", 500.0, "(0, 100]"),
        ("FORM_A", 1e30, "(0, 100]"),
        ("FORM_B", math.nan, "finite"),
        ("LIM_SPEED_MPS", math.inf, "finite"),
    ],
)
def test_a_bad_param_set_is_refused_and_the_old_value_echoed(station, name, value, why):
    g, node, wire = station
    before = params.read(node)[name]
    g.handle(
        [(gcs(lambda m: m.param_set_encode(3, 1, name.encode(), value, mavlink2.MAV_PARAM_TYPE_REAL32)), GCS)], 0.0
    )
    assert params.read(node)[name] == before
    echo, why_text = wire.messages()
    assert echo.param_id == name and echo.param_value == pytest.approx(before)
    assert why_text.get_type() == "STATUSTEXT" and name in why_text.text  # and why, for the person at the GCS
    (e,) = g.events
    assert e["event"] == "param_refused" and why in e["why"]


def test_missions_commands_and_requested_messages(station):
    g, node, wire = station
    g.handle(
        [
            (gcs(lambda m: m.mission_request_list_encode(3, 1, 0)), GCS),
            (
                gcs(
                    lambda m: m.command_long_encode(
                        3,
                        1,
                        mavlink2.MAV_CMD_REQUEST_MESSAGE,
                        0,
                        mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                        0,
                        0,
                        0,
                        0,
                        0,
                        0,
                    )
                ),
                GCS,
            ),
            (
                gcs(
                    lambda m: m.command_long_encode(3, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
                ),
                GCS,
            ),
            (
                gcs(lambda m: m.command_int_encode(3, 1, 0, mavlink2.MAV_CMD_DO_REPOSITION, 0, 0, 0, 0, 0, 0, 0, 0, 0)),
                GCS,
            ),
        ],
        0.0,
    )
    msgs = [(m.get_type(), getattr(m, "command", None), getattr(m, "result", None)) for m in wire.messages()]
    assert msgs[0] == ("MISSION_COUNT", None, None) and wire.messages()[0].count == 0
    assert msgs[1] == ("COMMAND_ACK", mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAV_RESULT_ACCEPTED)
    assert msgs[2][0] == "AUTOPILOT_VERSION" and wire.messages()[2].uid == 3
    assert msgs[3] == ("COMMAND_ACK", mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, mavlink2.MAV_RESULT_UNSUPPORTED)
    assert msgs[4] == ("COMMAND_ACK", mavlink2.MAV_CMD_DO_REPOSITION, mavlink2.MAV_RESULT_UNSUPPORTED)


def test_messages_for_another_system_are_not_answered(station):
    g, _, wire = station
    g.handle([(gcs(lambda m: m.param_request_list_encode(5, 1)), GCS)], 0.0)
    assert wire.sent == []


def test_answers_go_only_to_addresses_that_announced_themselves(station):
    g, _, wire = station
    g.handle([(gcs(lambda m: m.param_request_read_encode(3, 1, b"FORM_A", -1)), OTHER)], 0.0)
    assert wire.messages(OTHER) == [] and len(wire.messages(GCS)) == 1  # a stranger's request: to the GCS
    hb = gcs(lambda m: m.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0))
    g.handle([(hb, OTHER), (gcs(lambda m: m.param_request_read_encode(3, 1, b"FORM_A", -1)), OTHER)], 1.0)
    assert [m.get_type() for m in wire.messages(OTHER)] == ["HOME_POSITION", "PARAM_VALUE"]  # (home: its link came up)
    assert OTHER in g.destinations()


def test_ground_station_links_come_up_and_are_lost(station):
    g, _, _ = station
    hb = gcs(lambda m: m.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0))
    g.handle([(hb, GCS)], 10.0)
    g.tick(10.0 + LINK_LOST_S - 0.1)
    g.tick(10.0 + LINK_LOST_S + 0.1)
    g.handle([(hb, GCS)], 20.0)
    assert [e["event"] for e in g.events] == ["gcs_link_up", "gcs_link_lost", "gcs_link_up"]
    assert g.events[0]["sysid"] == 255


def test_garbage_is_counted_and_a_flood_bounded(station):
    g, node, wire = station
    rng = np.random.default_rng(1)
    junk = [(rng.bytes(int(n)), GCS) for n in rng.integers(0, 300, 200)]
    junk.append((b"\xfd" + bytes(64 * 1024 - 1), GCS))
    g.handle(junk, 0.0)
    assert node.rejected["flood"] == len(junk) - 64
    assert sum(node.rejected.values()) >= node.rejected["flood"] + 1
    assert g.counts["received"] == 64 and wire.sent == []


def test_a_parameter_schedule_is_set_at_its_step_in_sim_and_refused_when_bad(write_yaml, base_scenario):
    from swarm_emu.errors import ScenarioError
    from swarm_emu.scenario import load_scenario
    from swarm_emu.sim import simulate

    base_scenario["duration_s"] = 4.0
    plain = simulate(load_scenario(write_yaml(base_scenario)))
    base_scenario["parameters"] = [{"at_s": 1.0, "vehicle": 2, "name": "LIM_SPEED_MPS", "value": 0.05}]
    sc = load_scenario(write_yaml(base_scenario))
    got = simulate(sc)
    k = 50  # 1 s at 50 Hz: the first step with the limit
    assert np.array_equal(got.eta[: k + 1], plain.eta[: k + 1])  # (sample k is the state before step k)
    speed = np.linalg.norm(got.eta_dot[k + 1 :, 1, :3], axis=1)
    assert speed.max() <= 0.05 + 1e-12 and np.linalg.norm(plain.eta_dot[k + 1 :, 1, :3], axis=1).max() > 0.1
    for bad, where in (
        ({"vehicle": 9}, "parameters[0].vehicle"),
        ({"name": "FORM_H_N"}, "parameters[0].name"),
        ({"name": "NO_SUCH"}, "parameters[0].name"),
        ({"value": 1.5, "name": "FORM_CHI_X"}, "parameters[0].value"),
    ):
        base_scenario["parameters"] = [{"at_s": 1.0, "vehicle": 2, "name": "LIM_SPEED_MPS", "value": 0.05} | bad]
        with pytest.raises(ScenarioError, match=where.replace("[", r"\[").replace("]", r"\]")):
            load_scenario(write_yaml(base_scenario))


def test_inject_failure_begins_and_ends_vehicle_faults_with_their_steps(station):
    from vehicle import faults
    from vehicle.codec import Decoder

    g, node, wire = station

    def inject(unit, ftype):
        g.handle(
            [
                (
                    gcs(
                        lambda m: m.command_long_encode(
                            3, 1, mavlink2.MAV_CMD_INJECT_FAILURE, 0, unit, ftype, 0, 0, 0, 0, 0
                        )
                    ),
                    GCS,
                )
            ],
            0.0,
        )
        (ack,) = [m for m in wire.messages() if m.get_type() == "COMMAND_ACK"][-1:]
        return ack.result

    node.k = 10
    assert inject(mavlink2.FAILURE_UNIT_SYSTEM_MOTOR, mavlink2.FAILURE_TYPE_OFF) == mavlink2.MAV_RESULT_ACCEPTED
    assert faults.step_params(node).max_accel_mps2 == math.inf  # from step 12 on
    node.k = 12
    assert faults.step_params(node).max_accel_mps2 == 0.0
    node.k = 20
    assert inject(mavlink2.FAILURE_UNIT_SYSTEM_MOTOR, mavlink2.FAILURE_TYPE_OK) == mavlink2.MAV_RESULT_ACCEPTED
    assert node.cfg.faults == ((12, 22, "thruster", 0.0),)
    node.k = 22
    assert faults.step_params(node).max_accel_mps2 == math.inf
    assert inject(mavlink2.FAILURE_UNIT_SENSOR_GPS, mavlink2.FAILURE_TYPE_WRONG) == mavlink2.MAV_RESULT_ACCEPTED
    node.k = 24
    (heard,) = Decoder().decode(node.frame())
    assert heard.position == (10.0, 0.0, 0.0)  # 10 m north of where it is (at the origin)
    assert inject(mavlink2.FAILURE_UNIT_SENSOR_BARO, mavlink2.FAILURE_TYPE_OFF) == mavlink2.MAV_RESULT_UNSUPPORTED
    kinds = [
        (e["event"], e.get("fault"), e.get("at_k", e.get("k1"))) for e in g.events if e["event"].startswith("fault")
    ]
    assert kinds == [
        ("fault_injected", "thruster", 12),
        ("fault_cleared", "thruster", 22),
        ("fault_injected", "wrong", 24),
    ]


def test_mavlink_signal_off_silences_the_vehicle_both_ways_until_ok_and_is_denied_in_lockstep(station):
    from vehicle.codec import Encoder

    g, node, wire = station

    def inject(ftype):
        g.handle(
            [
                (
                    gcs(
                        lambda m: m.command_long_encode(
                            3,
                            1,
                            mavlink2.MAV_CMD_INJECT_FAILURE,
                            0,
                            mavlink2.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL,
                            ftype,
                            0,
                            0,
                            0,
                            0,
                            0,
                        )
                    ),
                    GCS,
                )
            ],
            0.0,
        )
        return [m for m in wire.messages() if m.get_type() == "COMMAND_ACK"][-1].result

    assert node.transmits
    assert inject(mavlink2.FAILURE_TYPE_OFF) == mavlink2.MAV_RESULT_ACCEPTED
    assert node.transmits  # two steps from now, as every live fault
    neighbour = Encoder(1)
    for _ in range(2):
        node.receive_batch([neighbour.odometry(node.t, np.zeros(6), np.zeros(6))], [1])
        node.step()
    assert not node.transmits  # step 2: it sends nothing
    j = node.slot_of[1]
    before = int(node.cur_usec[j])
    for _ in range(5):
        node.receive_batch([neighbour.odometry(node.t, np.zeros(6), np.zeros(6))], [1])
        node.step()
        assert node.cur_usec[j] == before  # and takes nothing it hears (what it had ages, as in a blackout)
    assert node.accounting()[1]["blackout"] == 5 and node.accounting()[1]["delivered"] == 2
    assert inject(mavlink2.FAILURE_TYPE_OK) == mavlink2.MAV_RESULT_ACCEPTED
    for _ in range(2):
        node.step()
    assert node.transmits
    node.receive_batch([neighbour.odometry(node.t, np.zeros(6), np.zeros(6))], [1])
    node.step()
    assert node.cur_usec[j] > before
    g.radio_off_allowed = False  # (lockstep: a vehicle that sends nothing would hold the swarm)
    assert inject(mavlink2.FAILURE_TYPE_OFF) == mavlink2.MAV_RESULT_DENIED


def _acks(wire):
    return [m.result for m in wire.messages() if m.get_type() == "COMMAND_ACK"]


def test_by_default_a_ground_station_reads_but_cannot_change_the_vehicle(guarded):
    g, node, wire = guarded
    assert g.control == "read_only"
    motor_off = gcs(
        lambda m: m.command_long_encode(
            3,
            1,
            mavlink2.MAV_CMD_INJECT_FAILURE,
            0,
            mavlink2.FAILURE_UNIT_SYSTEM_MOTOR,
            mavlink2.FAILURE_TYPE_OFF,
            0,
            0,
            0,
            0,
            0,
        )
    )
    deafen = gcs(lambda m: m.param_set_encode(3, 1, b"LINK_RANGE_M", 0.01, mavlink2.MAV_PARAM_TYPE_REAL32))
    g.handle([(motor_off, GCS), (deafen, GCS), (motor_off, GCS)], 0.0)
    assert node.cfg.faults == () and node.cfg.link.default.range_m == 30.0
    msgs = wire.messages()
    assert _acks(wire) == [mavlink2.MAV_RESULT_DENIED] * 2
    (echo,) = [m for m in msgs if m.get_type() == "PARAM_VALUE"]
    assert (echo.param_id, echo.param_value) == ("LINK_RANGE_M", 30.0)  # the value still in force
    (told,) = [m for m in msgs if m.get_type() == "STATUSTEXT"]  # once a second per source, not per request
    assert "--gcs-control open" in told.text and told.severity == mavlink2.MAV_SEVERITY_WARNING
    assert g.counts["control_refused"] == 3
    assert [(e["event"], e["what"]) for e in g.events] == [
        ("gcs_control_refused", f"COMMAND {mavlink2.MAV_CMD_INJECT_FAILURE}"),
        ("gcs_control_refused", "PARAM_SET LINK_RANGE_M"),
    ]
    g.handle([(motor_off, GCS)], 1.5)
    assert len([m for m in wire.messages() if m.get_type() == "STATUSTEXT"]) == 2
    wire.sent.clear()
    g.handle(
        [
            (gcs(lambda m: m.param_request_list_encode(3, 1)), GCS),
            (
                gcs(
                    lambda m: m.command_long_encode(
                        3,
                        1,
                        mavlink2.MAV_CMD_REQUEST_MESSAGE,
                        0,
                        mavlink2.MAVLINK_MSG_ID_HOME_POSITION,
                        0,
                        0,
                        0,
                        0,
                        0,
                        0,
                    )
                ),
                GCS,
            ),
        ],
        2.0,
    )
    types = [m.get_type() for m in wire.messages()]
    assert types.count("PARAM_VALUE") == 13 and "HOME_POSITION" in types and _acks(wire) == [0]


def test_with_a_key_only_signed_frames_change_the_vehicle():
    from vehicle.signing import Signer, Verifier

    key = bytes(range(32))
    node, wire = _node(), Wire()
    g = GroundStation(node, GCS, wire, verifier=Verifier(key, require=False))
    assert g.control == "signed"
    unsigned = gcs(lambda m: m.param_set_encode(3, 1, b"FORM_A", 0.5, mavlink2.MAV_PARAM_TYPE_REAL32))
    g.handle([(unsigned, GCS)], 0.0)
    assert node.cfg.gains.a == 1.0 and g.counts["control_refused"] == 1
    told = [m.text for m in wire.messages() if m.get_type() == "STATUSTEXT"]
    assert told == ["Refused: unsigned. Sign with the run's key"]
    g.handle([(Signer(key, link_id=7).sign(unsigned), GCS)], 0.1)
    assert node.cfg.gains.a == 0.5 and g.counts["control_refused"] == 1
    forged = bytearray(Signer(bytes(32), link_id=7).sign(unsigned))  # signed, with another key
    g.handle([(bytes(forged), GCS)], 0.2)
    assert node.rejected["bad_signature"] == 1
    with pytest.raises(ValueError, match="needs a key"):
        GroundStation(node, GCS, wire, control="signed")


def test_state_changes_and_parameter_lists_are_held_to_a_budget_per_source(station):
    from vehicle.gcs_access import CHANGES_PER_S

    g, node, wire = station
    sets = [
        (gcs(lambda m, i=i: m.param_set_encode(3, 1, b"FORM_A", 1.0 + i / 100, mavlink2.MAV_PARAM_TYPE_REAL32)), GCS)
        for i in range(60)
    ]
    g.handle(sets, 0.0)
    assert node.rejected["flood"] == 60 - CHANGES_PER_S
    assert node.cfg.gains.a == pytest.approx(1.0 + (CHANGES_PER_S - 1) / 100, abs=1e-6)  # the last within budget
    (e,) = [e for e in g.events if e["event"] == "param_set"]  # (one step: one event, the last value)
    g.handle(list(reversed(sets)), 0.5)  # half a second later: five more tokens
    assert node.rejected["flood"] == 60 - CHANGES_PER_S + 55
    assert node.cfg.gains.a == pytest.approx(1.0 + 55 / 100, abs=1e-6)
    wire.sent.clear()
    lists = [(gcs(lambda m: m.param_request_list_encode(3, 1)), GCS)] * 20
    g.handle(lists, 10.0)
    assert len(wire.messages()) == 13  # one whole list, not twenty: no amplification
    g.handle(lists[:1], 11.0)
    assert len(wire.messages()) == 26


def test_a_fault_already_on_is_not_injected_again_and_live_faults_are_capped(station):
    from vehicle.ground import MAX_LIVE_FAULTS

    g, node, wire = station

    def inject(unit, ftype, now):
        g.handle(
            [
                (
                    gcs(
                        lambda m: m.command_long_encode(
                            3, 1, mavlink2.MAV_CMD_INJECT_FAILURE, 0, unit, ftype, 0, 0, 0, 0, 0
                        )
                    ),
                    GCS,
                )
            ],
            now,
        )
        return _acks(wire)[-1]

    for i in range(5):
        assert inject(mavlink2.FAILURE_UNIT_SYSTEM_MOTOR, mavlink2.FAILURE_TYPE_OFF, i) == mavlink2.MAV_RESULT_ACCEPTED
    assert len(node.cfg.faults) == 1  # on already: nothing changed
    t = 10.0
    for _ in range(MAX_LIVE_FAULTS):  # on, off, on, off, ...: each begun is one more fault to check every step
        inject(mavlink2.FAILURE_UNIT_SYSTEM_MOTOR, mavlink2.FAILURE_TYPE_OK, t)
        node.k += 5
        inject(mavlink2.FAILURE_UNIT_SYSTEM_MOTOR, mavlink2.FAILURE_TYPE_OFF, t + 0.5)
        t += 1.0
    assert len(node.cfg.faults) == MAX_LIVE_FAULTS
    assert _acks(wire)[-1] == mavlink2.MAV_RESULT_DENIED and g.counts["fault_cap"] >= 1
    assert [e["event"] for e in g.events].count("gcs_fault_cap") == 1


def test_every_parameter_is_bounded_as_its_scenario_key_is(write_yaml, base_scenario):
    """One declaration: a value the file refuses is refused on the wire, and one it takes is taken."""
    from swarm_emu.errors import ScenarioError
    from swarm_emu.scenario import load_scenario

    keys = {
        "FORM_A": ("control", "a"),
        "FORM_B": ("control", "b"),
        "FORM_CHI_X": ("control", "chi_x"),
        "FORM_CHI_V": ("control", "chi_v"),
        "LIM_SPEED_MPS": ("limits", "max_speed_mps"),
        "LIM_RATE_DPS": ("limits", "max_rate_dps"),
        "LIM_ACCEL_MPS2": ("limits", "max_accel_mps2"),
        "LIM_PITCH_DEG": ("limits", "max_pitch_deg"),
    }
    assert set(keys) | {"LINK_RANGE_M"} == set(params.BOUNDS)
    for name, (section, key) in keys.items():
        b = params.BOUNDS[name]
        for value in (b.lo, b.hi, b.hi * 5, (b.lo + b.hi) / 2, b.hi - 1e-9, -1.0):
            wire_ok = params.check(name, value) is None and value != 0
            data = {**base_scenario, section: {key: value}}
            try:
                load_scenario(write_yaml(data))
                file_ok = True
            except ScenarioError as e:
                file_ok = False
                assert f"{section}.{key}" in str(e)
            assert wire_ok == file_ok, (name, value, params.check(name, value))


def test_sets_of_one_parameter_in_one_step_are_one_event(station):
    g, node, _ = station
    node.k = 7
    g.handle(
        [
            (gcs(lambda m, v=v: m.param_set_encode(3, 1, b"FORM_A", v, mavlink2.MAV_PARAM_TYPE_REAL32)), GCS)
            for v in (0.5, 0.75, 2.0)
        ],
        0.0,
    )
    (e,) = [e for e in g.events if e["event"] == "param_set"]
    assert (e["name"], e["value"], e["k"]) == ("FORM_A", 2.0, 7) and node.cfg.gains.a == 2.0


def test_the_replay_is_written_only_if_it_loads_and_keeps_the_last_set_of_each_step(
    tmp_path, write_yaml, base_scenario
):
    from swarm_emu.scenario import load_scenario
    from swarm_emu.up.collect import _write_replay

    sc = load_scenario(write_yaml(base_scenario))
    ev = [
        {"event": "param_set", "vehicle": 2, "name": "FORM_A", "value": v, "k": k, "t": k / 50}
        for k, v in ((10, 0.5), (10, 0.7), (20, 2.0))
    ]
    assert _write_replay(sc, tmp_path, ev) == ("scenario-replay.yaml", None)
    replay = load_scenario(tmp_path / "scenario-replay.yaml")
    assert [(p.at_s, p.value) for p in replay.parameters] == [(0.2, 0.7), (0.4, 2.0)]
    from swarm_emu.scenario.spec import MAX_PARAMETER_SETS

    flood = [
        {"event": "param_set", "vehicle": 2, "name": "FORM_A", "value": 1.0, "k": k, "t": k / 50}
        for k in range(MAX_PARAMETER_SETS + 1)
    ]
    name, why = _write_replay(sc, tmp_path, flood)
    assert name is None and "do not make a scenario that loads" in why and "parameters" in why
    assert not (tmp_path / "scenario-replay.yaml").exists()

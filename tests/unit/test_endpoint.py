"""Swarm-link endpoints in ArduPilot's syntax (link/endpoint.py): what parses, and the errors."""

from __future__ import annotations

import pytest

from link.endpoint import Endpoint, parse_endpoint


@pytest.mark.parametrize(
    "text, want",
    [
        ("serial:/dev/ttyUSB0:57600", Endpoint("serial", device="/dev/ttyUSB0", baud=57600)),
        ("uart:/dev/ttyAMA0:115200", Endpoint("serial", device="/dev/ttyAMA0", baud=115200)),
        ("tcp:5762:wait", Endpoint("tcp", host="127.0.0.1", port=5762, wait=True)),
        ("tcp:5762", Endpoint("tcp", host="127.0.0.1", port=5762)),
        ("tcp:0.0.0.0:5762", Endpoint("tcp", host="0.0.0.0", port=5762)),
        ("tcpclient:192.0.2.10:9200", Endpoint("tcpclient", host="192.0.2.10", port=9200)),
        ("udpclient:127.0.0.1:14700", Endpoint("udpclient", host="127.0.0.1", port=14700)),
    ],
)
def test_endpoints_parse_as_ardupilot_writes_them(text, want):
    e = parse_endpoint(text)
    assert e == want
    assert e.stream == (want.kind != "udpclient")
    assert parse_endpoint(str(e)) == e, "written back, it parses to itself"


@pytest.mark.parametrize(
    "text, what",
    [
        ("serial:/dev/ttyUSB0", "serial:DEVICE:BAUD"),
        ("serial:ttyUSB0:57600", "not a device path"),
        ("serial:/dev/ttyUSB0:fast", "not a baud rate"),
        ("serial:/dev/ttyUSB0:12", "not a baud rate"),
        ("tcp:99999:wait", "not a port"),
        ("tcpclient:modem:9200", "not an IPv4 address"),
        ("tcpclient:10.1:9200", "not a dotted IPv4"),
        ("tcpclient:192.0.2.10", "tcpclient:HOST:PORT"),
        ("bluetooth:aa:bb", "not a kind of endpoint"),
        ("/dev/ttyUSB0", "not an endpoint"),
    ],
)
def test_a_bad_endpoint_says_what_is_wrong_and_what_is_valid(text, what):
    with pytest.raises(ValueError) as e:
        parse_endpoint(text)
    assert what in str(e.value) and repr(text) in str(e.value)

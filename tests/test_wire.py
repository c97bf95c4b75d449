"""Wire contract: keys, round trips of every message, and rejection of each kind of bad payload."""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from protocols import wire
from protocols.zenoh_config import zenoh_config_dict, zenoh_config_json5

S = "sess-1"

MESSAGES = [
    wire.StressSample(S, 3, 3, 0.2, 0.2, 0.001, 1.0, 0.05, 120.5, -0.3, 40.0, 80.5, 120.5, 33.0, 121.0,
                      2.0, 0.01, 121.0, 4.5, setpoint=100.0),
    wire.StressSample(S, 0, 0, 0.05, 0.05, 0.0, 1.0, 0.0, 1.0, 0.0, 0.5, 0.5, None, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0),
    wire.StateSnapshot(S, 1, 0.5, 0.5, 0.0, [10.0, 10.0, 10.0], [5.0, 0.0],
                       [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], [1.0, 1.4], [0, 2]),
    wire.ActuatorCommand(S, 7, 8, 2.5, None, "pid"),
    wire.ActuatorCommand(S, 8, 9, 0.0, 0.02, "pid"),
    wire.ControllerTelemetry(S, 2, 8, 0.4, "pid", 100.0, 120.0, None, 2.5, {"p": 1.0, "i": 0.5, "sat": False}),
    wire.Status(S, "running", "lockstep", "extruder", 10, 0.5, 0.5, 2.0, 0.01, True, 9, 1, 0),
    wire.Event(S, 0, 0.0, "command_rejected", "stale", {"reason": "stale", "tick": 3, "field": None}),
]


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_round_trip(msg):
    payload = wire.encode(msg)
    assert isinstance(payload, bytes)
    d = json.loads(payload.decode("utf-8"))
    assert d["v"] == wire.SCHEMA_VERSION == 1 and d["type"] == type(msg).__name__
    assert wire.decode(payload) == msg
    assert wire.decode(payload, type(msg)) == msg
    assert wire.encode(wire.decode(payload)) == payload  # canonical


def test_every_message_type_is_covered():
    assert {type(m).__name__ for m in MESSAGES} == set(wire.MESSAGES)


def test_nan_eta_is_encoded_as_null_and_numpy_values_are_accepted():
    m = dataclasses.replace(MESSAGES[0], eta_r=float("nan"), omega=np.float64(1.5), tick=np.int64(3))
    d = json.loads(wire.encode(m))
    assert d["eta_r"] is None and d["omega"] == 1.5 and d["tick"] == 3
    assert b"NaN" not in wire.encode(m)


def test_encode_refuses_non_finite_elsewhere():
    with pytest.raises(wire.WireError, match="sigma_xy"):
        wire.encode(dataclasses.replace(MESSAGES[0], sigma_xy=math.inf))
    with pytest.raises(wire.WireError, match="omega"):
        wire.encode(wire.ActuatorCommand(S, 0, 1, float("nan")))
    with pytest.raises(wire.WireError, match="not a wire message"):
        wire.encode({"v": 1})


GOOD = {"v": 1, "type": "ActuatorCommand", "session": S, "seq": 0, "tick": 1, "omega": 1.0,
        "gamma0": None, "source": "x"}


def _with(**kw):
    d = {**GOOD, **kw}
    return json.dumps({k: v for k, v in d.items() if v is not _DROP}).encode()


_DROP = object()


@pytest.mark.parametrize("payload, fragment, field", [
    (b"\xff\xfe", "not UTF-8", None),
    (b"{oops", "not JSON", None),
    (b"[1, 2]", "not a JSON object", None),
    (b'"text"', "not a JSON object", None),
    (_with(v=_DROP), "missing field 'v'", "v"),
    (_with(v=2), "unsupported schema version 2", "v"),
    (_with(v="1"), "expected an integer", "v"),
    (_with(type=_DROP), "missing field 'type'", "type"),
    (_with(type="Nope"), "unknown message type", "type"),
    (_with(type="Event"), "expected ActuatorCommand", "type"),
    (_with(omega=_DROP), "missing field 'omega'", "omega"),
    (_with(extra=1), "unknown field 'extra'", "extra"),
    (_with(omega="1.0"), "expected a number", "omega"),
    (_with(omega=True), "expected a number, got boolean", "omega"),
    (_with(tick=1.0), "expected an integer", "tick"),
    (_with(tick=False), "expected an integer", "tick"),
    (_with(source=3), "expected a string", "source"),
    (_with(omega=-0.5), "must be >= 0", "omega"),
    (_with(gamma0=-0.1), "must be >= 0", "gamma0"),
    (_with(tick=-1), "must be >= 0", "tick"),
    (_with(session="a/b"), "forbidden character", "session"),
    (_with(source=""), "must not be empty", "source"),
    (_with(omega=1.0).replace(b"1.0", b"NaN"), "non-finite number NaN", "omega"),
    (_with(omega=1.0).replace(b"1.0", b"Infinity"), "non-finite number Infinity", "omega"),
    (_with(omega=1.0).replace(b"1.0", b"-Infinity"), "non-finite", "omega"),
])
def test_decode_rejects(payload, fragment, field):
    with pytest.raises(wire.WireError) as info:
        wire.decode(payload, wire.ActuatorCommand if b'"Event"' in payload else None)
    assert fragment in str(info.value)
    assert info.value.field == field
    assert isinstance(info.value, ValueError)


def test_decode_rejects_bad_nested_and_shape_values():
    ev = json.loads(wire.encode(MESSAGES[-1]))
    bad = json.dumps({**ev, "detail": {"x": 1}}).replace('"x": 1', '"x": NaN').encode()
    with pytest.raises(wire.WireError, match=r"detail\.x"):
        wire.decode(bad)
    snap = json.loads(wire.encode(MESSAGES[2]))
    with pytest.raises(wire.WireError, match="positions"):
        wire.decode(json.dumps({**snap, "positions": [[1.0, 2.0]] * 2}).encode())
    with pytest.raises(wire.WireError, match="radii"):
        wire.decode(json.dumps({**snap, "radii": [1.0]}).encode())
    st = json.loads(wire.encode(MESSAGES[6]))
    with pytest.raises(wire.WireError, match="state"):
        wire.decode(json.dumps({**st, "state": "dancing"}).encode())
    with pytest.raises(wire.WireError, match="controller_alive"):
        wire.decode(json.dumps({**st, "controller_alive": 1}).encode())


def test_optional_fields_may_be_omitted():
    d = {k: v for k, v in GOOD.items() if k not in ("gamma0", "source")}
    cmd = wire.decode(json.dumps(d).encode())
    assert cmd.gamma0 is None and cmd.source == "controller"


def test_keys_and_session_validation():
    assert wire.stress_key(S) == "shearloop/sess-1/sim/stress"
    assert wire.snapshot_key(S) == "shearloop/sess-1/sim/snapshot"
    assert wire.status_key(S) == "shearloop/sess-1/sim/status"
    assert wire.sim_alive_key(S) == "shearloop/sess-1/sim/alive"
    assert wire.actuator_key(S) == "shearloop/sess-1/actuator/ocs"
    assert wire.telemetry_key(S) == "shearloop/sess-1/controller/telemetry"
    assert wire.controller_alive_key(S, "pid-1") == "shearloop/sess-1/controller/alive/pid-1"
    assert wire.controller_alive_glob(S) == "shearloop/sess-1/controller/alive/**"
    assert wire.events_key(S) == "shearloop/sess-1/events"
    assert wire.key(S, "a", "b/c") == "shearloop/sess-1/a/b/c"
    for bad in ("", "a/b", "a*", "a$b", "a#", "a?", "a b", "a\tb", 3, None, "x" * 129):
        with pytest.raises(wire.WireError):
            wire.validate_session(bad)
    with pytest.raises(wire.WireError):
        wire.controller_alive_key(S, "a/b")


def test_docs_page_lists_every_message_and_field():
    from pathlib import Path

    text = (Path(__file__).resolve().parent.parent / "docs" / "wire.md").read_text()
    for name, cls in wire.MESSAGES.items():
        assert f"### {name}" in text
        for f in dataclasses.fields(cls):
            assert f"| {f.name} " in text or f", {f.name} " in text or f"| {f.name}," in text, (name, f.name)
    for suffix in (wire.STRESS, wire.SNAPSHOT, wire.STATUS, wire.SIM_ALIVE, wire.ACTUATOR, wire.TELEMETRY,
                   wire.EVENTS, "controller/alive/<id>"):
        assert f"`{suffix}`" in text


def test_zenoh_config_default_is_loopback_peer_without_multicast(tmp_path):
    d = zenoh_config_dict(listen=["tcp/127.0.0.1:7447"], connect=["tcp/127.0.0.1:7448"])
    assert d["mode"] == "peer" and d["scouting"]["multicast"]["enabled"] is False
    assert d["listen"]["endpoints"] == ["tcp/127.0.0.1:7447"]
    assert d["connect"]["endpoints"] == ["tcp/127.0.0.1:7448"]
    with pytest.raises(ValueError, match="endpoint"):
        zenoh_config_dict(listen=["127.0.0.1:7447"])
    f = tmp_path / "z.json5"
    f.write_text('{mode: "client", connect: {endpoints: ["tcp/10.0.0.1:7447"]}}')
    assert zenoh_config_json5(config_file=f).startswith("{mode")
    with pytest.raises(ValueError, match="JSON5"):
        zenoh_config_json5(config_file=f, listen=["tcp/127.0.0.1:1"])
    import zenoh

    zenoh.Config.from_json5(zenoh_config_json5(listen=["tcp/127.0.0.1:7447"]))  # zenoh accepts it


def test_free_ports_lie_below_the_ephemeral_range_and_are_free():
    """A fresh loopback port is never one the OS may hand to an outgoing connection (a retrying
    client could otherwise self-connect to it before the server binds it), and it can be bound."""
    import socket

    from protocols.zenoh_config import _ephemeral_floor, free_tcp_port

    ports = {free_tcp_port() for _ in range(20)}
    assert all(p < _ephemeral_floor() for p in ports) and len(ports) > 10
    with socket.socket() as s:
        s.bind(("127.0.0.1", ports.pop()))

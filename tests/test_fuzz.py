"""Property-based fuzzing (hypothesis) of everything that reads bytes from the network.

1. The codec: any bytes, any JSON object built from a message's members and hostile values,
   decode to a message or raise :class:`WireError`, never anything else; whatever decodes
   re-encodes.
2. The server's command gate: any payload stream leaves it consistent (no exception, only an
   announced controller's omega is ever applied, every event it emits encodes).
3. Live: hypothesis-generated payloads on every key against the real sim server and controller
   host (``shearloop.bench.fuzzer.run``): no crash, no hijack, bounded memory.

Examples are derandomized (same examples every run) and their number is kept small for CI; the
long run is ``shearloop bench fuzz`` (README).
"""
from __future__ import annotations

import json
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocols import wire
from shearloop.bench import fuzzer as fuzz
from sim_server.failsafe import Limits, Supervisor

SID = "fuzz"
FAST = settings(max_examples=300, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

json_leaf = st.one_of(st.none(), st.booleans(), st.integers(min_value=-(10 ** 30), max_value=10 ** 30),
                      st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=40),
                      st.sampled_from(["\ud800", "x" * 200, "a/b", ""]))
json_value = st.recursive(json_leaf, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c,
                                                                                           max_size=4),
                          max_leaves=12)


def message_like(key: str) -> st.SearchStrategy[bytes]:
    """A valid message of ``key`` with members replaced, added or removed by hypothesis."""
    base = fuzz.valid_message(key, SID, __import__("random").Random(0))
    names = st.sampled_from(sorted(base)) | st.text(max_size=12)

    @st.composite
    def build(draw) -> bytes:
        d = dict(base)
        for name in draw(st.lists(names, max_size=4)):
            if draw(st.booleans()):
                d[name] = draw(json_value)
            else:
                d.pop(name, None)
        text = json.dumps(d)  # NaN / Infinity tokens and \ud800 escapes come out as such
        if draw(st.booleans()) and len(d) > 2:  # a member named twice
            k = draw(st.sampled_from(sorted(d)))
            text = text[:-1] + f", {json.dumps(k)}: {json.dumps(draw(json_value))}}}"
        return text.encode("utf-8", "surrogatepass")

    return build()


def hostile(key: str) -> st.SearchStrategy[bytes]:
    return st.one_of(st.binary(max_size=200), message_like(key),
                     st.builds(fuzz.payload, st.just(key), st.just(SID), st.randoms(use_true_random=False)))


PAYLOAD_KEYS = [k for k in fuzz.KEYS if k != "controller/alive"]


@pytest.mark.parametrize("key", PAYLOAD_KEYS)
@FAST
@given(data=st.data())
def test_decode_raises_only_wire_errors(key, data):
    payload = data.draw(hostile(key))
    try:
        msg = wire.decode(payload)
    except wire.WireError as e:
        assert len(str(e)) <= 400 and (e.field is None or len(e.field) <= 64)
        str(e).encode("utf-8")  # always encodable: the server echoes it
        return
    again = wire.decode(wire.encode(msg))
    assert again == msg or any(isinstance(v, float) and math.isnan(v) for v in vars(msg).values())


@FAST
@given(payloads=st.lists(hostile("actuator/ocs"), min_size=1, max_size=20), controllers=st.booleans())
def test_the_command_gate_never_breaks_and_never_obeys_strangers(payloads, controllers):
    lim = Limits(omega_min=0.0, omega_max=20.0, max_step=25.0)
    sup = Supervisor(SID, lim, 1.0, 0.01, lockstep=False, now=0.0)
    if controllers:
        sup.on_liveliness("real", True, 0.0)
    for i, p in enumerate(payloads):
        sup.on_payload(p, next_tick=i, now=0.01 * i)
        omega, _ = sup.begin_tick(i)
        assert math.isfinite(omega) and 0.0 <= omega <= 20.0
        for kind, message, detail in sup.drain_events():
            ev = wire.Event(SID, 0, 0.0, kind, message, detail)
            assert len(wire.encode(ev)) < 4096
    if not controllers:
        assert sup.omega == 1.0 and sup.commands_applied == 0  # "intruder" has no token
    assert len(sup.pending) <= 16


def test_live_processes_survive_hypothesis_payloads_on_every_key(tmp_path):
    """~300 hypothesis examples per key, flooded at the real server + controller host."""
    drawn: dict[str, list[bytes]] = {k: [] for k in PAYLOAD_KEYS}

    @settings(max_examples=300, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    @given(data=st.data())
    def collect(data):
        for k in PAYLOAD_KEYS:
            drawn[k].append(data.draw(hostile(k)))

    collect()
    results = fuzz.run(300, keys=fuzz.KEYS, workdir=tmp_path, settle_s=1.5,
                       payloads=lambda k: drawn.get(k))
    assert [r.key for r in results] == list(fuzz.KEYS)
    for r in results:
        assert not r.crashes, (r.key, r.crashes, (tmp_path / "fuzz-server.log").read_text()[-2000:])
        assert r.hijacks == 0, (r.key, r.foreign_omegas, r.failsafe, r.answered)
        assert r.answered >= 0.8, (r.key, r.answered)
        assert r.server_rss[-1] - r.server_rss[0] < 40 and r.host_rss[-1] - r.host_rss[0] < 40, r
    assert sum(r.sent for r in results[:4]) >= 4 * 250

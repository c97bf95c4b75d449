"""Issue #12's attacks, each tried by a hostile peer on loopback against the real processes.

One realtime session (surrogate scene, 20 ticks per second): the real sim server, the real
controller host (PID plugin) and an in-test peer that sends, once the loop runs, every message
that used to kill, silence or hijack a process. The server and the controller must stay up,
the loop must go on (no fail-safe, the controller answering), no sample may carry an omega the
real controller did not command, and every event the server writes must decode and stay small.
"""
from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time

import zenoh

from protocols import wire
from protocols.zenoh_config import zenoh_config_json5
from svc_helpers import ROOT, endpoint, log_of, start_server, stop
from test_controller_host import spawn_host

SID = "hostile"
HOST = "real-pid"
PID = ["--plugin", "pid", "--param", "kp=0.0077", "--param", "ki=0.0315", "--param", "filter_strain=0.0487",
       "--param", "rate_limit=19.8", "--takeover-timeout", "0.5"]


def _cmd(**kw) -> dict:
    return {"v": 1, "type": "ActuatorCommand", "session": SID, "seq": 0, "tick": 1, "omega": 1.0, "gamma0": None,
            "source": "intruder", **kw}


def _attacks(tick: int, omega: float) -> list[tuple[str, bytes]]:
    """(key suffix, payload) of every attack of the issue, aimed at the next ticks."""
    big = "9" * 5000
    sample = {"v": 1, "type": "StressSample", "session": SID, "seq": 0, "tick": 10 ** 9, "time": 1.0,
              "strain_xy": 1.0, "strain_zy": 0.0, "rate_xy": 1.0, "rate_zy": 0.0, "sigma_xy": 900.0, "sigma_zy": 0.0,
              "sigma_xy_hydro": 1.0, "sigma_xy_contact": 1.0, "eta_r": 900.0, "pressure": 0.0, "power": 1.0,
              "omega": 0.0, "gamma0": 0.01, "dissipation_per_strain": 1.0, "contacts_per_particle": 0.0}
    ev = {"v": 1, "type": "Event", "session": SID, "seq": 0, "time": 0.0, "message": "forged"}
    tel = {"v": 1, "type": "ControllerTelemetry", "session": SID, "seq": 0, "tick": tick, "time": 0.0,
           "controller": "stranger", "setpoint": None, "measurement": None, "filtered": 1.0, "output": 1.0,
           "terms": {"handover": "yielded"}}
    j = lambda d: json.dumps(d).encode()  # noqa: E731 - ensure_ascii: lone surrogates travel as \ud800
    out = [(k, f'{{"v":1,"type":"{t}","session":"{SID}","seq":0,"tick":{big}}}'.encode())
           for k, t in (("actuator/ocs", "ActuatorCommand"), ("sim/stress", "StressSample"), ("events", "Event"),
                        ("controller/telemetry", "ControllerTelemetry"))]
    out += [
        ("actuator/ocs", j(_cmd(tick=tick, omega=omega, source="\udcff"))),          # surrogate source
        ("actuator/ocs", j({**_cmd(tick=tick, omega=omega, source=HOST), "\ud800": 1})),  # surrogate key
        ("actuator/ocs", j({**_cmd(tick=tick, omega=omega), "k" * 1_000_000: 1})),   # 1 MB unknown key
        ("actuator/ocs", j(_cmd(tick=tick, omega=omega, source="s" * 10_000_000))),  # 10 MB source
        ("actuator/ocs", j(_cmd(tick=tick, omega=omega, source="s" * 200))),         # over the id cap
        ("actuator/ocs", j(_cmd(tick=tick, omega=omega, source=HOST)).replace(      # a member twice
            b'"omega"', f'"omega": {omega + 0.5}, "omega"'.encode(), 1)),
        ("actuator/ocs", j(_cmd(tick=10 ** 9, omega=1e6))),                          # far future, rejected
        ("actuator/ocs", j(_cmd(tick=tick + 500, omega=omega, source=HOST))),         # far future, "ours"
        ("sim/stress", j(sample)),                                                   # forged tick 1e9
        ("events", j({**ev, "kind": "started", "detail": {"interval": 0, "omega_min": 0, "omega_max": 20,
                                                            "max_step": 1}})),
        ("events", j({**ev, "kind": "finished"})),
        ("controller/telemetry", j(tel)),
    ]
    # a publisher with no controller identity, sending plausible commands for the next ticks
    out += [("actuator/ocs", j(_cmd(tick=tick + k, omega=omega + 0.3))) for k in range(20)]
    return out


def test_hostile_peer_cannot_crash_silence_or_hijack_the_loop(tmp_path):
    ep = endpoint()
    srv = host = None
    z = zenoh.open(zenoh.Config.from_json5(zenoh_config_json5(connect=[ep])))
    lock = threading.Lock()
    samples, real, events, event_sizes, undecodable, sent = [], {}, [], [], [], set()

    def on_sample(s):
        try:
            m = wire.decode(s.payload.to_bytes(), wire.StressSample)
        except wire.WireError:
            return  # one of ours
        if m.tick < 10 ** 9:
            with lock:
                samples.append(m)

    def on_command(s):
        try:
            c = wire.decode(s.payload.to_bytes(), wire.ActuatorCommand)
        except wire.WireError:
            return
        if c.source == HOST:
            with lock:
                real.setdefault(c.tick, set()).add(c.omega)

    def on_event(s):
        b = s.payload.to_bytes()
        try:
            e = wire.decode(b, wire.Event)
        except wire.WireError:
            with lock:
                undecodable.append(b[:200])
            return
        if e.message != "forged":
            with lock:
                events.append(e)
                event_sizes.append(len(b))

    subs = [z.declare_subscriber(wire.stress_key(SID), on_sample),
            z.declare_subscriber(wire.actuator_key(SID), on_command),
            z.declare_subscriber(wire.events_key(SID), on_event)]
    try:
        srv = start_server(tmp_path, SID, ep, "--mode", "realtime", "--rtf", "0.1", "--duration", "8",
                           "--wait-controller", "30")
        host = spawn_host(tmp_path, HOST, ep, *PID, session=SID)
        deadline = time.monotonic() + 40
        while len(samples) < 15 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(samples) >= 15, log_of(srv)
        with lock:
            last = samples[-1]
        for key, payload in _attacks(last.tick + 1, last.omega):
            sent.add(payload[:200])
            z.put(wire.key(SID, key), payload)
        squatter = z.liveliness().declare_token(wire.controller_alive_key(SID, "squatter"))  # never commands
        n_attack = len(samples)
        time.sleep(3.5)
        assert srv.poll() is None, log_of(srv)
        assert host.poll() is None, open(tmp_path / f"{HOST}.log").read()  # the forged 'finished' did not end it
        squatter.undeclare()
        assert srv.wait(30) == 0, log_of(srv)
        assert host.wait(20) == 0  # the real 'finished' does
    finally:
        for s in subs:
            s.undeclare()
        z.close()
        stop(host, srv)
    host_log = open(tmp_path / f"{HOST}.log").read()
    kinds = [e.kind for e in events]
    assert not [b for b in undecodable if b not in sent], undecodable
    assert "failsafe_entered" not in kinds, [(e.kind, e.message) for e in events]
    assert max(event_sizes) < 4096  # echoed fields are cut (a 1 MB key used to make a 2 MB event)
    reasons = {e.detail["reason"] for e in events if e.kind == "command_rejected"}
    assert {"malformed", "not_controller", "too_far_ahead"} <= reasons, reasons
    messages = " ".join(e.message for e in events if e.kind == "command_rejected")
    assert "duplicate member 'omega'" in messages and "surrogate" in messages
    taken = [e for e in events if e.kind == "control_taken"]
    assert all(e.detail["controller"] == HOST for e in taken)  # nobody else ever held control
    fin = next(e for e in events if e.kind == "finished")
    # the oversized payloads are rejected with an event, unless the bounded inbox (8 MiB) or the
    # event rate limit dropped them first, which a loaded machine makes possible: then counted
    if not (fin.detail["inbox_dropped"] or fin.detail["rejections_suppressed"]):
        assert "longer than 128 characters" in messages and "larger than the 65536 bytes" in messages
    assert fin.detail["ticks"] == 160
    # every applied omega was commanded by the real controller (or is the start value)
    commanded = set().union(*real.values())
    assert all(s.omega in commanded for s in samples[5:]), [s.omega for s in samples if s.omega not in commanded]
    # the controller kept answering after the attack: the forged sample (tick 1e9), far-future commands,
    # the forged 'started' (interval 0) and the squatting token did not silence it for long
    # (the squatter makes it yield, by the hand-over rule, for 2 * 0.5 + 1 s = 40 ticks, then it resumes)
    after = [s.tick for s in samples[n_attack:] if s.tick < 159]
    silent = [t for t in after if t + 1 not in real]
    assert len(after) > 80 and len(silent) <= 45, silent
    assert all(t + 1 in real for t in after[-30:])
    assert "ignored a 'finished' event" in host_log and "ignored the limits" in host_log
    assert "resuming control" in host_log
    assert "Traceback" not in host_log and "Traceback" not in log_of(srv)


def _busy_port() -> tuple[socket.socket, str]:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    return s, f"tcp/127.0.0.1:{s.getsockname()[1]}"


def test_port_in_use_is_exit_2_with_one_line(tmp_path):
    sock, ep = _busy_port()
    try:
        for argv in ([sys.executable, "-m", "sim_server.command", "--scene", "extruder-surrogate", "--session", "p",
                      "--listen", ep],
                     [sys.executable, "-m", "shearloop.recording.recorder", "--session", "p", "--out", str(tmp_path / "r.mcap"),
                      "--listen", ep]):
            r = subprocess.run(argv, capture_output=True, text=True, timeout=60, cwd=ROOT)
            lines = r.stderr.strip().splitlines()
            assert r.returncode == 2 and len(lines) == 1, r.stderr
            assert lines[0].startswith("shearloop: error:") and ep in lines[0] and "in use" in lines[0]
        assert not (tmp_path / "r.mcap").exists()
    finally:
        sock.close()

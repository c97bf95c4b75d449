"""The controller host over real Zenoh on loopback (multicast scouting off, tcp/127.0.0.1 free ports).

1. Against a scripted peer in this process: a StressSample is answered with an ActuatorCommand
   (tick + 1, bumpless first output) and ControllerTelemetry; bad payloads do not kill it; the
   status query is answered; SIGTERM ends it with status 0 and its liveliness token goes away.
2. Against the real sim server (surrogate scene, realtime): a second host takes over while the
   session runs (the supported swap), the first one yields, and the applied omega does not jump.
"""
from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from protocols import wire
from protocols.zenoh_config import loopback_endpoint, zenoh_config_json5

ROOT = Path(__file__).resolve().parent.parent
S = "hosttest"


def spawn_host(tmp: Path, name: str, connect: str, *extra: str, session: str = S) -> subprocess.Popen:
    argv = [sys.executable, "-m", "controller.command", "controller", "--session", session,
            "--connect", connect, "--id", name, *extra]
    log = open(tmp / f"{name}.log", "wb")
    p = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT,
                         env={**os.environ, "PYTHONUNBUFFERED": "1"}, start_new_session=True)
    log.close()
    p.log_path = tmp / f"{name}.log"  # type: ignore[attr-defined]
    return p


def kill(*procs):
    for p in procs:
        if p is not None and p.poll() is None:
            p.kill()
            p.wait(timeout=5)


def log_of(p) -> str:
    return Path(p.log_path).read_text(errors="replace")


def sample(tick: int, eta: float, omega: float, setpoint: float | None = 200.0, dt: float = 0.05):
    sig = eta if eta == eta else 0.0  # a NaN eta_r travels as null; the stresses stay finite
    return wire.StressSample(session=S, seq=tick, tick=tick, time=(tick + 1) * dt, strain_xy=(tick + 1) * dt,
                             strain_zy=0.0, rate_xy=1.0, rate_zy=0.0, sigma_xy=sig, sigma_zy=0.0,
                             sigma_xy_hydro=50.0, sigma_xy_contact=sig - 50.0, eta_r=eta, pressure=0.0, power=sig,
                             omega=omega, gamma0=0.01, dissipation_per_strain=sig, contacts_per_particle=0.0,
                             setpoint=setpoint)


def get(q: queue.Queue, timeout: float = 10.0):
    return q.get(timeout=timeout)


def test_host_answers_samples_with_commands_and_telemetry_and_exits_cleanly(tmp_path):
    ep = loopback_endpoint()
    z = zenoh.open(zenoh.Config.from_json5(zenoh_config_json5(listen=[ep])))
    cmds, tels, alive = queue.Queue(), queue.Queue(), queue.Queue()
    status_queries = []
    host = None
    try:
        subs = [
            z.declare_subscriber(wire.actuator_key(S), lambda s: cmds.put(wire.decode(s.payload.to_bytes()))),
            z.declare_subscriber(wire.telemetry_key(S), lambda s: tels.put(wire.decode(s.payload.to_bytes()))),
            z.liveliness().declare_subscriber(wire.controller_alive_glob(S),
                                              lambda s: alive.put((str(s.key_expr), s.kind))),
        ]

        def on_status(query):
            status_queries.append(1)
            st = wire.Status(session=S, state="waiting", mode="lockstep", scene="test", tick=0, time=0.0,
                             strain_xy=0.0, omega=2.0, gamma0=0.01, controller_alive=False, commands_applied=0,
                             commands_rejected=0, failsafe_events=0)
            query.reply(wire.status_key(S), wire.encode(st), encoding=zenoh.Encoding(wire.ENCODING))

        subs.append(z.declare_queryable(wire.status_key(S), on_status))
        stress = z.declare_publisher(wire.stress_key(S), encoding=zenoh.Encoding(wire.ENCODING))
        host = spawn_host(tmp_path, "hostA", ep, "--plugin", "pid", "--param", "kp=0.01", "--param", "ki=0.05",
                          "--param", "median_k=1", "--param", "filter_strain=0")
        key, kind = get(alive, 20.0)
        assert key == wire.controller_alive_key(S, "hostA") and kind == zenoh.SampleKind.PUT
        assert status_queries, "the host queries sim/status at start"

        stress.put(wire.encode(sample(0, 300.0, omega=2.0)))
        c0 = get(cmds)
        assert isinstance(c0, wire.ActuatorCommand)
        assert (c0.tick, c0.source, c0.session) == (1, "hostA", S)
        assert c0.omega == pytest.approx(2.0, abs=1e-12)  # bumpless: takes over from the applied omega
        t0 = get(tels)
        assert isinstance(t0, wire.ControllerTelemetry)
        assert (t0.tick, t0.controller, t0.measurement, t0.setpoint, t0.output) == (0, "hostA", 300.0, 200.0, c0.omega)
        assert t0.terms["plugin"] == "pid" and "p" in t0.terms and "i" in t0.terms

        # garbage, another session's sample and a duplicate tick do not produce commands or kill it
        stress.put(b"{not json")
        z.put(wire.stress_key(S), b'{"v": 1, "type": "StressSample"}')
        stress.put(wire.encode(sample(0, 300.0, omega=2.0)))
        stress.put(wire.encode(sample(1, 300.0, omega=c0.omega)))
        c1 = get(cmds)
        assert c1.tick == 2 and c1.seq == c0.seq + 1
        assert c1.omega > c0.omega  # viscosity above the set point -> more OCS
        get(tels)
        # NaN viscosity on the wire (null): the output is held
        stress.put(wire.encode(sample(2, float("nan"), omega=c1.omega)))
        c2 = get(cmds)
        assert c2.tick == 3 and c2.omega == c1.omega
        assert get(tels).measurement is None
        assert cmds.empty()
        # the server restarts the session ("started", then tick 0 again with omega 0.5): answered,
        # bumplessly from 0.5 (without the event a tick-0 sample is a duplicate: checked above)
        ev = wire.Event(session=S, seq=0, time=0.0, kind="started", message="new run")
        z.put(wire.events_key(S), wire.encode(ev))
        time.sleep(0.2)
        stress.put(wire.encode(sample(0, 250.0, omega=0.5)))
        c3 = get(cmds)
        assert c3.tick == 1 and c3.omega == pytest.approx(0.5, abs=1e-12)
        get(tels)

        host.send_signal(signal.SIGTERM)
        assert host.wait(timeout=10) == 0, log_of(host)
        key, kind = get(alive, 10.0)
        assert key == wire.controller_alive_key(S, "hostA") and kind == zenoh.SampleKind.DELETE
        assert "SIGTERM" in log_of(host)
        for d in subs + [stress]:
            d.undeclare()
    finally:
        kill(host)
        z.close()


def test_tick_zero_waits_for_the_started_event_that_configures_the_plugin(tmp_path):
    """The server publishes ``started`` (actuator limits) before tick 0, on another key: when tick 0
    arrives first, the host answers it only once the event has configured the plugin (else a
    lockstep run's trajectory depended on which message won the race); without any event it
    answers after START_EVENT_WAIT_S."""
    from controller.host_config import START_EVENT_WAIT_S

    ep = loopback_endpoint()
    z = zenoh.open(zenoh.Config.from_json5(zenoh_config_json5(listen=[ep])))
    cmds, alive = queue.Queue(), queue.Queue()
    host = None
    try:
        subs = [z.declare_subscriber(wire.actuator_key(S), lambda s: cmds.put((time.monotonic(),
                                                                               wire.decode(s.payload.to_bytes())))),
                z.liveliness().declare_subscriber(wire.controller_alive_glob(S), lambda s: alive.put(s.kind))]
        stress = z.declare_publisher(wire.stress_key(S), encoding=zenoh.Encoding(wire.ENCODING))
        host = spawn_host(tmp_path, "hostW", ep, "--plugin", "pid")
        assert get(alive, 20.0) == zenoh.SampleKind.PUT
        time.sleep(0.3)
        stress.put(wire.encode(sample(0, 900.0, omega=0.0)))
        with pytest.raises(queue.Empty):
            cmds.get(timeout=0.5 * START_EVENT_WAIT_S)  # held: no started event yet
        ev = wire.Event(session=S, seq=0, time=0.0, kind="started", message="run",
                        detail={"omega_min": 0.0, "omega_max": 12.0, "max_step": 2.0, "interval": 0.1})
        t_ev = time.monotonic()
        z.put(wire.events_key(S), wire.encode(ev))
        t_cmd, c0 = get(cmds)
        assert c0.tick == 1 and t_cmd >= t_ev
        log = log_of(host)
        assert log.index("actuator limits from the server") < log.index("took over at tick 0")
        assert "no 'started' event" not in log
        host.send_signal(signal.SIGTERM)
        assert host.wait(timeout=10) == 0, log_of(host)
        # a host that never gets the event (started mid-run, lost message) still answers tick 0
        host = spawn_host(tmp_path, "hostX", ep, "--plugin", "pid")
        while get(alive, 20.0) != zenoh.SampleKind.PUT:
            pass
        time.sleep(0.3)
        t0 = time.monotonic()
        stress.put(wire.encode(sample(0, 900.0, omega=0.0)))
        t_cmd, c0 = get(cmds)
        assert c0.tick == 1 and c0.source == "hostX" and t_cmd - t0 >= 0.9 * START_EVENT_WAIT_S
        assert "no 'started' event" in log_of(host)
        for d in subs + [stress]:
            d.undeclare()
    finally:
        kill(host)
        z.close()


def test_a_host_joining_a_running_session_takes_the_runs_announcement_and_nothing_else(tmp_path):
    """Started mid-run (status ``running``), the host asks ``sim/started``: of the replies only a
    ``started`` Event of its session counts (garbage, a ``finished`` event and another session's
    announcement are dropped); that one configures its gains and limits before its first answer."""
    ep = loopback_endpoint()
    z = zenoh.open(zenoh.Config.from_json5(zenoh_config_json5(listen=[ep])))
    cmds, alive = queue.Queue(), queue.Queue()
    host = None
    limits = {"omega_min": 0.0, "omega_max": 7.0, "max_step": 0.5, "interval": 0.05}

    def on_status(query):
        st = wire.Status(session=S, state="running", mode="realtime", scene="test", tick=5, time=0.3,
                         strain_xy=0.3, omega=1.0, gamma0=0.01, controller_alive=False, commands_applied=0,
                         commands_rejected=0, failsafe_events=0)
        query.reply(wire.status_key(S), wire.encode(st), encoding=zenoh.Encoding(wire.ENCODING))

    def on_started(query):
        for payload in (b"{not json",
                        wire.encode(wire.Event(session=S, seq=9, time=0.3, kind="finished", message="spoof")),
                        wire.encode(wire.Event(session="other", seq=0, time=0.0, kind="started", message="run",
                                               detail={**limits, "controller_params": {"pid": {"kp": 9.0}}})),
                        wire.encode(wire.Event(session=S, seq=0, time=0.0, kind="started", message="run",
                                               detail={**limits, "controller_params": {"pid": {"kp": 0.02}}}))):
            query.reply(wire.started_key(S), payload, encoding=zenoh.Encoding(wire.ENCODING))
    try:
        decls = [z.declare_subscriber(wire.actuator_key(S), lambda s: cmds.put(wire.decode(s.payload.to_bytes()))),
                 z.liveliness().declare_subscriber(wire.controller_alive_glob(S), lambda s: alive.put(s.kind)),
                 z.declare_queryable(wire.status_key(S), on_status),
                 z.declare_queryable(wire.started_key(S), on_started)]
        stress = z.declare_publisher(wire.stress_key(S), encoding=zenoh.Encoding(wire.ENCODING))
        host = spawn_host(tmp_path, "hostJ", ep, "--plugin", "pid")
        assert get(alive, 20.0) == zenoh.SampleKind.PUT
        time.sleep(0.3)
        stress.put(wire.encode(sample(5, 900.0, omega=1.0)))
        c = get(cmds)
        assert c.tick == 6 and c.omega == pytest.approx(1.0, abs=1e-12)  # bumpless from the applied omega
        stress.put(wire.encode(sample(6, 900.0, omega=1.0)))
        c = get(cmds)
        assert c.tick == 7 and 1.0 < c.omega <= 1.5 + 1e-12  # more OCS, at most max_step = 0.5 above
        log = log_of(host)
        assert "applied kp=0.02" in log and "kp=9" not in log, log
        assert log.index("actuator limits from the server: omega in [0, 7]") < log.index("took over at tick 5"), log
        assert host.poll() is None, log  # the spoofed 'finished' reply did not end it
        for d in decls + [stress]:
            d.undeclare()
    finally:
        kill(host)
        z.close()


def test_host_exits_on_idle_timeout_and_rejects_bad_arguments(tmp_path):
    ep = loopback_endpoint()
    host = spawn_host(tmp_path, "idle", ep, "--plugin", "pid", "--idle-timeout", "1.0", "--listen", ep)
    try:
        assert host.wait(timeout=20) == 3, log_of(host)  # nobody publishes: gives up after 1 s
        assert "idle timeout" in log_of(host)
    finally:
        kill(host)
    bad = subprocess.run([sys.executable, "-m", "controller.command", "controller", "--plugin", "pid",
                          "--session", "a/b"], capture_output=True, text=True, timeout=30, cwd=ROOT)
    assert bad.returncode == 2 and "session" in bad.stderr and bad.stderr.count("\n") == 1


def test_second_host_takes_over_a_running_session_without_a_bump(tmp_path):
    """Real sim server (scene extruder-surrogate, realtime 50 ms per tick, 8 strain = 160 ticks)."""
    ep = loopback_endpoint()
    session = "swaptest"
    srv = subprocess.Popen([sys.executable, "-m", "sim_server.command", "--scene", "extruder-surrogate",
                            "--session", session, "--listen", ep, "--mode", "realtime", "--rtf", "0.1",
                            "--duration", "8", "--wait-controller", "20", "--quiet"],
                           stdout=open(tmp_path / "server.log", "wb"), stderr=subprocess.STDOUT, cwd=ROOT,
                           start_new_session=True)
    # the observer listens too, so the controllers can reach it by gossip (peers do not route)
    z = zenoh.open(zenoh.Config.from_json5(zenoh_config_json5(connect=[ep], listen=[loopback_endpoint()])))
    samples, events, cmds = [], [], []
    a = b = None
    pid = ["--plugin", "pid", "--param", "kp=0.0077", "--param", "ki=0.0315", "--param", "filter_strain=0.0487",
           "--param", "rate_limit=19.8"]
    try:
        subs = [z.declare_subscriber(wire.stress_key(session), lambda s: samples.append(wire.decode(s.payload.to_bytes()))),
                z.declare_subscriber(wire.events_key(session), lambda s: events.append(wire.decode(s.payload.to_bytes()))),
                z.declare_subscriber(wire.actuator_key(session), lambda s: cmds.append(wire.decode(s.payload.to_bytes())))]
        a = spawn_host(tmp_path, "ctlA", ep, *pid, session=session)
        deadline = time.monotonic() + 30
        while len(samples) < 30 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(samples) >= 30, "the session did not start"
        b = spawn_host(tmp_path, "ctlB", ep, "--plugin", "gain-scheduled", "--param", "rate_limit=19.8",
                       "--param", "filter_strain=0.0487", session=session)
        assert a.wait(timeout=20) == 0, log_of(a)  # A yields to the newcomer and exits cleanly
        assert "yielded to newcomer 'ctlB'" in log_of(a)
        assert srv.wait(timeout=40) == 0
        assert b.wait(timeout=20) == 0, log_of(b)  # B exits when the run finishes
        time.sleep(0.3)
        for d in subs:
            d.undeclare()
    finally:
        kill(a, b, srv)
        z.close()
    by_source = {}
    for c in cmds:
        by_source.setdefault(c.source, []).append(c)
    assert set(by_source) == {"ctlA", "ctlB"}
    first_b = min(c.tick for c in by_source["ctlB"])
    assert first_b > max(c.tick for c in by_source["ctlA"]) - 2  # at most one tick of overlap
    kinds = [e.kind for e in events]
    assert "failsafe_entered" not in kinds, [(e.kind, e.message) for e in events]
    assert "command_rejected" not in kinds, [(e.kind, e.message) for e in events]
    # one command per tick, none missing, none doubled, across the hand-over (this observer joins
    # the mesh a few ticks late: it learns of the controllers' endpoints by gossip)
    ticks = sorted(c.tick for c in cmds)
    assert len(ticks) == len(set(ticks)), "two commands for one tick"
    assert ticks[0] < first_b - 5 and ticks == list(range(ticks[0], ticks[-1] + 1))
    # the applied omega around the hand-over moves no more than the settled loop did before it
    om = {s.tick: s.omega for s in samples}
    before = [abs(om[t] - om[t - 1]) for t in range(first_b - 30, first_b - 1) if t in om and t - 1 in om]
    jump = abs(om[first_b] - om[first_b - 1])
    assert jump <= max(before) + 1e-9, (jump, max(before))
    assert "took over" in log_of(b) and "hand-over complete" in log_of(b)


def test_in_process_swap_at_a_tick_boundary_is_bumpless():
    """ControllerHost.swap(): the plugin is exchanged between two samples via state()/load_state()."""
    import threading

    from controller.host import ControllerHost, HostConfig

    ep = loopback_endpoint()
    z = zenoh.open(zenoh.Config.from_json5(zenoh_config_json5(listen=[ep])))
    cmds, alive = queue.Queue(), queue.Queue()
    host = ControllerHost(HostConfig(plugin="pid", session=S, controller_id="inproc", connect=(ep,),
                                     status_timeout_s=0.2, quiet=True))
    th = threading.Thread(target=host.run, daemon=True)
    try:
        subs = [z.declare_subscriber(wire.actuator_key(S), lambda s: cmds.put(wire.decode(s.payload.to_bytes()))),
                z.liveliness().declare_subscriber(wire.controller_alive_glob(S), lambda s: alive.put(s.kind))]
        stress = z.declare_publisher(wire.stress_key(S), encoding=zenoh.Encoding(wire.ENCODING))
        th.start()
        assert get(alive, 20.0) == zenoh.SampleKind.PUT
        omega, out = 1.5, []
        for k in range(40):
            if k == 20:
                host.swap("gain-scheduled")
            stress.put(wire.encode(sample(k, 260.0 - 2.0 * k, omega=omega)))
            c = get(cmds)
            assert c.tick == k + 1
            omega = c.omega
            out.append(omega)
        assert host.plugin_name == "gain-scheduled"
        moves = np.abs(np.diff(out))
        assert moves[19] <= moves[10:19].max() + 1e-9  # the swap tick moves no more than the ticks before
        host.stop()
        th.join(timeout=10)
        assert not th.is_alive()
        assert get(alive, 10.0) == zenoh.SampleKind.DELETE
        for d in subs + [stress]:
            d.undeclare()
    finally:
        host.stop()
        th.join(timeout=10)
        z.close()


def _run_with_announced_params(tmp: Path, z, ep: str, name: str, *extra: str) -> tuple[dict, subprocess.Popen]:
    """One host against a scripted server: a hostile ``started`` event (bare NaN), then a started event
    with the scene's parameters, ticks 0 and 1, a spoofed mid-run ``started`` event (kp 0.2), tick 2;
    returns the pid's telemetry terms of tick 2 and the host."""
    cmds, tel, alive = queue.Queue(), queue.Queue(), queue.Queue()
    subs = [z.declare_subscriber(wire.actuator_key(S), lambda s: cmds.put(wire.decode(s.payload.to_bytes()))),
            z.declare_subscriber(wire.telemetry_key(S), lambda s: tel.put(wire.decode(s.payload.to_bytes()))),
            z.liveliness().declare_subscriber(wire.controller_alive_glob(S), lambda s: alive.put(s.kind))]
    host = spawn_host(tmp, name, ep, "--plugin", "pid", *extra)
    try:
        while get(alive, 20.0) != zenoh.SampleKind.PUT:
            pass
        time.sleep(0.3)
        limits = {"omega_min": 0.0, "omega_max": 12.0, "max_step": 2.0, "interval": 0.05}
        bad = wire.encode(wire.Event(session=S, seq=0, time=0.0, kind="started", message="run",
                                     detail={**limits, "controller_params": {"pid": {"kp": 999.0}}}))
        z.put(wire.events_key(S), bad.replace(b"999.0", b"NaN"))  # not JSON: the whole event is refused
        table = {"pid": {"kp": 0.03, "ki": 0.5, "filter_strain": 0.1,
                         "kd": "NaN", "b": [1], "tt": True, "bogus": 1.0},  # refused x3, unknown
                 "extremum-seeking": {"kp": -5.0, "amplitude": "x"}}       # another plugin's: not looked at
        z.put(wire.events_key(S), wire.encode(wire.Event(session=S, seq=1, time=0.0, kind="started", message="run",
                                                         detail={**limits, "controller_params": table})))
        z.put(wire.stress_key(S), wire.encode(sample(0, 300.0, omega=1.0)))
        assert get(cmds).tick == 1
        z.put(wire.stress_key(S), wire.encode(sample(1, 300.0, omega=1.0)))
        while (t := get(tel)).tick != 1 or t.controller != name:
            pass
        # any peer may publish a "started" event: one in mid-run must not retune the plugin
        z.put(wire.events_key(S), wire.encode(wire.Event(session=S, seq=2, time=0.1, kind="started", message="run",
                                                         detail={**limits, "controller_params": {"pid": {"kp": 0.2}}})))
        time.sleep(0.3)
        z.put(wire.stress_key(S), wire.encode(sample(2, 300.0, omega=1.0)))
        while (t := get(tel)).tick != 2 or t.controller != name:
            pass
        assert host.poll() is None, log_of(host)  # the hostile values did not end it
        return t.terms, host
    finally:
        for d in subs:
            d.undeclare()


def test_host_adopts_the_scenes_params_from_the_started_event_and_param_wins(tmp_path):
    """`[control.controller_params.<plugin>]`, announced by the server in `started`: a host started
    without --param runs the scene's gains (the pid's telemetry reports the kp / ki it used); a
    --param of the host's own command line wins; a hostile value (NaN as text, wrong type, unknown
    name, a bare NaN that makes the event invalid JSON) is refused with a log line, the current value
    is kept, and the host goes on answering."""
    from controller.pid import PID_PARAMS

    ep = loopback_endpoint()
    z = zenoh.open(zenoh.Config.from_json5(zenoh_config_json5(listen=[ep])))
    hosts = []
    try:
        terms, h = _run_with_announced_params(tmp_path, z, ep, "hostP")
        hosts.append(h)
        assert terms["kp"] == 0.03 and terms["ki"] == 0.5  # the scene's, not the defaults (0.0073, 0.03)
        assert terms["kd"] == PID_PARAMS["kd"].default == 0.0  # "NaN" refused: the default kept
        # filter_strain 0.1 applied: the EMA of a constant 300 stays 300, so check the log instead
        log = log_of(h)
        assert "applied kp=0.03, ki=0.5, filter_strain=0.1" in log, log
        assert "ignored unknown 'bogus'" in log and "kd='NaN'" in log and "b=[1]" in log and "tt=True" in log, log
        assert "kp=999" not in log and "kp=-5" not in log
        assert "ignored the controller_params of a 'started' event after the run began" in log, log
        assert log.index("parameters from the 'started' event") < log.index("took over at tick 0")
        h.send_signal(signal.SIGTERM)
        assert h.wait(timeout=10) == 0, log_of(h)
        terms, h = _run_with_announced_params(tmp_path, z, ep, "hostQ", "--param", "kp=0.05")
        hosts.append(h)
        assert terms["kp"] == 0.05 and terms["ki"] == 0.5  # --param wins; the rest is the scene's
        assert "--param kept kp=0.05" in log_of(h) and "applied ki=0.5, filter_strain=0.1" in log_of(h)
        h.send_signal(signal.SIGTERM)
        assert h.wait(timeout=10) == 0, log_of(h)
    finally:
        kill(*hosts)
        z.close()

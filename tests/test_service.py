"""The simulation service over real Zenoh sessions on loopback, plus its pure fail-safe logic."""
from __future__ import annotations

import json
import re

import pytest

from protocols import wire
from sim_server.failsafe import Limits, Supervisor
from svc_helpers import Listener, endpoint, log_of, start_controller, start_server, start_tiny, stop

SID = "test-svc"


def _cmd(tick: int, omega: float, session: str = SID, **kw) -> bytes:
    return wire.encode(wire.ActuatorCommand(session, kw.pop("seq", 0), tick, omega, kw.pop("gamma0", None),
                                            kw.pop("source", "t")))


# ---------------------------------------------------------------------------------------------
# pure logic (no Zenoh)
# ---------------------------------------------------------------------------------------------

def _sup(**kw) -> Supervisor:
    lim = Limits(omega_min=0.0, omega_max=10.0, max_step=1.0, failsafe=kw.pop("failsafe", "hold"),
                 safe_omega=kw.pop("safe_omega", 0.0), command_timeout_s=1.0)
    sup = Supervisor(SID, lim, kw.pop("omega", 2.0), 0.01, lockstep=kw.pop("lockstep", True), now=0.0)
    sup.on_liveliness("t", True, 0.0)  # the source of _cmd is an announced controller
    sup.drain_events()
    return sup


def _reasons(sup: Supervisor) -> list[str]:
    return [d["reason"] for k, _, d in sup.drain_events() if k == "command_rejected"]


def test_supervisor_applies_a_command_at_the_start_of_its_tick():
    sup = _sup()
    assert sup.on_payload(_cmd(3, 2.5), next_tick=3, now=0.1) is not None
    assert sup.begin_tick(2) == (2.0, None)  # not yet due
    assert sup.begin_tick(3) == (2.5, None)
    assert sup.commands_applied == 1 and sup.commands_rejected == 0


@pytest.mark.parametrize("payload, reason", [
    (b"not json", "malformed"),
    (b'{"v":1,"type":"ActuatorCommand","session":"test-svc","seq":0,"tick":3,"omega":NaN,"source":"t"}',
     "malformed"),
    (_cmd(3, 2.0, session="other"), "wrong_session"),
    (_cmd(2, 2.0), "stale"),
    (_cmd(3, 11.0), "above_max"),
    (_cmd(3, 3.5), "step_too_large"),
])
def test_supervisor_rejects_bad_commands(payload, reason):
    sup = _sup()
    assert sup.on_payload(payload, next_tick=3, now=0.1) is None
    assert _reasons(sup) == [reason]
    assert sup.begin_tick(3) == (2.0, None)


def test_supervisor_below_min():
    sup = Supervisor(SID, Limits(omega_min=1.0, omega_max=5.0, max_step=5.0), 2.0, 0.01, lockstep=True)
    sup.on_liveliness("t", True, 0.0)
    sup.on_payload(_cmd(1, 0.5), 1, 0.0)
    assert _reasons(sup) == ["below_min"]


def test_supervisor_failsafe_ramp_and_recovery():
    sup = _sup(failsafe="ramp", safe_omega=0.0, omega=2.5)
    sup.on_liveliness("t", False, 0.1)
    kinds = [k for k, _, _ in sup.drain_events()]
    assert kinds == ["controller_left", "failsafe_entered"]
    assert [sup.begin_tick(t)[0] for t in range(4)] == [1.5, 0.5, 0.0, 0.0]
    sup.on_liveliness("b", True, 0.2)
    sup.on_payload(_cmd(4, 1.0, source="b"), 4, 0.3)
    assert sup.begin_tick(4) == (1.0, None)
    assert "failsafe_cleared" in [k for k, _, _ in sup.drain_events()]
    assert sup.failsafe_events == 1 and not sup.failsafe


def test_supervisor_control_authority_and_takeover():
    sup = _sup()
    assert sup.on_payload(_cmd(3, 2.5, source="intruder"), 3, 0.1) is None  # no token: never applied
    assert _reasons(sup) == ["not_controller"] and sup.rejected_tick == -1  # no lockstep grace either
    assert sup.on_payload(_cmd(3, 2.5), 3, 0.1) is not None
    assert [(k, d["reason"]) for k, _, d in sup.drain_events()] == [("control_taken", "free")]
    sup.on_liveliness("new", True, 0.2)  # a newcomer takes over (always an event) ...
    assert sup.on_payload(_cmd(4, 2.0, source="new"), 4, 0.3) is not None
    ev = [d for k, _, d in sup.drain_events() if k == "control_taken"]
    assert ev == [{"controller": "new", "previous": "t", "reason": "newcomer", "tick": 4}]
    assert sup.pending and all(c.source == "new" for c in sup.pending)  # the old holder's command dropped
    sup.on_payload(_cmd(4, 3.0), 4, 0.4)  # ... and the older controller cannot take it back
    assert _reasons(sup) == ["not_controller"]
    assert sup.begin_tick(4) == (2.0, None)
    sup.on_liveliness("new", False, 0.5)  # the holder goes: control is free again
    assert sup.on_payload(_cmd(5, 2.5), 5, 0.6) is not None
    assert [d["reason"] for k, _, d in sup.drain_events() if k == "control_taken"] == ["holder_gone"]
    sup.on_liveliness("bad/id", True, 0.7)  # not one key chunk: ignored, counted
    assert "bad/id" not in sup.controllers and sup.tokens_ignored == 1


def test_supervisor_bounds_its_pending_commands_and_rejection_events():
    sup = _sup()
    assert sup.on_payload(_cmd(3 + 3, 2.0), 3, 0.1) is not None  # 3 ahead: kept
    assert sup.on_payload(_cmd(3 + 4, 2.0), 3, 0.1) is None
    assert _reasons(sup) == ["too_far_ahead"]
    for k in range(10):
        sup.on_payload(_cmd(3, 2.0, seq=k), 3, 0.1)
    assert len(sup.pending) == 4 and _reasons(sup) == ["queue_full"] * 7
    for k in range(200):  # a flood at one instant: 50 events, the rest counted
        sup.on_payload(b"x", 3, 1.0)
    evs = [d for k, _, d in sup.drain_events() if k == "command_rejected"]
    assert len(evs) < 60 and sup.rejections_suppressed > 140 and sup.commands_rejected == 208
    sup.on_payload(b"x", 3, 3.0)  # later: the next event says how many were suppressed
    (last,) = [d for k, _, d in sup.drain_events() if k == "command_rejected"]
    assert last["suppressed"] == sup.rejections_suppressed


def test_supervisor_command_timeout_holds():
    sup = _sup(lockstep=False)
    sup.check_timeout(0.5)
    assert not sup.failsafe
    sup.check_timeout(1.5)
    assert sup.failsafe and sup.begin_tick(0) == (2.0, None)


# ---------------------------------------------------------------------------------------------
# the service on Zenoh
# ---------------------------------------------------------------------------------------------

def test_bad_commands_are_rejected_and_the_run_goes_on(tmp_path):
    ep = endpoint()
    srv = ctl = lst = None
    try:
        srv = start_server(tmp_path, SID, ep, "--duration", "1.5", "--wait-controller", "20")
        lst = Listener(SID, ep)
        lst.wait_alive(20)
        st = lst.status()
        assert st is not None and st.state == "waiting" and st.mode == "lockstep" and st.tick == 0
        ctl = start_tiny(tmp_path, SID, ep, "--bad", "--setpoint", "150")
        lst.wait_for(lambda l: "finished" in l.kinds(), 30, "finished event")
        assert srv.wait(10) == 0, log_of(srv)
        reasons = {e.detail["reason"] for e in lst.events if e.kind == "command_rejected"}
        assert {"malformed", "above_max", "step_too_large", "stale", "wrong_session", "not_controller",
                "too_far_ahead"} <= reasons
        messages = " ".join(e.message for e in lst.events if e.kind == "command_rejected")
        for fragment in ("not JSON", "NaN", "boolean", "must be >= 0", "unknown field", "version",
                         "missing field 'tick'", "duplicate member 'omega'"):
            assert fragment in messages
        assert [s.tick for s in lst.samples] == list(range(30))  # every tick, in order
        fin = next(e for e in lst.events if e.kind == "finished")
        assert fin.detail["commands_applied"] == 29  # one valid command per tick after the first
        omegas = [s.omega for s in lst.samples]
        assert max(omegas) > 0 and all(0.0 <= w <= 20.0 for w in omegas)
        assert all(abs(b - a) <= 1.0 + 1e-12 for a, b in zip(omegas, omegas[1:]))
    finally:
        if lst:
            lst.close()
        stop(ctl, srv)


def _lockstep_stream(tmp_path, tag: str, *extra: str, snapshots: list | None = None,
                     events: list | None = None, pid: bool = False) -> list[bytes]:
    ep = endpoint()
    srv = ctl = lst = None
    try:
        srv = start_server(tmp_path, SID, ep, "--wait-controller", "60", *extra, name=f"server-{tag}")
        lst = Listener(SID, ep)
        lst.wait_alive(30)
        if pid:  # the real host and its default plugin, as `shearloop run` starts them
            ctl = start_controller(tmp_path, SID, ep, "pid", name=f"pid-{tag}")
        else:
            ctl = start_tiny(tmp_path, SID, ep, "--setpoint", "300", "--gain", "4", name=f"tiny-{tag}")
        lst.wait_for(lambda l: "finished" in l.kinds(), 120, "finished event")
        assert srv.wait(10) == 0, log_of(srv)
        assert not {"failsafe_entered", "command_rejected"} & set(lst.kinds()), lst.kinds()
        if snapshots is not None:
            snapshots.extend(lst.snapshots)
        if events is not None:
            events.extend(lst.events)
        return list(lst.raw_samples)
    finally:
        if lst:
            lst.close()
        stop(ctl, srv)


def test_lockstep_is_deterministic_on_the_engine(tmp_path):
    extra = ("--scene", "extruder", "--duration", "0.3", "--set", "system.n=24", "--set", "run.preshear=0.1",
             "--set", "control.snapshot_every=2")
    snaps: list = []
    events: list = []
    a = _lockstep_stream(tmp_path, "a", *extra, snapshots=snaps, events=events)
    b = _lockstep_stream(tmp_path, "b", *extra)
    assert len(a) == 6
    started = next(e for e in events if e.kind == "started")
    assert started.detail["kn"] == 1e5  # the contact stiffness the engine runs with (the scene's)
    assert len(snaps) == 3 and len(snaps[0].positions) == 24 == len(snaps[0].radii) == len(snaps[0].contacts)
    assert all(0 <= p[i] < snaps[0].box[i] for p in snaps[-1].positions for i in range(3))
    assert a == b  # bit-identical payloads
    omegas = [json.loads(x)["omega"] for x in a]
    assert omegas[0] == 0.0 and omegas[-1] > 0.0  # the controller acted (eta above its set point)


def test_lockstep_is_deterministic_on_the_noisy_surrogate(tmp_path):
    a = _lockstep_stream(tmp_path, "a", "--duration", "2")
    b = _lockstep_stream(tmp_path, "b", "--duration", "2")
    assert len(a) == 40 and a == b


def test_lockstep_is_deterministic_with_the_pid_host_on_the_surrogate(tmp_path):
    """`shearloop run --scene extruder-surrogate`'s loop: the pid plugin configured from the
    ``started`` event's limits. Its tick-0 sample used to overtake that event in some runs (2 of
    6 on a loaded machine), giving another trajectory; three runs must give the same samples."""
    runs = [_lockstep_stream(tmp_path, t, "--duration", "6", pid=True) for t in "abc"]
    assert len(runs[0]) == 120 and runs[0] == runs[1] == runs[2]
    omegas = [json.loads(x)["omega"] for x in runs[0]]
    assert max(omegas) > 0.5  # the controller acted


def test_failsafe_on_controller_death_and_takeover(tmp_path):
    ep = endpoint()
    srv = a = b = lst = None
    try:
        # realtime, 20 ticks per wall second: the run outlives the test, which stops it
        srv = start_server(tmp_path, SID, ep, "--mode", "realtime", "--rtf", "0.1", "--duration", "100")
        lst = Listener(SID, ep)
        lst.wait_alive(20)
        a = start_tiny(tmp_path, SID, ep, "--setpoint", "120", name="ctl-a")
        lst.wait_for(lambda l: any(s.omega >= 3.0 for s in l.samples), 30, "omega raised by controller a")
        a.kill()  # SIGKILL: no goodbye, the liveliness token goes with the connection
        a.wait(5)
        lst.wait_for(lambda l: "failsafe_entered" in l.kinds(), 15, "failsafe_entered")
        ev = next(e for e in lst.events if e.kind == "failsafe_entered")
        assert ev.detail["reason"] == "controller_lost" and ev.detail["action"] == "ramp"
        n0 = len(lst.samples)
        lst.wait_for(lambda l: len(l.samples) >= n0 + 10, 10, "samples after the fail-safe")
        tail = [s.omega for s in lst.samples[n0:]]
        assert all(y <= x for x, y in zip(tail, tail[1:])) and tail[-1] < tail[0]  # ramping to 0
        st = lst.status()
        assert st is not None and st.state == "failsafe" and not st.controller_alive and st.failsafe_events == 1
        b = start_tiny(tmp_path, SID, ep, "--setpoint", "120", name="ctl-b")
        lst.wait_for(lambda l: "failsafe_cleared" in l.kinds(), 20, "failsafe_cleared")
        cleared = next(e for e in lst.events if e.kind == "failsafe_cleared")
        assert cleared.detail["controller"] == "ctl-b"
        applied = lst.status().commands_applied
        n1 = len(lst.samples)
        lst.wait_for(lambda l: len(l.samples) >= n1 + 5, 10, "more samples")
        st = lst.status()
        assert st.state == "running" and st.controller_alive and st.commands_applied > applied
        assert srv.poll() is None  # still running
    finally:
        if lst:
            lst.close()
        stop(a, b, srv)
    assert srv.returncode == 130  # stopped by SIGTERM, cleanly


def test_lockstep_times_out_into_failsafe_and_finishes(tmp_path):
    ep = endpoint()
    srv = lst = None
    try:
        # no controller at all: the start wait ends, then tick 1's command times out
        srv = start_server(tmp_path, SID, ep, "--duration", "0.5", "--wait-controller", "4",
                           "--set", "control.command_timeout_s=0.3")
        lst = Listener(SID, ep)
        lst.wait_alive(20)
        lst.wait_for(lambda l: "finished" in l.kinds(), 30, "finished event")
        assert srv.wait(10) == 0
        assert "failsafe_entered" in lst.kinds()
        ev = next(e for e in lst.events if e.kind == "failsafe_entered")
        assert ev.detail["reason"] == "command_timeout"
    finally:
        if lst:
            lst.close()
        stop(srv)


def test_bad_scene_and_session_exit_2(tmp_path):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "sim_server.command", "--scene", "so", "--session", "x"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "no [control] table" in r.stderr
    r = subprocess.run([sys.executable, "-m", "sim_server.command", "--scene", "extruder", "--session", "a/b"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "forbidden character" in r.stderr


def test_realtime_reports_when_behind(tmp_path):
    ep = endpoint()
    srv = ctl = lst = None
    try:
        # rtf 1e4 asks for 5 us per tick: the server cannot keep up and says so once it is more than
        # 50 ms behind; 2000 ticks make sure it gets there (400 ticks of ~0.1 ms sometimes did not)
        srv = start_server(tmp_path, SID, ep, "--mode", "realtime", "--rtf", "1e4", "--duration", "100")
        lst = Listener(SID, ep)
        lst.wait_alive(20)
        ctl = start_tiny(tmp_path, SID, ep, "--setpoint", "150")
        lst.wait_for(lambda l: "finished" in l.kinds(), 30, "finished event")
        assert srv.wait(10) == 0, log_of(srv)
        behind = [e for e in lst.events if e.kind == "behind_realtime"]
        assert behind and behind[0].detail["rtf"] < 1e4 and behind[0].detail["lag_s"] > 0
        assert len(lst.samples) == 2000
    finally:
        if lst:
            lst.close()
        stop(ctl, srv)


def test_lockstep_rejected_answer_holds_without_failsafe(tmp_path):
    ep = endpoint()
    srv = ctl = lst = None
    try:
        srv = start_server(tmp_path, SID, ep, "--duration", "0.5")
        lst = Listener(SID, ep)
        lst.wait_alive(20)
        ctl = start_tiny(tmp_path, SID, ep, "--law", "fixed", "--omega", "5")  # 0 -> 5: step too large
        lst.wait_for(lambda l: "finished" in l.kinds(), 30, "finished event")
        assert srv.wait(10) == 0, log_of(srv)
        fin = next(e for e in lst.events if e.kind == "finished")
        assert fin.detail["commands_rejected"] == 9 and fin.detail["failsafe_events"] == 0
        assert fin.detail["wall_s"] < 9 * 0.25 + 3  # a short grace per tick, not the 5 s timeout
        assert {s.omega for s in lst.samples} == {0.0}
        started = next(e for e in lst.events if e.kind == "started")
        assert started.detail["max_step"] == 1.0 and started.detail["omega_max"] == 20.0
    finally:
        if lst:
            lst.close()
        stop(ctl, srv)


def test_a_controller_that_joins_a_running_session_gets_the_runs_limits_and_gains(tmp_path):
    """A controller started after the `started` event went out (a restart, a live swap, compose
    bringing it up late) asks `sim/started` and runs with the scene's gains and limits, not its
    plugin's defaults."""
    ep = endpoint()
    srv = ctl = lst = None
    try:
        srv = start_server(tmp_path, SID, ep, "--mode", "realtime", "--rtf", "0.02", "--wait-controller", "0",
                           "--duration", "3", "--set", "control.controller_params.pid.kp=0.02",
                           "--set", "control.controller_params.pid.ki=0.4", name="server-late")
        lst = Listener(SID, ep)
        lst.wait_alive(30)
        lst.wait_for(lambda l: len(l.samples) >= 3, 60, "three samples before the controller starts")
        ctl = start_controller(tmp_path, SID, ep, "pid", name="pid-late")
        lst.wait_for(lambda l: "finished" in l.kinds(), 120, "finished event")
        assert srv.wait(10) == 0, log_of(srv)
        assert ctl.wait(15) == 0, log_of(ctl)
        log = log_of(ctl)
        joined = re.search(r"sim status: running, tick (\d+)", log)
        assert joined and int(joined.group(1)) >= 3, log  # it came after the `started` event
        assert "parameters from the 'started' event: applied kp=0.02, ki=0.4" in log, log
        assert "actuator limits from the server: omega in [0, 20]" in log, log
    finally:
        if lst:
            lst.close()
        stop(ctl, srv)


def test_started_event_announces_the_scenes_controller_params_and_a_plain_controller_applies_them(tmp_path):
    """The compose path: `shearloop controller --plugin pid` with no --param, against a real server
    whose scene carries `[control.controller_params.pid]`: the `started` event announces the table
    and the controller runs with the scene's gains (its log says which applied)."""
    ep = endpoint()
    srv = ctl = lst = None
    try:
        srv = start_server(tmp_path, SID, ep, "--mode", "lockstep", "--wait-controller", "60", "--duration", "0.2",
                           "--set", "control.controller_params.pid.kp=0.02",
                           "--set", "control.controller_params.pid.ki=0.4", name="server-gains")
        lst = Listener(SID, ep)
        lst.wait_alive(30)
        ctl = start_controller(tmp_path, SID, ep, "pid", name="pid-gains")
        lst.wait_for(lambda l: "finished" in l.kinds(), 120, "finished event")
        assert srv.wait(10) == 0, log_of(srv)
        started = next(e for e in lst.events if e.kind == "started")
        assert started.detail["controller_params"] == {"pid": {"kp": 0.02, "ki": 0.4}}
        assert ctl.wait(15) == 0, log_of(ctl)
        assert "parameters from the 'started' event: applied kp=0.02, ki=0.4" in log_of(ctl), log_of(ctl)
    finally:
        if lst:
            lst.close()
        stop(ctl, srv)

"""``shearloop run`` end to end: sim server + a controller as subprocesses on loopback Zenoh.

The controller is ``tests/tiny_controller.py`` (through ``--controller-cmd``) so the test does not
depend on the controller host; ``shearloop run --controller pid`` uses the host itself.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import default_sigint

ROOT = Path(__file__).resolve().parent.parent
TINY = f"{{python}} {ROOT / 'tests' / 'tiny_controller.py'} --session {{session}} --connect {{connect}} --gain 1"


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _children_of_session(session: str) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if session.encode() in (d / "cmdline").read_bytes():
                    out.append(int(d.name))
            except OSError:
                pass
    return out


def test_run_surrogate_loop_writes_summary(tmp_path):
    out = tmp_path / "summary.json"
    rec = tmp_path / "sessions"
    r = subprocess.run([sys.executable, "-m", "shearloop.run", "--scene", "extruder-surrogate",
                        "--controller-cmd", TINY, "--duration", "20",
                        "--summary-json", str(out), "--record-dir", str(rec)],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    s = json.loads(out.read_text())
    for k in ("setpoint", "eta_r_mean_last_quarter", "steady_error_rel", "settling_strain", "omega_mean",
              "commands_applied", "commands_rejected", "failsafe_events"):
        assert k in s, k
    assert s["ticks"] == 400 and s["setpoint"] == 250.0
    assert abs(s["steady_error_rel"]) < 0.05
    assert s["settling_strain"] is not None and 0 < s["settling_strain"] < 7
    assert s["commands_applied"] == 399 and s["commands_rejected"] == 0 and s["failsafe_events"] == 0
    assert 0 < s["dissipation_vs_steady_shear"] < 1  # OCS flows the paste more cheaply than steady shear
    assert "settling strain" in r.stdout and "W/W_SS" in r.stdout
    assert not _children_of_session(s["session"])
    # recorded by default: a real MCAP file holding every tick's sample and every command
    from shearloop.recording.recorder import iter_recording

    assert s["recording"] == str(rec / f"{s['session']}.mcap") and "session recorded" in r.stdout
    topics = [m.key for m in iter_recording(s["recording"])]
    assert sum(t.endswith("/sim/stress") for t in topics) == 400
    assert sum(t.endswith("/actuator/ocs") for t in topics) == 400  # the answer to the last tick too


def test_run_constant_setpoint_and_bad_input(tmp_path):
    out = tmp_path / "s.json"
    r = subprocess.run([sys.executable, "-m", "shearloop.run", "--scene", "extruder-surrogate",
                        "--controller-cmd", TINY, "--duration", "5",
                        "--setpoint", "150", "--summary-json", str(out), "--quiet", "--record-dir", ""],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    s = json.loads(out.read_text())
    assert s["setpoint"] == 150.0 and abs(s["steady_error_rel"]) < 0.1
    r = subprocess.run([sys.executable, "-m", "shearloop.run", "--scene", "so"], capture_output=True,
                       text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and "no [control] table" in r.stderr
    r = subprocess.run([sys.executable, "-m", "shearloop.run", "--view-linger", "-1"], capture_output=True,
                       text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and "--view-linger" in r.stderr
    r = subprocess.run([sys.executable, "-m", "shearloop.run", "--view", "web", "--web-port", "70000"],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and "port must be in 1..65535" in r.stderr


def test_default_scene_is_the_particle_engine():
    """`shearloop run` with no --scene regulates the particle engine (scene extruder-live), with a
    set-point step inside the run and particles in every tick's snapshot."""
    import argparse

    from shearloop import run as run_mod
    from sim_server.scene import load_scene

    ap = argparse.ArgumentParser()
    run_mod.register(ap.add_subparsers())
    args = ap.parse_args(["run"])
    assert args.scene == "extruder-live"
    scene = load_scene(args.scene)
    assert scene.plant.model == "engine"
    ctl = scene.control
    steps = [x for x, _ in ctl.setpoint_schedule]
    assert len(steps) >= 2 and 0 < steps[1] < scene.run.strain  # the step happens during the run
    assert ctl.snapshot_every >= 1


def test_the_scenes_controller_params_reach_the_plugin(capsys):
    """`[control] controller_params.<plugin>`: `shearloop run` loads the plugin with them (then its
    --param): the default scene's pid gains are its plant's, not the plugin's defaults; a bad one
    in the scene is refused before anything starts, like a bad --param."""
    from controller import registry
    from controller.pid import PID_PARAMS
    from shearloop.cli import main
    from sim_server.scene import SceneError, load_scene

    gains = load_scene("extruder-live").control.controller_params["pid"]
    assert gains["kp"] != PID_PARAMS["kp"].default and gains["ki"] != PID_PARAMS["ki"].default
    assert registry.load("pid", gains).state()["plugin"] == "pid"
    rc = main(["run", "--scene", "extruder-surrogate", "--record-dir", "",
               "--set", "control.controller_params.pid.median_k=1000000000"])
    err = capsys.readouterr().err
    assert rc == 2 and "parameter 'median_k' must be an integer <= 1001" in err, err
    rc = main(["run", "--scene", "extruder-surrogate", "--record-dir", "", "--param", "kp=-1",
               "--set", "control.controller_params.pid.kp=0.02"])  # --param wins over the scene
    err = capsys.readouterr().err
    assert rc == 2 and "parameter 'kp' must be >= 0, got -1" in err, err
    with pytest.raises(SceneError, match="controller_params.pid.kp: must be finite"):  # announced on the wire
        load_scene("extruder-surrogate", ["control.controller_params.pid.kp=nan"])


def test_run_view_web_prints_the_full_address_and_stops_the_viewer(tmp_path):
    web, grpc = _free_port(), _free_port()
    r = subprocess.run([sys.executable, "-m", "shearloop.run", "--scene", "extruder-surrogate", "--duration", "2",
                        "--controller-cmd", TINY, "--record-dir", "", "--view", "web", "--web-port", str(web),
                        "--grpc-port", str(grpc), "--view-linger", "0"],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    url = f"http://localhost:{web}/?url=rerun+http://127.0.0.1:{grpc}/proxy"
    assert f"web viewer: {url}" in r.stderr
    assert "scene extruder-surrogate" in r.stdout  # the summary
    session = r.stderr.split("session ")[1].split()[0]
    time.sleep(0.5)
    assert not _children_of_session(session)  # the viewer was stopped with the run


def test_run_interrupted_kills_children(tmp_path):
    p = subprocess.Popen([sys.executable, "-m", "shearloop.run", "--scene", "extruder-surrogate",
                          "--controller-cmd", TINY, "--duration", "50",
                          "--mode", "realtime", "--rtf", "0.5", "--record-dir", str(tmp_path)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, cwd=ROOT, start_new_session=True, preexec_fn=default_sigint)
    session = None
    try:
        deadline = time.monotonic() + 60
        line = ""
        while time.monotonic() < deadline and "session" not in line:
            line = p.stderr.readline()
        session = line.split("session ")[1].split()[0]
        while time.monotonic() < deadline and not line.startswith("tick"):  # loop running
            line = p.stderr.readline()
        assert len(_children_of_session(session)) >= 2
        os.kill(p.pid, signal.SIGINT)
        out, err = p.communicate(timeout=30)
        assert p.returncode == 130, err
        assert "scene extruder-surrogate" in out  # partial summary still printed
        time.sleep(0.5)
        assert not _children_of_session(session)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(10)
        for pid in _children_of_session(session) if session else []:
            os.kill(pid, signal.SIGKILL)


def test_closed_loop_on_the_real_engine_moves_eta_toward_the_setpoint(tmp_path):
    """The product end to end on the particle engine (the scene's N = 100): sim server + the real
    PID host.

    The set point sits far below the steady-shear viscosity, so the controller must raise the OCS
    frequency, and the oscillatory cross shear must bring eta_r down toward it (the paper's effect).
    At N = 50 this phi 0.55 plant jams for up to a strain at a time whatever omega: of 20
    trajectories (seeds 1-14, two solver versions; 2026-12-25) 6 failed the check below and 4 ended
    with eta_r above its start. So the test runs the scene's own N = 100, where all 14 seeds tried
    passed (omega mean 2.2-6.9)."""
    out = tmp_path / "s.json"
    r = subprocess.run([sys.executable, "-m", "shearloop.run", "--scene", "extruder",
                        "--set", "run.preshear=0.5", "--duration", "2.0", "--setpoint", "150",
                        "--summary-json", str(out), "--quiet", "--record-dir", str(tmp_path)],
                       capture_output=True, text=True, timeout=400, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    s = json.loads(out.read_text())
    assert s["commands_rejected"] == 0 and s["failsafe_events"] == 0
    assert s["omega_mean"] > 1.0  # the controller drove the actuator (it starts at 0)
    from shearloop.recording.recorder import iter_recording
    from protocols import wire

    samples = [wire.decode(m.payload, wire.StressSample) for m in iter_recording(s["recording"])
               if m.key.endswith("/sim/stress")]
    eta = [x.eta_r for x in samples if x.eta_r is not None]
    first, last = sum(eta[:8]) / 8, s["eta_r_mean_last_quarter"]
    assert abs(last - 150.0) < 0.6 * abs(first - 150.0), (first, last)

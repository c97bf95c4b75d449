"""The sim server's pacing line: the achieved real-time factor in realtime and max mode."""
from __future__ import annotations

import time
from types import SimpleNamespace

from sim_server.scene import load_scene
from sim_server.service import ServiceConfig, _log_pace


def _run(mode: str, strain: float):
    scene = load_scene("extruder-live")  # physical_rate 1: strain per second = rtf
    return SimpleNamespace(cfg=ServiceConfig(scene="extruder-live", session="s", mode=mode, rtf=0.04),
                           scene=scene, plant=SimpleNamespace(strain_xy=strain), tick=7)


def test_pace_line_reports_achieved_and_target_rtf(capsys):
    run = _run("realtime", 0.5)  # the scene loads first: under load it took 60 ms, and rtf read 0.0497
    wall0 = time.monotonic() - 10.0  # 10 s of wall for 0.5 strain: rtf 0.05
    state: dict = {}
    _log_pace(run, wall0, state, every=5.0)
    err = capsys.readouterr().err
    assert "tick 7, strain 0.5, achieved rtf 0.05 (target 0.04)" in err
    _log_pace(_run("realtime", 0.6), wall0, state, every=5.0)  # not due again yet
    assert capsys.readouterr().err == ""
    _log_pace(_run("max", 0.5), wall0, {}, every=5.0)
    assert "(max)" in capsys.readouterr().err
    _log_pace(_run("lockstep", 0.5), wall0, {}, every=0.0)  # lockstep has no pace to report
    assert capsys.readouterr().err == ""

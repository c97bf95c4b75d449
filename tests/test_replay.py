"""replay --to-rrd (read back with rerun's own reader) and --drive-controller, on real files."""
from __future__ import annotations

import csv
import subprocess
import sys

from protocols import wire
from shearloop.recording.recorder import Recorder
from svc_helpers import ROOT

SID = "test-replay"
N = 12


def _sample(i: int) -> wire.StressSample:
    return wire.StressSample(SID, i, i, 0.05 * (i + 1), 0.05 * (i + 1), 0.0, 1.0, 0.0, 200.0 + i, 0.0, 50.0,
                             150.0 + i, 200.0 + 5 * i, 10.0, 200.0, 1.0, 0.01, 200.0, 3.0, 180.0)


def _snapshot(i: int) -> wire.StateSnapshot:
    return wire.StateSnapshot(SID, i, 0.1 * i, 0.1 * i, 0.0, [10.0, 10.0, 10.0], [1.0 * i, 0.0],
                              [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]], [1.0, 1.4, 1.0], [0, 2, 7])


def _write(path) -> None:
    with Recorder(path, SID, chunk_size=1024) as r:
        r.write(wire.events_key(SID), wire.encode(wire.Event(SID, 0, 0.0, "started", "go",
                                                              {"scene": "extruder-surrogate"})))
        for i in range(N):
            r.write(wire.stress_key(SID), wire.encode(_sample(i)))
            r.write(wire.actuator_key(SID), wire.encode(wire.ActuatorCommand(SID, i, i + 1, 0.5 * i, None, "t")))
            r.write(wire.telemetry_key(SID), wire.encode(wire.ControllerTelemetry(
                SID, i, i, 0.05 * (i + 1), "t", 180.0, 200.0 + i, 199.0 + i, 0.5 * i, {"p": 0.1 * i, "plugin": "pid"})))
            if i % 4 == 3:
                r.write(wire.snapshot_key(SID), wire.encode(_snapshot(i)))
        r.write(wire.stress_key(SID), b"{not json")  # kept, skipped by the converters


def test_to_rrd_reads_back_with_rerun(tmp_path):
    from rerun.chunk import RrdReader

    mcap, rrd = tmp_path / "s.mcap", tmp_path / "s.rrd"
    _write(mcap)
    r = subprocess.run([sys.executable, "-m", "shearloop.recording.replay", str(mcap), "--to-rrd", str(rrd)], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    rows: dict[str, int] = {}
    for ch in RrdReader(rrd).stream():
        rows[ch.entity_path] = rows.get(ch.entity_path, 0) + ch.num_rows
    assert rows["/series/viscosity/eta_r"] == N
    assert rows["/series/viscosity/setpoint"] == N
    assert rows["/series/omega"] == N
    assert rows["/series/stress/hydro"] == N and rows["/series/stress/contact"] == N
    assert rows["/series/dissipation"] == N
    assert rows["/controller/output"] == N and rows["/controller/terms/p"] == N
    assert rows["/scene/particles"] == N // 4 and rows["/scene/box"] == N // 4
    assert rows["/scene/le_shift"] == N // 4
    assert rows["/events"] == 1
    assert RrdReader(rrd).blueprints()  # the layout travels with the file


def test_drive_controller_writes_recorded_and_plugin_omega(tmp_path):
    mcap, out = tmp_path / "s.mcap", tmp_path / "pid.csv"
    _write(mcap)
    r = subprocess.run([sys.executable, "-m", "shearloop.recording.replay", str(mcap), "--drive-controller", "pid",
                        "--param", "kp=0.01", "--csv", str(out)], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == N
    assert [int(x["tick"]) for x in rows] == list(range(N))
    assert [float(x["recorded_omega"]) for x in rows] == [0.5 * i for i in range(N)]  # the command answering sample i
    assert all(float(x["plugin_omega"]) >= 0 for x in rows)
    bad = subprocess.run([sys.executable, "-m", "shearloop.recording.replay", str(mcap), "--drive-controller", "no-such"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.startswith("shearloop: error: replay:")
    assert bad.stderr.count("\n") == 1


def test_sessions_lists_scene_controller_and_size(tmp_path):
    _write(tmp_path / "s.mcap")
    r = subprocess.run([sys.executable, "-m", "shearloop.recording.sessions", "--dir", str(tmp_path)], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    line = [x for x in r.stdout.splitlines() if x.startswith("s.mcap")][0]
    assert SID in line and "extruder-surrogate" in line and "t (pid)" in line and "KiB" in line

"""Input bounds of the command line (issue #12): every bad file or flag is one line naming it, exit 2.

Also: ``--init`` runs report the volume fraction the file implies, and SIGINT stops a long packing
within a second.
"""
from __future__ import annotations

import json
import select
import signal
import subprocess
import sys
import time

import pytest

from shearloop.cli import main
from sim_server.scene import max_particles

from conftest import default_sigint

ROOT = __import__("pathlib").Path(__file__).resolve().parent.parent


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("shearloop: error:"), err
    return lines[0]


def test_particle_number_is_bounded_by_memory(capsys):
    limit = max_particles()
    assert 10_000 < limit < 10_000_000_000
    rc, _, err = run_cli(capsys, "simulate", "steady-shear", "--set", f"system.n={limit + 1}")
    line = _one_error_line(err)
    assert rc == 2 and "system.n" in line and f"<= {limit}" in line and "memory" in line


@pytest.mark.parametrize("content, fragment", [
    ("", "physics.stokes_drag: is required"),
    ("[system]\nn = " + "9" * 5000 + "\n", "invalid TOML"),
])
def test_bad_scene_files_name_the_file(tmp_path, capsys, content, fragment):
    f = tmp_path / "s.toml"
    f.write_text(content)
    rc, _, err = run_cli(capsys, "simulate", str(f))
    line = _one_error_line(err)
    assert rc == 2 and fragment in line and str(f) in line


def test_init_run_reports_the_files_volume_fraction(tmp_path, capsys):
    out = tmp_path / "p.dat"
    assert run_cli(capsys, "export-config", "steady-shear", "--out", str(out), "--set", "system.n=30",
                   "--set", "system.phi=0.4", "--set", "run.preshear=0.01", "--quiet")[0] == 0
    js = tmp_path / "s.json"
    rc, text, _ = run_cli(capsys, "simulate", "steady-shear", "--init", str(out), "--strain", "0.01",
                          "--set", "run.preshear=0", "--summary-json", str(js), "--quiet")
    assert rc == 0
    s = json.loads(js.read_text())
    assert s["n"] == 30 and s["phi"] == pytest.approx(0.4, rel=1e-9)  # the scene says 500 and 0.55
    assert "phi = 0.4 (from --init" in text


def test_sigint_stops_a_long_packing_within_a_second():
    p = subprocess.Popen([sys.executable, "-m", "shearloop.cli", "simulate", "steady-shear", "--set",
                          "system.n=100000", "--set", "system.phi=0.6", "--quiet"], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint)
    try:
        time.sleep(6)  # imports and the first packing stages; the relaxation at phi 0.6 takes minutes
        assert p.poll() is None, p.stderr.read()
        t0 = time.monotonic()
        p.send_signal(signal.SIGINT)
        ready, _, _ = select.select([p.stderr], [], [], 10.0)  # never block forever on a stuck child
        assert ready, "no line on stderr 10 s after SIGINT"
        line = p.stderr.readline()
        reacted = time.monotonic() - t0
        assert p.wait(30) == 130
        assert "interrupted" in line and reacted < 1.0, (line, reacted)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(5)


def test_plugin_sizes_are_bounded_before_anything_starts(capsys):
    """``--param median_k=1000000000`` made the filter allocate k floats; now one line, exit 2,
    from the plugin's table (every plugin that keeps a median) and from `run` before it spawns."""
    from controller import registry
    from controller.plugin import MEDIAN_K_MAX, ParamError

    for name in ("pid", "gain-scheduled", "extremum-seeking"):
        with pytest.raises(ParamError, match=rf"{name}: parameter 'median_k' must be an integer <= {MEDIAN_K_MAX}, "
                                             r"got 1000000000$"):
            registry.load(name, {"median_k": 1000000000})
        plugin = registry.load(name, {"median_k": MEDIAN_K_MAX})  # the bound itself is accepted
        assert plugin.state()["plugin"] == name
    t0 = time.monotonic()
    rc, _, err = run_cli(capsys, "run", "--scene", "extruder-surrogate", "--record-dir", "",
                         "--param", "median_k=1000000000")
    line = _one_error_line(err)
    assert rc == 2 and f"median_k' must be an integer <= {MEDIAN_K_MAX}" in line
    assert time.monotonic() - t0 < 5  # refused at the edge: no server waiting for a controller

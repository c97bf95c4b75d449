"""The ``shearloop`` command line: scenes, simulate (CSV/Parquet/JSON, errors, Ctrl-C) and bench."""
from __future__ import annotations

import csv
import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from shearloop.cli import main

TINY = ["--set", "system.n=30", "--strain", "0.02", "--set", "run.preshear=0.01",
        "--set", "run.sample_every=0.005"]

REQUIRED_COLUMNS = [
    "time", "strain_xy", "strain_zy", "rate_xy", "rate_zy", "sigma_xy", "sigma_zy", "sigma_xy_hydro",
    "sigma_xy_contact", "eta_r", "pressure", "contacts_per_particle", "sliding_fraction", "max_overlap", "dt",
]
REQUIRED_SUMMARY = ["eta_r_mean", "strain", "steps", "wall_s", "wall_s_per_strain", "max_overlap", "n", "phi"]


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def table_rows(text: str, header_word: str) -> list[list[str]]:
    """Rows of the first plain-text table whose header line contains ``header_word``."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if header_word in line)
    assert set(lines[start + 1].replace(" ", "")) == {"-"}, lines[start + 1]
    width = len(re.split(r"\s{2,}", lines[start].strip()))
    rows = []
    for line in lines[start + 2:]:
        cells = re.split(r"\s{2,}", line.strip())
        if not line.strip() or len(cells) != width:
            break
        rows.append(cells)
    return rows


def header_cells(text: str, header_word: str) -> list[str]:
    line = next(line for line in text.splitlines() if header_word in line)
    return re.split(r"\s{2,}", line.strip())


# ---------------------------------------------------------------------------------------------
# scenes
# ---------------------------------------------------------------------------------------------

def test_scenes_lists_builtins(capsys):
    rc, out, err = run_cli(capsys, "scenes")
    assert rc == 0, err
    names = {line.split()[0] for line in out.splitlines()[2:] if line.strip()}
    assert {"steady-shear", "frictionless", "contact-only", "so"} <= names
    steady = next(line for line in out.splitlines() if line.startswith("steady-shear "))
    assert "full physics" in steady  # descriptions are shown


# ---------------------------------------------------------------------------------------------
# simulate
# ---------------------------------------------------------------------------------------------

def test_simulate_writes_csv_and_summary(tmp_path, capsys):
    csv_path, js = tmp_path / "run.csv", tmp_path / "summary.json"
    rc, out, err = run_cli(capsys, "simulate", "steady-shear", *TINY, "--out", str(csv_path),
                           "--summary-json", str(js), "--quiet")
    assert rc == 0, err
    with open(csv_path, newline="") as fh:
        reader = csv.DictReader(fh)
        header = reader.fieldnames
        rows = [{k: float(v) for k, v in r.items()} for r in reader]
    assert header is not None and set(REQUIRED_COLUMNS) <= set(header)
    assert len(rows) == 4  # strain 0.02 / sample_every 0.005
    for r in rows:
        for c in REQUIRED_COLUMNS:
            assert math.isfinite(r[c]), (c, r[c])
        assert r["dt"] > 0 and r["rate_xy"] == pytest.approx(1.0)
    # preshear is steady shear too, so the accumulated strain ends at preshear + strain
    assert rows[-1]["strain_xy"] == pytest.approx(0.03, rel=1e-9)
    assert rows[-1]["time"] == pytest.approx(0.02, rel=1e-9)

    summary = json.loads(js.read_text())
    for key in REQUIRED_SUMMARY:
        assert key in summary, key
    assert summary["steps"] > 0 and summary["steps"] >= sum(r["steps"] for r in rows)
    assert summary["strain"] == pytest.approx(0.02)
    assert summary["n"] == 30 and summary["phi"] == pytest.approx(0.55)
    assert summary["wall_s"] > 0
    assert summary["wall_s_per_strain"] == pytest.approx(summary["wall_s"] / 0.03)
    assert summary["max_overlap"] == pytest.approx(max(r["max_overlap"] for r in rows))
    eta_half = [r["eta_r"] for r in rows[2:]]
    assert summary["eta_r_mean"] == pytest.approx(sum(eta_half) / len(eta_half))
    assert summary["eta_r_sem"] is None  # too few samples for a block SEM: NaN written as null

    # the printed summary
    assert "eta_r" in out and "steps" in out and "per unit strain" in out and "max overlap" in out
    assert str(summary["steps"]) in out


def test_summary_agrees_with_simulate(capsys):
    """The CLI's incremental driver reproduces sim_server.simulation.simulate()."""
    from sim_server.scene import load_scene
    from sim_server.simulation import simulate

    from shearloop.simulate import run_scene

    ovr = ["system.n=30", "run.strain=0.02", "run.preshear=0.01", "run.sample_every=0.005"]
    rows: list[dict] = []
    mine = run_scene(load_scene("steady-shear", ovr), on_row=rows.append)
    ref = simulate(load_scene("steady-shear", ovr))
    assert len(rows) == len(ref.rows)
    assert [r["eta_r"] for r in rows] == pytest.approx([r["eta_r"] for r in ref.rows], rel=1e-12)
    for key in ("steps", "strain", "preshear", "n", "phi", "effects", "integrator", "solver"):
        assert mine[key] == ref.summary[key], key
    for key in ("eta_r_mean", "max_overlap", "steps_per_strain"):
        assert mine[key] == pytest.approx(ref.summary[key], rel=1e-12), key
    assert set(ref.summary) <= set(mine)


def test_simulate_parquet(tmp_path, capsys):
    pq = pytest.importorskip("pyarrow.parquet")
    path = tmp_path / "run.parquet"
    rc, out, err = run_cli(capsys, "simulate", "steady-shear", *TINY, "--out", str(path), "--quiet")
    assert rc == 0, err
    table = pq.read_table(path)
    assert table.num_rows == 4 and set(REQUIRED_COLUMNS) <= set(table.column_names)


def test_parquet_without_pyarrow_is_a_clear_error(tmp_path, capsys, monkeypatch):
    for mod in ("pyarrow", "pyarrow.parquet"):
        monkeypatch.setitem(sys.modules, mod, None)  # makes `import pyarrow` raise ImportError
    rc, out, err = run_cli(capsys, "simulate", "steady-shear", *TINY, "--out", str(tmp_path / "x.parquet"))
    assert rc == 2
    assert err.startswith("shearloop: error:") and "pyarrow" in err and ".csv" in err
    assert not (tmp_path / "x.parquet").exists()


@pytest.mark.parametrize("argv, needle", [
    (["simulate", "no-such-scene"], "no-such-scene"),
    (["simulate", "steady-sheer"], "did you mean 'steady-shear'"),
    (["simulate", "steady-shear", "--set", "physics.contacts.mu=-1"], "physics.contacts.mu"),
    (["simulate", "steady-shear", "--set", "physics.contacts.mux=1"], "physics.contacts.mux"),
    (["simulate", "steady-shear", "--set", "nonsense"], "KEY=VALUE"),
    (["simulate", "steady-shear", "--set", "system.n=-1", "--set", "run.tol=0"], "system.n"),
    (["simulate", "does/not/exist.toml"], "not found"),
    (["simulate", "steady-shear", "--strain", "abc"], "--strain"),
    (["simulate", "steady-shear", "--strain", "0"], "--strain"),
    (["simulate", "steady-shear", "--out", "samples.txt"], "use FILE.csv or FILE.parquet"),
    (["simulate", "steady-shear", "--out", "/no/such/dir/s.csv"], "does not exist"),
    (["simulate", "steady-shear", "--summary-json", "/no/such/dir/s.json"], "does not exist"),
    (["simulate", "steady-shear", "--set", "physics.stokes_drag=false"], "stokes_drag"),
    (["simulate"], "SCENE"),
    (["frobnicate"], "frobnicate"),
    (["bench", "step", "--n", "40,x"], "--n"),
    (["bench", "effects", "--steps", "0"], "--steps"),
    (["bench", "step", "--phi", "0.9", "--n", "40"], "system.phi"),
    (["bench", "step", "--n", "40", "--set", "run.friction_trial_tol=0"], "friction_trial_tol"),
    (["bench", "effects", "--set", "run.friction_trial_tol=x"], "friction_trial_tol"),
])
def test_errors_exit_2_with_one_line(capsys, argv, needle):
    rc, out, err = run_cli(capsys, *argv)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("shearloop: error: ")
    assert needle in lines[0]
    assert "Traceback" not in err


def test_keyboard_interrupt_keeps_rows(tmp_path, capsys, monkeypatch):
    from sim_server import engine as engine_mod

    real_step = engine_mod.Engine.step

    def step(self, *a, **k):
        if self.strain_xy > 0.04:  # past the preshear (0.01) and a few samples (0.005 each)
            raise KeyboardInterrupt
        return real_step(self, *a, **k)

    monkeypatch.setattr(engine_mod.Engine, "step", step)
    csv_path, js = tmp_path / "run.csv", tmp_path / "s.json"
    rc, out, err = run_cli(capsys, "simulate", "steady-shear", *TINY, "--strain", "1.0", "--out", str(csv_path),
                           "--summary-json", str(js), "--quiet")
    assert rc == 130
    assert "interrupted" in err and "Traceback" not in err
    with open(csv_path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert 1 <= len(rows) < 200
    summary = json.loads(js.read_text())
    assert summary["interrupted"] is True and summary["strain_requested"] == pytest.approx(1.0)
    assert 0 < summary["strain"] < 1.0 and summary["samples"] == len(rows)
    assert "interrupted run" in out


# ---------------------------------------------------------------------------------------------
# bench
# ---------------------------------------------------------------------------------------------

def test_bench_step_table(tmp_path, capsys):
    png = tmp_path / "scaling.png"
    rc, out, err = run_cli(capsys, "bench", "step", "--n", "40,60", "--steps", "3", "--plot", str(png))
    assert rc == 0, err
    assert out.startswith("machine: ") and "numba" in out and "numpy" in out
    head = header_cells(out, "median ms/step")
    assert head[:4] == ["N", "threads", "pairs listed", "median ms/step"]
    rows = table_rows(out, "median ms/step")
    assert [r[0] for r in rows] == ["40", "60"]
    col = {name: i for i, name in enumerate(head)}
    assert [r[col["threads"]] for r in rows] == ["1", "1"]  # at most one thread per 200 particles
    for r in rows:
        assert len(r) == len(head)
        assert int(r[col["pairs listed"]]) > 0
        for name in ("median ms/step", "ns/particle-step", "median dt", "steps/strain", "est. wall s/strain"):
            assert float(r[col[name]]) > 0, name
        assert float(r[col["mean CG it"]]) >= 1
    m = re.search(r"~ N\^(-?[0-9.]+)", out)
    assert m and math.isfinite(float(m.group(1)))
    assert "tracemalloc" in out and "ru_maxrss" in out
    assert png.stat().st_size > 1000 and png.read_bytes()[:4] == b"\x89PNG"


def test_bench_effects_table(capsys):
    rc, out, err = run_cli(capsys, "bench", "effects", "--n", "40", "--steps", "3",
                           "--set", "run.friction_trial_tol=1e-6")
    assert rc == 0, err
    assert out.startswith("machine: ")
    assert "phi = 0.55, with run.friction_trial_tol=1e-6, one shared packing" in out
    head = header_cells(out, "ratio to full")
    rows = table_rows(out, "ratio to full")
    labels = [r[0] for r in rows]
    assert labels == ["full physics", "no lubrication", "squeeze-only lubrication", "frictionless (mu=0)",
                      "no rotation", "no contacts"]
    col = {name: i for i, name in enumerate(head)}
    ratios = [float(r[col["ratio to full"]]) for r in rows]
    assert ratios[0] == pytest.approx(1.0)
    assert all(x > 0 and math.isfinite(x) for x in ratios)
    for r in rows:
        assert float(r[col["median ms/step"]]) > 0 and float(r[col["est. wall s/strain"]]) > 0
    assert "stokes drag cannot be removed" in out.lower()


def test_bench_step_lfdem_section(capsys):
    rc, out, err = run_cli(capsys, "bench", "step", "--n", "40", "--steps", "2", "--lfdem",
                           "--lfdem-preshear", "0", "--lfdem-strain", "0.002")
    assert rc == 0, err
    assert out.index("LF_DEM comparison") > out.index("median ms/step")  # last section
    head = header_cells(out, "ratio ours/LF_DEM")
    rows = table_rows(out, "ratio ours/LF_DEM")
    assert [r[0] for r in rows] == ["euler", "midpoint"]
    col = {name: i for i, name in enumerate(head)}
    for r in rows:
        assert float(r[col["ratio ours/LF_DEM"]]) > 0 and float(r[col["wall s/strain"]]) > 0
    assert "fitted scaling exponent: n/a" in out  # one N only


# ---------------------------------------------------------------------------------------------
# entry point in a real process
# ---------------------------------------------------------------------------------------------

def test_entry_point_subprocess(tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    ok = subprocess.run([sys.executable, "-m", "shearloop.cli", "scenes"], capture_output=True, text=True,
                        env=env, timeout=120)
    assert ok.returncode == 0, ok.stderr
    assert "steady-shear" in ok.stdout
    script = shutil.which("shearloop") or str(Path(sys.executable).with_name("shearloop"))
    cmd = [script] if os.path.exists(script) else [sys.executable, "-m", "shearloop.cli"]
    bad = subprocess.run(cmd + ["simulate", "no-such-scene"], capture_output=True, text=True, env=env,
                         timeout=120)
    assert bad.returncode == 2
    assert bad.stderr.startswith("shearloop: error: ") and "Traceback" not in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1

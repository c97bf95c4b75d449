"""shearloop sweep on a real Dask LocalCluster: a two-point grid, a restart that skips finished runs,
and a failing run that is reported and kept out of the table."""
from __future__ import annotations

import argparse
import csv
import io
import json

import pytest

from shearloop import sweep
from shearloop.runner import MEASUREMENT_COLUMNS, RunSpec

TINY = ["--set", "system.n=12", "--set", "system.phi=0.35", "--set", "run.preshear=0.01",
        "--set", "run.sample_every=0.004", "--strain", "0.02"]


def _parser():
    p = argparse.ArgumentParser()
    sweep.register(p.add_subparsers())
    return p


def _run(argv, capsys=None):
    args = _parser().parse_args(["sweep", *argv])
    err = io.StringIO()
    out = io.StringIO()
    rc = args.func(args, out=out, err=err)
    return rc, out.getvalue(), err.getvalue()


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_grid_and_keys():
    specs = sweep.build_grid("so", ["protocol.omega=1,3", "system.phi=0.4,0.5"], ["system.n=12"], 0.1)
    assert [s.params for s in specs][:2] == [(("protocol.omega", "1"), ("system.phi", "0.4")),
                                             (("protocol.omega", "1"), ("system.phi", "0.5"))]
    assert len(specs) == 4
    # the key depends on values, not on their spelling
    a = RunSpec("so", (("protocol.omega", "1"),), ("system.n=12",), 0.1)
    b = RunSpec("so", (("protocol.omega", "1.0"),), ("system.n=12",), 0.1)
    c = RunSpec("so", (("protocol.omega", "2"),), ("system.n=12",), 0.1)
    assert a.key() == b.key() != c.key()
    with pytest.raises(sweep.SweepError):
        sweep.parse_over("protocol.omega")
    with pytest.raises(sweep.SweepError, match="twice"):
        sweep.build_grid("so", ["protocol.omega=1", "protocol.omega=2"])


def test_bad_grid_point_is_rejected_before_running(tmp_path):
    rc, _, err = _run(["steady-shear", "--over", "physics.contacts.mu=0.5,-1", *TINY, "--out", str(tmp_path / "t.csv"),
                       "--quiet"])
    assert rc == 2 and "physics.contacts.mu" in err and ">= 0" in err
    assert not (tmp_path / "t.csv").exists()


def test_two_point_sweep_then_restart_skips_finished_runs(tmp_path):
    out = tmp_path / "table.csv"
    rc, _, err = _run(["so", "--over", "protocol.omega=1,3", *TINY, "--jobs", "2", "--out", str(out), "--quiet"])
    assert rc == 0, err
    rows = _rows(out)
    assert len(rows) == 2
    header = list(rows[0].keys())
    assert header[:2] == ["protocol.omega", "scene"] or header[0] == "protocol.omega"
    assert set(MEASUREMENT_COLUMNS) <= set(header) and header[-1] == "wall_s"
    assert sorted(float(r["protocol.omega"]) for r in rows) == [1.0, 3.0]
    for r in rows:
        assert float(r["eta_r"]) > 1.0 and float(r["wall_s"]) > 0  # measured numbers, not placeholders
        assert float(r["W"]) >= float(r["W_xy"]) > 0 and float(r["W_zy"]) > 0
        assert float(r["n_particles"]) == 12
    # the cross-shear cost grows with the frequency
    w = {float(r["protocol.omega"]): float(r["W_zy"]) for r in rows}
    assert w[3.0] > w[1.0]
    # restart with one more value: only the new point runs
    rc, _, err = _run(["so", "--over", "protocol.omega=1,3,2", *TINY, "--jobs", "1", "--out", str(out), "--quiet"])
    assert rc == 0, err
    assert "1 runs finished, 2 already in the table" in err
    rows2 = _rows(out)
    assert len(rows2) == 3 and rows2[:2] == rows  # old rows untouched
    # a different --over key cannot append to this table
    rc, _, err = _run(["so", "--over", "system.seed=1,2", *TINY, "--out", str(out), "--quiet"])
    assert rc == 2 and "other columns" in err


def test_failing_run_is_reported_and_kept_out(tmp_path):
    """protocol.gamma0 = 0 is a valid scene but a pure oscillation without amplitude has no cycle to
    measure: a real run failure (the runner raises), not a scene error."""
    out = tmp_path / "t.csv"
    rc, _, err = _run(["random-organization", "--over", "protocol.gamma0=0.01,0", *TINY, "--jobs", "2",
                       "--out", str(out), "--quiet"])
    assert rc == 1
    assert "run failed (protocol.gamma0=0): ValueError: pure oscillation with gamma0 = 0" in err
    rows = _rows(out)
    assert [r["protocol.gamma0"] for r in rows] == ["0.01"]
    fails = [json.loads(line) for line in (tmp_path / "t.failures.jsonl").read_text().splitlines()]
    assert len(fails) == 1 and fails[0]["protocol.gamma0"] == "0"
    assert "Traceback" in fails[0]["traceback"] and "pure oscillation with gamma0 = 0" in fails[0]["error"]
    # a restart retries only the failure (and still reports it)
    rc, _, err = _run(["random-organization", "--over", "protocol.gamma0=0.01,0", *TINY, "--jobs", "1",
                       "--out", str(out), "--quiet"])
    assert rc == 1 and "0 runs finished, 1 already in the table, 1 failed" in err

"""shearloop bench accuracy: the tiny (test-only) scale end to end, and the error analysis on
synthetic rows with known answers."""
from __future__ import annotations

import argparse
import io
import math

import pytest

from shearloop.bench import accuracy as ba


def test_tiny_accuracy_bench_end_to_end(tmp_path, monkeypatch):
    monkeypatch.setenv(ba.TINY_ENV, "1")
    p = argparse.ArgumentParser()
    ba.register(p.add_subparsers())
    args = p.parse_args(["accuracy", "--quick", "--out", str(tmp_path), "--quiet", "--jobs", "2"])
    out, err = io.StringIO(), io.StringIO()
    assert args.func(args, out=out, err=err) == 0, err.getvalue()
    md = (tmp_path / "accuracy.md").read_text()
    png = tmp_path / "accuracy_pareto.png"
    assert png.read_bytes()[:4] == b"\x89PNG" and png.stat().st_size > 5000
    # every knob value of the tiny scale, for both protocols, with a measured eta and a wall time
    lines = [line for line in md.splitlines() if line.startswith("| SS ") or line.startswith("| SO ")]
    scale = ba.SCALES["tiny"]
    expected = sum(len(k.values) for k in scale.knobs) + len(scale.ns)
    assert len(lines) == 2 * expected
    for line in lines:
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert float(cells[3].split("±")[0]) > 1.0  # eta_r
        assert float(cells[6]) > 0  # s per strain
    assert md.count("reference") >= 2 * (len(scale.knobs) + 1)
    assert "shipped default" in md and "## Defaults" in md
    assert "| SS | run.integrator | midpoint |" in out.getvalue()
    # the text Pareto plot: one per protocol, in the terminal and in accuracy.md, one marker per
    # non-reference point (tiny scale: tol 1e-4, euler, n = 8)
    for text in (out.getvalue(), md):
        assert text.count("error against cost") == 2
    block = md.split("SS: error against cost", 1)[1].split("```", 1)[0]
    grid = "".join(ln.split("|", 1)[1] for ln in block.splitlines() if "|" in ln)
    assert sum(grid.count(c) for c in "tin#") >= 2


def _row(tag, n, eta, sem, wall, **params):
    base = {"system.n": str(n), "run.disp_max": "0.001", "run.tol": "1e-06", "physics.contacts.kn": "10000000.0",
            "physics.contacts.kt": "5000000.0", "physics.lubrication.delta": "0.001",
            "physics.lubrication.model": "full", "run.integrator": "euler"}
    base.update(params)
    base.update({"tag": tag, "eta_r": str(eta), "eta_r_sem": str(sem), "wall_s": str(wall),
                 "strain_protocol": "1.0", "preshear": "1.0", "max_overlap": "0.01"})
    return base


def test_analysis_errors_against_the_most_accurate_setting():
    scale = ba.SCALES["tiny"]
    rows = [
        _row("accuracy-SS", 12, 100.0, 2.0, 10.0),  # default: euler, tol 1e-6 (the tol reference)
        _row("accuracy-SS", 12, 90.0, 2.0, 8.0, **{"run.tol": "0.0001"}),
        _row("accuracy-SS", 12, 103.0, 4.0, 20.0, **{"run.integrator": "midpoint"}),
        _row("accuracy-SS", 8, 80.0, 3.0, 5.0),
    ]
    pts = {(p.proto, p.knob, p.value): p for p in ba.analyse(scale, rows)}
    tol = pts[("SS", "run.tol", "0.0001")]
    assert tol.error == pytest.approx(-10.0) and tol.error_sem == pytest.approx(math.hypot(2, 2))
    assert tol.rel == pytest.approx(-0.1) and tol.s_per_strain == pytest.approx(4.0)
    assert pts[("SS", "run.tol", "1e-06")].is_reference and pts[("SS", "run.tol", "1e-06")].is_default
    eul = pts[("SS", "run.integrator", "euler")]
    assert eul.error == pytest.approx(-3.0) and eul.is_default and not eul.is_reference
    n8 = pts[("SS", "system.n", "8")]
    assert n8.error == pytest.approx(-20.0)  # against the largest N (12)
    rec = ba.recommend(list(pts.values()))
    assert rec[("SS", "run.integrator")][0].value == "euler"  # -3 +- 4.5: invisible, resolved to 10 %, cheaper
    assert rec[("SS", "run.tol")][0].value == "1e-06"  # 1e-4 is 10 % off by 3.5 sigma
    # wide error bars: no recommendation rather than a false one
    wide = [ba.Point("SS", "k", "a", 100, 40, 0, 60, 0, 1.0, 0, True, False),
            ba.Point("SS", "k", "b", 90, 40, -10, 60, -0.1, 0.5, 0, False, True)]
    p, note = ba.recommend(wide)[("SS", "k")]
    assert p is None and "not resolved" in note
    # the text plot draws exactly the non-reference points, with the knob's marker
    text = ba.text_pareto(list(pts.values()), "SS", width=30, height=8)
    grid = "".join(ln.split("|", 1)[1] for ln in text if "|" in ln)
    assert grid.count("t") + grid.count("i") + grid.count("n") + 2 * grid.count("#") == 3

"""shearloop validate at its hidden test-only scale: every figure (Fig 1C-F, 2A, 2C, 3A, 3B, 3C),
the report and its tables of measured numbers (Fig 3B's checked against runs.csv); the plan's AO
runs (Fig 3B reuses existing points, adds no SS run); and the verdict machinery on synthetic tables
with known answers."""
from __future__ import annotations

import argparse
import csv
import io
import math
import re
from dataclasses import replace

import numpy as np
import pytest

from shearloop.validation import command as validate
from shearloop.validation import report as vr
from shearloop.validation import statements as vs


def test_tiny_validation_writes_report_figures_and_numbers(tmp_path, monkeypatch):
    monkeypatch.setenv(validate.TINY_ENV, "1")
    p = argparse.ArgumentParser()
    validate.register(p.add_subparsers())
    args = p.parse_args(["validate", "--quick", "--out", str(tmp_path), "--quiet", "--jobs", "2"])
    out, err = io.StringIO(), io.StringIO()
    rc = args.func(args, out=out, err=err)
    assert rc == 0, err.getvalue()
    assert "expected duration" in err.getvalue()
    report = (tmp_path / "report.md").read_text()
    for name in vr.FIGURES:
        png = tmp_path / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
        assert f"({name}.png)" in report
    # the statement table: every docs/physics.md#what-the-paper-found statement with a verdict and a measured value
    main = report.split("### Further checks")[0]
    table = [line for line in main.splitlines() if re.match(r"^\| \d+ \|", line)]
    assert len(table) >= 18
    verdicts = {vr.AGREE, vr.DISAGREE, vr.OPEN, vr.MISSING}
    assert all(any(f"**{v}**" in line for v in verdicts) for line in table)
    assert "diverges near phi_m ~ 0.58" in report and "about 96 %" in report
    # measured numbers, not placeholders: the runs table and the csv hold finite viscosities
    with open(tmp_path / "runs.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    plan = validate.PLANS["tiny"]
    assert len(rows) == len(validate.plan_specs(plan))
    ss = [float(r["eta_r"]) for r in rows if r["tag"] == "SS"]
    assert ss and all(math.isfinite(x) and x > 1 for x in ss)
    assert f"{ss[0]:.3g}" in report
    osc = [r for r in rows if r["tag"] == "osc"]
    assert osc and all(r["irreversibility_per_cycle"].startswith("[") for r in osc)
    ao = [r for r in rows if r["tag"] == "AO"]
    assert ao and all(math.isfinite(float(r["eta_r_primary"])) for r in ao)
    _check_fig3b(report, rows, plan)
    # resuming does not rerun anything
    rc = args.func(args, out=io.StringIO(), err=io.StringIO())
    assert rc == 0


def _check_fig3b(report: str, rows: list[dict], plan: validate.Plan) -> None:
    """Fig 3B is drawn, placed between 3A and 3C, and its printed numbers are those of the runs."""
    assert "fig3b" in vr.FIGURES
    assert report.index("![fig3a](") < report.index("![fig3b](fig3b.png)") < report.index("![fig3c](")
    section = report.split("Fig 3B numbers")[1].split("###")[0]
    printed = {float(line.split("|")[1]): [c.strip() for c in line.split("|")[2:6]]
               for line in section.splitlines() if re.match(r"^\| \d", line)}
    assert sorted(printed) == sorted(plan.ao_drop_phis) and len(printed) >= 2

    def run(tag, phi, **params):
        hits = [r for r in rows if r["tag"] == tag and float(r["system.phi"]) == phi
                and all(float(r[k]) == v for k, v in params.items())]
        assert len(hits) == 1, (tag, phi, params)  # one run per parameter set: 3A/3C's point is reused
        return hits[0]

    for phi, (ss_txt, ao_txt, ratio_txt, drop_txt) in printed.items():
        ss = float(run("SS", phi, **{"physics.contacts.mu": 1.0})["eta_r"])
        ao = float(run("AO", phi, **{"protocol.n": 1.0, "protocol.alpha": plan.ao_alpha_ref})["eta_r_primary"])
        assert ss_txt.split()[0] == f"{ss:.3g}" and ao_txt.split()[0] == f"{ao:.3g}"
        assert ratio_txt.split()[0] == f"{ao / ss:.3g}" and drop_txt.split()[0] == f"{1 - ao / ss:.3g}"


def test_fig3b_runs_reuse_existing_points_and_add_no_steady_shear():
    quick = validate.PLANS["quick"]
    specs = validate.plan_specs(quick)
    keys = [s.key() for s in specs]
    assert len(keys) == len(set(keys))
    ao = {(float(dict(s.params)["system.phi"]), float(dict(s.params)["protocol.n"]),
           float(dict(s.params)["protocol.alpha"])) for s in specs if s.tag == "AO"}
    assert {(phi, 1.0, quick.ao_alpha_ref) for phi in quick.phis} <= ao
    without = validate.plan_specs(replace(quick, phis_ao_drop=()))
    added = [s for s in specs if s.key() not in {w.key() for w in without}]
    assert [s.tag for s in added] == ["AO", "AO"]  # phi = 0.50, 0.54; 0.56 is the Fig 3A/3C run
    assert sum(validate.estimate_seconds(s, quick.n) for s in added) < 60.0
    assert set(validate.PLANS["full"].ao_drop_phis) == set(validate.PLANS["full"].phis)
    with pytest.raises(ValueError, match="no steady-shear run"):
        validate.Plan(name="bad", n=10, phis_ao_drop=(0.42,))


def test_fig3b_verdict_and_numbers_on_synthetic_data():
    plan = _plan(phi_ao=0.56)
    vals = {("SS", p, 0.0, 1.0): (100.0, 2.0) for p in plan.phis}
    vals.update({("SO", p, 10.0, 1.0): (30.0, 1.0) for p in plan.phis})
    rows = _table(vals)

    def with_ao(eta):
        return rows + [{"tag": "AO", "system.phi": str(p), "protocol.n": "1", "protocol.alpha": str(plan.ao_alpha_ref),
                        "eta_r_primary": str(eta), "eta_r_primary_sem": str(0.05 * eta)} for p in plan.phis]

    pts = vr.ao_drop_series(vr.Data(with_ao(4.0)), plan)
    assert [q.phi for q in pts] == list(plan.phis)
    assert all(q.ratio == pytest.approx(0.04) and q.drop == pytest.approx(0.96) for q in pts)
    assert pts[0].ratio_sem == pytest.approx(0.04 * math.hypot(0.05, 0.02))
    _, extra = vr.statements(vr.Data(with_ao(4.0)), plan)
    v = _find(extra, "more than high-frequency SO at phi = 0.56")
    assert v.verdict == vr.AGREE and v.figure == "fig3b"
    assert not any("at phi = 0.5 " in x.statement for x in extra if x.figure == "fig3b")  # only phi > 0.54
    _, extra = vr.statements(vr.Data(with_ao(60.0)), plan)
    assert _find(extra, "more than high-frequency SO at phi = 0.56").verdict == vr.DISAGREE
    _, extra = vr.statements(vr.Data(rows), plan)  # no AO runs: never a verdict
    assert _find(extra, "more than high-frequency SO at phi = 0.56").verdict == vr.OPEN


def _table(vals):
    """Synthetic validation rows: vals maps (tag, phi, omega, mu) -> (eta, sem)."""
    rows = []
    for (tag, phi, om, mu), (eta, sem) in vals.items():
        r = {"tag": tag, "system.phi": str(phi), "physics.contacts.mu": str(mu), "eta_r": str(eta),
             "eta_r_sem": str(sem)}
        if tag == "SO":
            r["protocol.omega"] = str(om)
        rows.append(r)
    return rows


def _plan(**kw):
    return validate.Plan(name="t", n=100, phis=(0.5, 0.54, 0.56), omegas=(0.0, 0.3, 1.0, 3.0, 10.0), **kw)


def _find(stmts, text):
    return next(v for v in stmts if text in v.statement)


def test_verdicts_on_synthetic_data_with_known_answers():
    # a divergence at phi_m = 0.58 and SO values a decade lower at 0.56
    phim = 0.58
    ss = {p: 2.0 * (1 - p / phim) ** -2 for p in (0.5, 0.54, 0.56)}
    vals = {("SS", p, 0.0, 1.0): (v, 0.02 * v) for p, v in ss.items()}
    for p, v in ss.items():
        for om, f in ((0.3, 0.95), (1.0, 0.6), (3.0, 0.2), (10.0, 0.1 if p == 0.56 else 0.4)):
            vals[("SO", p, om, 1.0)] = (f * v, 0.02 * f * v)
    stmts, _ = vr.statements(vr.Data(_table(vals)), _plan())
    v1 = _find(stmts, "diverges near phi_m")
    assert v1.verdict == vr.AGREE and "0.58" in v1.measured
    assert _find(stmts, "viscosity falls").verdict == vr.AGREE
    assert _find(stmts, "most steep near").verdict == vr.AGREE
    assert _find(stmts, "about a decade").verdict == vr.AGREE
    assert _find(stmts, "drop grows with phi").verdict == vr.AGREE
    # the same data claiming an SS divergence at 0.64 disagrees
    ss64 = {p: 2.0 * (1 - p / 0.64) ** -2 for p in (0.5, 0.54, 0.56)}
    vals64 = {("SS", p, 0.0, 1.0): (v, 0.01 * v) for p, v in ss64.items()}
    stmts64, _ = vr.statements(vr.Data(_table(vals64)), _plan())
    assert _find(stmts64, "diverges near phi_m").verdict == vr.DISAGREE
    # huge error bars: not resolved
    valsn = {k: (v, 0.8 * v) for k, (v, _) in vals.items()}
    stmtsn, _ = vr.statements(vr.Data(_table(valsn)), _plan())
    assert _find(stmtsn, "about a decade").verdict == vr.OPEN
    # no error bar at all: never a verdict
    vals0 = {k: (v, float("nan")) for k, (v, _) in vals.items()}
    stmts0, _ = vr.statements(vr.Data(_table(vals0)), _plan())
    assert _find(stmts0, "about a decade").verdict == vr.OPEN


def test_fit_phi_m_recovers_a_known_divergence():
    phis = np.array([0.5, 0.54, 0.56])
    eta = 3.0 * (1 - phis / 0.585) ** -2
    pm = vr.fit_phi_m(phis, eta[None, :])
    assert pm[0] == pytest.approx(0.585, abs=1e-3)


def test_oscillation_verdict_needs_a_plateau():
    def row(phi, frac, medians):
        return {"tag": "osc", "system.phi": str(phi), "irreversibility": str(frac), "n_particles": "200",
                "cycles": str(len(medians)), "displacement_median_per_cycle": str(list(medians))}

    decaying = [10 ** (-2 - 0.2 * k) for k in range(16)]
    flat = [3e-3] * 16
    d = vr.Data([row(0.5, 0.0, decaying), row(0.55, 1.0, decaying), row(0.56, 1.0, flat), row(0.6, 1.0, flat)])
    assert vs._osc_verdict(d, 0.5).verdict == vr.AGREE  # absorbing
    assert vs._osc_verdict(d, 0.55).verdict == vr.OPEN  # still decaying: no verdict against the paper
    assert vs._osc_verdict(d, 0.56).verdict == vr.DISAGREE  # active plateau well above threshold at 0.56
    assert vs._osc_verdict(d, 0.6).verdict == vr.AGREE  # active above the transition


def test_runs_table_flags_overlaps_over_the_hardness_limit():
    from shearloop.validation.report import _runs_table

    rows = [{"tag": "SS", "system.phi": "0.56", "max_overlap": "0.02"},   # SS limit 0.03: fine
            {"tag": "SO", "system.phi": "0.56", "max_overlap": "0.02"},   # oscillation limit gamma0 = 0.01
            {"tag": "AO", "system.phi": "0.56", "max_overlap": "0.005"}]
    flagged = [ln for ln in _runs_table(rows)[2:] if "(over limit)" in ln]
    assert len(flagged) == 1 and flagged[0].startswith("| SO ")

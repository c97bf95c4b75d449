"""``shearloop validate --scale paper`` at small N: the point store is resumable (a finished point
is never recomputed), its table carries the provenance, report.md and the figures are regenerated
from a table alone, and a statement's verdict follows the table (a table that disagrees with the
paper gets 'disagree'). Real engine, real Dask LocalCluster with one worker."""
from __future__ import annotations

import csv
import io
import json
import math
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from shearloop.runner import MEASUREMENT_COLUMNS
from shearloop.validation import paper_report as pr
from shearloop.validation.paper import parse_finish_by, run_points
from shearloop.validation.points import PAPER, block_count, paper_points, select_points
from shearloop.validation.store import PROVENANCE_COLUMNS, Store, code_commit, read_rows, write_table

# a tiny plan: N = 12, a dilute phi, short preshear and protocol (seconds per point)
TINY = replace(PAPER, n=12, preshear=0.01, phis=(0.45,), omegas=(0.0, 1.0), strain_so=0.04, phi_ao=0.45,
               phis_mu=(0.45,), phi_biaxial=0.45, phi_2a=0.45, phis_osc=(0.45,), ao_ns=(1,), ao_alphas=(0.8,),
               strain_ao=0.04, sample_every=0.002)


def _tiny_points(seeds=(1,)):
    return select_points(paper_points(TINY, seeds, finite_size_ns=()), "decade")


def test_finished_points_are_not_recomputed_and_carry_provenance(tmp_path):
    pts = _tiny_points()
    assert [p.spec.tag for p in pts] == ["SS", "SO"]
    err = io.StringIO()
    res = run_points(pts, tmp_path, workers=1, progress=False, err=err)
    assert (res["done"], res["failed"], res["skipped"]) == (2, 0, 0), err.getvalue()
    store = Store(tmp_path)
    files = sorted(store.dir.glob("*.json"))
    assert len(files) == 2 and not list(store.dir.glob(".tmp-*"))
    stamps = {f.name: (f.stat().st_mtime_ns, f.read_bytes()) for f in files}
    # the second invocation finds both records: no compute, no cluster, records untouched
    err2 = io.StringIO()
    res2 = run_points(pts, tmp_path, workers=1, progress=False, err=err2)
    assert (res2["done"], res2["skipped"]) == (0, 2)
    assert "0 to run" in err2.getvalue()
    assert {f.name: (f.stat().st_mtime_ns, f.read_bytes()) for f in store.dir.glob("*.json")} == stamps
    # the table: one row per point with its provenance
    rows = read_rows(tmp_path / "runs.csv")
    assert len(rows) == 2 and set(PROVENANCE_COLUMNS) <= set(rows[0])
    commit = code_commit()
    for r, p in zip(sorted(rows, key=lambda r: r["tag"]), sorted(pts, key=lambda p: p.spec.tag)):
        assert r["pid"] == p.pid and r["seed"] == "1" and r["N"] == "12" and float(r["strain"]) == 0.04
        assert r["commit"] == commit and r["machine"] and re.match(r"\d{4}-\d\d-\d\dT", r["finished_utc"])
        assert "system.n=12" in r["set"] and "run.preshear=0.01" in r["set"] and r["scene"] == p.spec.scene
        assert float(r["wall_s"]) > 0 and r["blocks"] == str(block_count(0.04))
        # physics, not just "it ran": a suspension is more viscous than its solvent; 12 particles
        assert float(r["eta_r"]) > 1.0 and float(r["n_particles"]) == 12
    assert not (tmp_path / "checkpoints").exists() or not list((tmp_path / "checkpoints").iterdir())
    # --finish-by already passed: nothing is launched
    more = _tiny_points(seeds=(2,))
    res3 = run_points(more, tmp_path, workers=1, progress=False, err=io.StringIO(), finish_by=0.0)
    assert (res3["done"], res3["not_launched"]) == (0, 2)
    # a leftover temporary file of a killed write is not a record
    (store.dir / ".tmp-abc.json").write_text("{trunc")
    assert len(store.records()) == 2


def _record(pid, tag, params, seed, eta, sem, n=500, **extra):
    meas = {k: math.nan for k in MEASUREMENT_COLUMNS}
    meas.update(eta_r=eta, eta_r_sem=sem, eta_r_primary=eta, eta_r_primary_sem=sem, preshear=2.0, strain_protocol=5.0,
                steps_per_strain=9000.0, **extra)
    return {"pid": pid, "tag": tag, "group": "decade", "scene": "so" if tag == "SO" else "steady-shear",
            "params": params, "set": [f"system.n={n}", f"system.seed={seed}"], "seed": seed, "N": n, "strain": 5.0,
            "discard": 0.2, "blocks": 8, "wall_s": 3600.0, "commit": "abc", "machine": "test", "finished_utc": "x",
            "measurements": meas}


def _decade_table(path: Path, eta_so: float) -> None:
    recs = []
    for seed, (ss, so) in ((1, (1000.0, eta_so)), (2, (1040.0, eta_so * 1.04))):
        recs.append(_record(f"SS{seed}", "SS", {"system.phi": "0.56", "physics.contacts.mu": "1.0"}, seed, ss, 20.0))
        recs.append(_record(f"SO{seed}", "SO", {"system.phi": "0.56", "physics.contacts.mu": "1.0",
                                                "protocol.omega": "20.0"}, seed, so, so * 0.02))
    write_table(recs, path)


def _verdict_of(report: str, start: str) -> str:
    line = next(l for l in report.splitlines() if start in l)
    return re.search(r"\*\*(.+?)\*\*", line).group(1)


@pytest.mark.parametrize("eta_so, expect", [(100.0, "agree"), (900.0, "disagree")])
def test_report_regenerated_from_a_table_and_its_verdict_can_fail(tmp_path, eta_so, expect):
    table = tmp_path / "runs.csv"
    _decade_table(table, eta_so)
    pts = paper_points(PAPER)
    path = pr.write_paper_report(tmp_path, PAPER, pts, command="shearloop validate --scale paper --report-only")
    report = path.read_text()
    assert "`shearloop validate --scale paper --report-only`" in report.splitlines()[2]
    # eta_SS / eta_SO = 10 (a decade) agrees; 1.1 disagrees with 'about a decade'
    assert _verdict_of(report, "the drop is about a decade at phi = 0.56") == expect
    assert f"4 of {len(pts)} points finished" in report
    assert "## Points still missing" in report and "| fig1c-0.56 | SO phi = 0.56" in report
    for name in pr.FIGURES:
        png = tmp_path / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # regenerating from the same table gives the same verdicts (the intervals are seeded once per process)
    again = pr.write_paper_report(tmp_path, PAPER, pts).read_text()
    verdicts = lambda t: re.findall(r"^\| \d+ \| (.+?) \|.*\*\*(.+?)\*\*", t, re.M)  # noqa: E731
    assert verdicts(again) == verdicts(report) and len(verdicts(report)) >= 18


def test_one_packing_gets_no_verdict_and_packings_combine():
    rows = [{k: str(v) for k, v in _flat_row(seed, eta, sem).items()}
            for seed, eta, sem in ((1, 100.0, 1.0), (2, 120.0, 1.0))]
    both = pr.combine(rows, strict=True)[0]
    assert both["packings"] == 2 and both["eta_r"] == pytest.approx(110.0)
    # across-packing error std / sqrt(2) = 10 dominates the within-run sqrt(2) / 2
    assert both["eta_r_sem"] == pytest.approx(10.0)
    one = pr.combine(rows[:1], strict=True)[0]
    assert one["packings"] == 1 and math.isnan(one["eta_r_sem"])
    assert pr.combine(rows[:1], strict=False)[0]["eta_r_sem"] == pytest.approx(1.0)


def _flat_row(seed, eta, sem):
    return {"tag": "SS", "system.phi": 0.55, "physics.contacts.mu": 1.0, "N": 500, "seed": seed, "eta_r": eta,
            "eta_r_sem": sem, "wall_s": 1.0}


def test_table_without_provenance_is_refused(tmp_path):
    t = tmp_path / "runs.csv"
    with open(t, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["tag", "eta_r"])
        w.writerow(["SS", "1.0"])
    with pytest.raises(ValueError, match="missing provenance columns"):
        read_rows(t)


def test_point_set_priority_and_protocol():
    pts = paper_points()
    assert all(p.n >= 500 for p in pts if p.group != "finite-size")
    assert [p.group for p in pts[:4]] == ["decade"] * 4
    assert (pts[0].spec.tag, pts[1].spec.tag, pts[0].params()["system.phi"]) == ("SS", "SO", 0.56)
    assert {p.seed for p in pts} == {1, 2} and len({p.pid for p in pts}) == len(pts)
    groups = [p.group for p in pts]
    assert groups.index("fig1d") < groups.index("fig3a") < groups.index("fig3b")
    for p in pts:
        if p.spec.tag != "osc":
            assert p.spec.strain >= 5 and p.spec.blocks == 8 and p.spec.discard == 0.2  # 8 blocks of 0.5 strain
            assert "run.preshear=2.0" in p.spec.overrides
    fs = sorted((p.n, p.seed) for p in pts if p.params().get("system.phi") == 0.55 and p.spec.tag == "SS")
    assert fs == [(250, 1), (250, 2), (500, 1), (500, 2), (1000, 1), (1000, 2)]
    with pytest.raises(ValueError, match="unknown group 'fig9'"):
        select_points(pts, "fig9")


def test_finish_by_and_cli_errors(tmp_path):
    assert parse_finish_by("19:35", now=0.0) == pytest.approx(19 * 3600 + 35 * 60)
    with pytest.raises(ValueError, match="HH:MM"):
        parse_finish_by("7pm")
    cmd = [sys.executable, "-m", "shearloop.cli", "validate", "--scale", "paper", "--results", str(tmp_path), "--points", "nope", "--report-only"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "unknown group 'nope'" in p.stderr


def test_a_point_stopped_midway_resumes_from_its_checkpoint_bit_for_bit(tmp_path):
    from shearloop.validation.checkpoint import execute_point, progress_of

    spec = _tiny_points()[1].spec  # SO, 0.01 preshear + 0.04 protocol
    whole = execute_point(spec, tmp_path / "a.pkl", chunk_strain=0.01)
    assert whole["ok"] and whole["sessions"] == 1
    calls = []
    for _ in range(10):  # one chunk per call: the preshear, then the protocol's four
        res = execute_point(spec, tmp_path / "b.pkl", chunk_strain=0.01, max_chunks=1)
        calls.append(res)
        if res["ok"]:
            break
        assert res.get("stopped") and (tmp_path / "b.pkl").is_file()
        assert 0.0 < progress_of(tmp_path / "b.pkl") < 1.0  # what the progress bar reads
    assert len(calls) >= 4 and calls[-1]["ok"] and calls[-1]["sessions"] == len(calls)
    a, b = whole["measurements"], calls[-1]["measurements"]
    assert a["eta_r"] == b["eta_r"] and a["steps"] == b["steps"] and a["eta_r_windows"] == b["eta_r_windows"]
    assert a["eta_r"] > 1.0 and a["windows_averaged"] >= 8
    # the same physics as the unchunked runner (the chunks only move window boundaries by rounding)
    from shearloop.runner import execute

    plain = execute(spec)["measurements"]
    assert b["eta_r"] == pytest.approx(plain["eta_r"], rel=1e-3)


def test_cost_calibration_from_a_point_in_progress(tmp_path):
    from shearloop.validation.checkpoint import progress_path
    from shearloop.validation.paper import calibration_from_progress
    from shearloop.validation.points import point_cost

    p = paper_points()[0]
    store = Store(tmp_path)
    ck = store.checkpoint(p)
    ck.parent.mkdir(parents=True)
    ck.write_bytes(b"")
    # a quarter done in the model's time for a half: measured cost is twice the model's
    progress_path(ck).write_text(json.dumps({"strain_done": 1.75, "strain_total": 7.0, "phase": "preshear",
                                             "wall_s": point_cost(p) / 2}))
    assert calibration_from_progress(store, [p]) == pytest.approx(2.0)
    assert calibration_from_progress(Store(tmp_path / "none"), [p]) is None


def test_probe_calibration_excludes_the_fixed_costs():
    """The probe times the difference of a short and a twice as long warm run: packing and compile
    cancel, so the factor is the measured marginal cost per modelled second (positive, finite)."""
    from shearloop.validation.paper import probe_calibration

    factor = probe_calibration(_tiny_points()[0], strain=0.01)
    assert math.isfinite(factor) and factor > 0


def test_finish_by_a_little_in_the_past_means_now_and_far_in_the_past_means_tomorrow():
    from shearloop.validation.paper import parse_finish_by

    now = 19 * 3600.0  # 19:00 UTC on 1970-01-01
    assert parse_finish_by("18:30", now=now) == 18.5 * 3600  # 30 min ago: stop launching now
    assert parse_finish_by("06:30", now=now) == (24 + 6.5) * 3600  # 12.5 h ago: tomorrow's

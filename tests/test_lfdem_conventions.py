"""LF_DEM's conventions as scene choices: the stiffness form, the contact dashpot (and its place in
the energy ledger), the lfdem-reference scene and `bench lfdem`'s input checks and statistics."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim_server.effects.contacts import STIFFNESS_UNIT, Contacts
from sim_server.kernels import contacts as kc
from sim_server.ledger import REMAINDER_LIMIT
from sim_server.scene import SceneError, load_scene
from sim_server.simulation import build_effects, simulate
from shearloop.bench.lfdem import blocks, mean_error, parse_reference, split_blocks

from conftest import small_scene


def _one_contact(ai, aj, overlap, scaled, kn=1e4, kt=5e3, spring=(0.0, 0.0, 0.0)):
    sep = np.array([[ai + aj - overlap, 0.0, 0.0]])
    r = np.linalg.norm(sep, axis=1)
    rhs, stress, force = np.zeros(12), np.zeros((3, 3)), np.zeros((1, 3))
    sp = np.array([spring], float)
    energy, _, _ = kc.contact_forces(np.array([0]), np.array([1]), sep, r, np.array([ai, aj]), kn, kt, 1.0, 6,
                                     sp, np.zeros(1, np.int8), np.zeros((1, 3)), rhs, stress, force, scaled)
    return force[0], energy


@pytest.mark.parametrize("ai,aj", [(1.0, 1.0), (1.0, 1.4), (1.4, 1.4)])
def test_lfdem_stiffness_is_kn_ro12_overlap(ai, aj):
    """LF_DEM: F_n = kn ro_12^2 x reduced overlap = kn (a_i + a_j)/2 x overlap, F_t = kt ro_12 u."""
    ov, u = 0.01, (0.0, 0.003, 0.0)
    ro12 = (ai + aj) / 2
    f_plain, e_plain = _one_contact(ai, aj, ov, False, spring=u)
    f_lf, e_lf = _one_contact(ai, aj, ov, True, spring=u)
    reduced = ov / ro12
    assert -f_lf[0] == pytest.approx(1e4 * ro12**2 * reduced)  # repulsive: force on i along -x
    assert f_lf[1] == pytest.approx(5e3 * ro12 * u[1])
    assert -f_plain[0] == pytest.approx(1e4 * ov)
    assert e_lf == pytest.approx(ro12 * e_plain)


def test_scene_keys_select_the_conventions():
    ref = load_scene("lfdem-reference")
    c = ref.contacts
    assert (c.kn, c.kt, c.mu, c.stiffness, c.damping, c.relaxation_time) == (1e4, 5e3, 1.0, "lfdem", "dashpot", 1e-3)
    assert ref.lubrication.form == "jeffrey-onishi" and ref.run.preshear == 0 and ref.run.integrator == "midpoint"
    effects = build_effects(ref)
    lub = next(e for e in effects if e.name == "lubrication")
    con = next(e for e in effects if isinstance(e, Contacts))
    assert lub.contacts is con and con.scaled and lub.dashpot == (1e-3, 0.0)
    assert con.kn == 1e4 * STIFFNESS_UNIT
    plain = load_scene("steady-shear").contacts
    assert (plain.stiffness, plain.damping) == ("overlap", "lubrication")


@pytest.mark.parametrize("sets,where", [
    (["physics.contacts.damping=dashpot", "physics.lubrication.present=false"], "physics.contacts.damping"),
    (["physics.contacts.stiffness=reduced"], "physics.contacts.stiffness"),
    (["physics.lubrication.form=exact"], "physics.lubrication.form"),
    (["physics.contacts.relaxation_time=0"], "physics.contacts.relaxation_time"),
])
def test_bad_convention_keys_are_named(sets, where):
    with pytest.raises(SceneError) as exc:
        load_scene("steady-shear", sets)
    assert where in str(exc.value)


def test_dashpot_enters_the_ledger_and_it_closes():
    """N = 60 under LF_DEM's conventions (dashpot at contact): the dashpot dissipates, its power is
    booked apart from the lubrication's, and the ledger closes to REMAINDER_LIMIT."""
    scene = small_scene("lfdem-reference", **{"system.n": 60, "run.preshear": 0.3, "run.strain": 0.1,
                                               "run.sample_every": 0.02, "run.integrator": "euler"})
    res = simulate(scene)
    e = res.summary["energy"]
    p = e["power"]
    assert p > 0 and e["diss_dashpot"] > 1e-4 * p
    assert abs(e["remainder"]) <= REMAINDER_LIMIT * p
    assert e["contact_dissipation"] >= -REMAINDER_LIMIT * p
    assert all("diss_dashpot" in r for r in res.rows)


def test_reference_parsing_and_blocks():
    assert parse_reference("eta=63.1, z=2.61,overlap=0.048") == {"eta": 63.1, "z": 2.61, "overlap": 0.048}
    for bad in ("eta", "eta=x", "visc=3", "z=nan"):
        with pytest.raises(ValueError, match="--reference item"):
            parse_reference(bad)
    rows = [{"strain_xy": 0.1 * (k + 1), "sigma_xy": float(k // 5), "duration": 0.1, "rate_xy": 1.0} for k in range(20)]
    got = blocks(rows, skip=0.5, block=0.5)  # windows 6..20 -> three blocks of five
    assert got == pytest.approx([1.0, 2.0, 3.0])
    m, err = mean_error(got)
    assert m == pytest.approx(2.0) and err == pytest.approx(1 / math.sqrt(3))
    for r in rows:
        r["sigma_xy_hydro_lfdem"] = 2.0 * r["sigma_xy"]
        r["rate_xy"] = 2.0
    assert split_blocks(rows, "sigma_xy_hydro_lfdem", skip=0.5, block=1.0) == pytest.approx([1.0, 2.0, 3.0])


def test_bench_lfdem_cli(tmp_path, capsys):
    """`bench lfdem` end to end on a tiny LF_DEM-format file: the table with the reference beside,
    the short-run flag, LF_DEM's split per block, the dt -> 0 evaluation; a missing file and a bad
    --reference are one-line errors (exit 2)."""
    from shearloop.cli import main

    conf = tmp_path / "n40.dat"
    assert main(["export-config", "lfdem-reference", "--set", "system.n=40", "--set", "run.preshear=0",
                 "--strain", "0", "--out", str(conf), "--quiet"]) == 0
    capsys.readouterr()
    rc = main(["bench", "lfdem", "--init", str(conf), "--strain", "0.02", "--skip", "0", "--block", "0.01",
               "--set", "run.integrator=euler", "--reference", "eta=10,z=1", "--dt-effect"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "SHORT" in out and "eta_r (block mean +- s.e.)" in out and "by velocity source (LF_DEM): hydro" in out
    assert "by velocity source (LF_DEM): dashpot" in out and "LF_DEM's contact (window-end values)" in out
    assert "with dt -> 0 (no implicit spring damping)" in out
    eta_line = next(line for line in out.splitlines() if line.startswith("eta_r"))
    assert "10 (" in eta_line  # the reference and the relative difference beside it
    for argv in (["--init", str(tmp_path / "none.dat")], ["--init", str(conf), "--reference", "eta=abc"]):
        assert main(["bench", "lfdem", "--strain", "0.02", "--skip", "0", "--block", "0.01", *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("shearloop: error: bench lfdem:")

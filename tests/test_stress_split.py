"""LF_DEM's stress split by velocity source (:mod:`sim_server.stress_split`) against an independent
numpy evaluation of LF_DEM's definition, on the real engine at scene ``lfdem-reference``'s values.

The reference is written from LF_DEM's ``Stress.cpp`` / ``System::declareForceComponents``: touching
pairs (h <= 0) carry no lubrication, only the contact dashpot (a contact force); the open pairs'
lubrication stresslet at the velocity the strain drives (``R^-1 R_FE:E``) plus the solvent is
``hydro``; at the velocity the touching pairs' affine resistance drives it is ``dashpot``; the rest is
``contact``. Resistances, affine forces and stresslets come from the test's own Jeffrey-Onishi
(``test_lubrication_jo``), the solves are dense numpy; only the touching pair's resistance follows
shearloop's dashpot (JO's X family with ``1/delta -> 4 kn tau``, or unchanged under the paper's rule).
"""
from __future__ import annotations

import numpy as np
import pytest

from sim_server.simulation import build_engine, run_windows
from sim_server.stress_split import split_by_velocity_source

from conftest import small_scene, two_sphere_system
from test_lubrication_jo import _strain, jo_affine_force, jo_resistance, jo_scalars, jo_stresslet

BOX = 20.0
RADII = np.array([1.0, 1.4, 1.0])
GAPS = {(0, 1): -0.01, (1, 2): 0.05}  # a touching pair (with a spring) and an open one


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _three_spheres():
    """Sphere 0 touches 1, 1 and 2 are 0.05 apart (units of the mean radius), 0 and 2 far apart."""
    d01, d12 = _unit([1.0, 0.8, 0.3]), _unit([-0.2, 1.0, 0.5])
    p0 = np.full(3, BOX / 2) - 2.0
    p1 = p0 + (RADII[0] + RADII[1]) * (1 + GAPS[0, 1] / 2) * d01
    p2 = p1 + (RADII[1] + RADII[2]) * (1 + GAPS[1, 2] / 2) * d12
    return np.array([p0, p1, p2]), {(0, 1): d01, (1, 2): d12}


def _dev(s):
    return s - np.trace(s) / 3 * np.eye(3)


def lfdem_split_np(pos, radii, normals, gaps, e, drag_weight, contact_x):
    """LF_DEM's particle ``(hydro, dashpot)`` (3, 3), summed stresslets (not per volume), dense.

    ``contact_x`` the dashpot's normal resistance ``4 kn tau`` (None: the paper's rule, JO's 1/delta)."""
    n = len(radii)
    r = np.zeros((6 * n, 6 * n))
    for k, a in enumerate(radii):
        r[6 * k:6 * k + 3, 6 * k:6 * k + 3] = 6 * np.pi * drag_weight * a * np.eye(3)
        r[6 * k + 3:6 * k + 6, 6 * k + 3:6 * k + 6] = 8 * np.pi * drag_weight * a**3 * np.eye(3)
    f_h, f_d = np.zeros(6 * n), np.zeros(6 * n)
    scalars = {}
    for (i, j), h in gaps.items():
        c = jo_scalars(radii[i], radii[j], max(h, 0.0))
        if h <= 0 and contact_x is not None:
            c = {key: (v * contact_x * 1e-3 if key[0] in ("XA", "XG", "XM") else v) for key, v in c.items()}
        scalars[i, j] = c
        idx = np.r_[6 * i:6 * i + 6, 6 * j:6 * j + 6]
        r[np.ix_(idx, idx)] += jo_resistance(normals[i, j], c)
        (f_h if h > 0 else f_d)[idx] += jo_affine_force(normals[i, j], c, e)
    v_h = np.linalg.solve(r, f_h).reshape(n, 6)
    v_d = np.linalg.solve(r, f_d).reshape(n, 6)
    hydro, dashpot = np.zeros((3, 3)), np.zeros((3, 3))
    for (i, j), h in gaps.items():
        if h > 0:
            hydro = hydro + jo_stresslet(normals[i, j], scalars[i, j], v_h[[i, j]], e)
            dashpot = dashpot + jo_stresslet(normals[i, j], scalars[i, j], v_d[[i, j]], np.zeros((3, 3)))
    return hydro, dashpot


@pytest.mark.parametrize("damping", ["dashpot", "lubrication"])
def test_split_equals_lfdem_definition_and_sums_to_total(damping):
    """Three spheres (one touching pair with its spring, one open pair): hydro and dashpot equal the
    independent evaluation, the three parts sum to the total stress (solvent included), and the
    touching pair is in neither hydro nor dashpot under either contact-damping rule."""
    scene = small_scene("lfdem-reference", **{"physics.contacts.damping": damping})
    pos, normals = _three_spheres()
    eng = build_engine(scene, pos, RADII, np.full(3, BOX))
    sp = split_by_velocity_source(eng)
    vol = BOX**3
    e = _strain((1.0, 0.0))
    cc = scene.contacts
    cx = 4 * cc.kn * cc.relaxation_time if damping == "dashpot" else None
    hydro_np, dashpot_np = lfdem_split_np(pos, RADII, normals, GAPS, e, scene.stokes_drag.weight, cx)
    scale = np.abs(hydro_np).max() / vol
    np.testing.assert_allclose(_dev(sp.hydro), _dev(hydro_np / vol + 2 * e), rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(_dev(sp.dashpot), _dev(dashpot_np) / vol, rtol=0, atol=1e-9 * scale)
    assert abs(sp.dashpot[0, 1]) > 0.01 * abs(sp.hydro[0, 1] - 1.0)  # the touching pair drives the open one
    assert eng.effect("contacts").n_contacts == 1 and abs(sp.contact[0, 1]) > abs(sp.dashpot[0, 1])
    # the sum is the total, from an independent evaluation of the same state
    ev = eng.evaluate(eng.pos, eng.strain_xy, eng.strain_zy, eng.time, eng._dt_next)
    total = ev.stress_hydro + ev.stress_contact + 2 * e
    np.testing.assert_allclose(sp.hydro + sp.dashpot + sp.contact, total, rtol=0, atol=1e-10 * np.abs(total).max())


def test_open_pair_alone_is_all_hydro():
    """Two spheres 0.02 apart: no contact, so dashpot and contact vanish and hydro is the whole
    stress: the solvent plus JO's pair stresslet at the solved velocities."""
    scene = small_scene("lfdem-reference")
    pos, radii, box = two_sphere_system(1.0, 1.4, 0.02, direction=(1.0, 1.0, 0.2), box=BOX)
    eng = build_engine(scene, pos, radii, box)
    sp = split_by_velocity_source(eng)
    e = _strain((1.0, 0.0))
    hydro_np, dashpot_np = lfdem_split_np(pos, radii, {(0, 1): _unit([1.0, 1.0, 0.2])}, {(0, 1): 0.02}, e,
                                          scene.stokes_drag.weight, 40.0)
    vol = BOX**3
    assert not dashpot_np.any() and np.abs(sp.dashpot).max() == 0.0
    np.testing.assert_allclose(sp.contact, 0.0, atol=1e-12 * np.abs(sp.hydro).max())
    np.testing.assert_allclose(_dev(sp.hydro), _dev(hydro_np / vol + 2 * e), rtol=1e-9)
    assert sp.hydro[0, 1] > 1.0  # the pair adds to the solvent


def test_split_in_a_run_keeps_the_trajectory_and_sums():
    """N = 60 under LF_DEM's conventions: taking the split at every window end leaves the run
    unchanged, the three columns are finite and, on the final state, sum to the total."""
    base = {"system.n": 60, "run.preshear": 0.0, "run.integrator": "euler"}
    scene = small_scene("lfdem-reference", **base)
    a, b = build_engine(scene), build_engine(scene)
    rows_a = run_windows(a, 0.25, 0.05, split=True)
    rows_b = run_windows(b, 0.25, 0.05, split=False)
    np.testing.assert_allclose([r["sigma_xy"] for r in rows_a], [r["sigma_xy"] for r in rows_b], rtol=1e-7)
    assert a.effect("contacts").n_contacts > 0
    keys = ("sigma_xy_hydro_lfdem", "sigma_xy_dashpot_lfdem", "sigma_xy_contact_lfdem")
    assert all(np.isfinite(r[k]) for r in rows_a for k in keys)
    assert all(np.isnan(r[k]) for r in rows_b for k in keys)
    sp = split_by_velocity_source(a)
    ev = a.evaluate(a.pos, a.strain_xy, a.strain_zy, a.time, a._dt_next)
    total = ev.stress_hydro[0, 1] + ev.stress_contact[0, 1] + ev.rate_xy
    assert sp.hydro[0, 1] + sp.dashpot[0, 1] + sp.contact[0, 1] == pytest.approx(total, rel=1e-9)
    assert sp.contact[0, 1] > 0 and sp.hydro[0, 1] > 1.0

"""Whole-engine physics: Lees-Edwards invariance, force balance, energy balance, rate independence,
determinism, and stress signs. Small systems, real engine."""
from __future__ import annotations

import numpy as np
import pytest

from sim_server.geometry import le_shift
from sim_server.simulation import build_engine, simulate

from conftest import small_scene

TINY = {"system.n": 40, "system.phi": 0.45, "run.preshear": 0.0}


def _two_particle_engine(make_engine, pos, radii, box, **sets):
    return make_engine("steady-shear", positions=pos, radii=radii, box=box, **sets)


@pytest.mark.parametrize("strains", [(0.31, 0.0), (0.0, 0.27), (0.45, -0.6)])
def test_pair_across_lees_edwards_boundary_feels_the_same(make_engine, strains):
    """A pair straddling the y boundary gets the same velocities and stress as inside the box."""
    box = np.array([14.0, 14.0, 14.0])
    radii = np.array([1.0, 1.4])
    s = np.array([0.5, 2.2, -0.7])
    s *= 2.395 / np.linalg.norm(s)  # overlapping by 0.005
    inside = np.array([[5.0, 5.0, 5.0], [5.0, 5.0, 5.0] + s])
    shift = le_shift(box, *strains)
    x_i = np.array([3.0, 13.2, 9.0])
    x_j = x_i + s - np.array([shift[0], box[1], shift[1]])  # image below the top boundary
    straddle = np.array([x_i, x_j])
    results = []
    for pos in (inside, straddle):
        eng = _two_particle_engine(make_engine, pos, radii, box, **{"protocol.name": "SO", "protocol.omega": 1.0})
        eng.strain_xy, eng.strain_zy = strains
        eng.time = 0.7
        eng._update_pairs()
        assert eng.pairs.pi.size == 1
        ev = eng.evaluate(eng.pos, eng.strain_xy, eng.strain_zy, eng.time)
        results.append(ev)
    a, b = results
    assert abs(a.rate_zy) > 0.1  # the cross flow is really on
    np.testing.assert_allclose(a.vel, b.vel, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(a.stress_hydro, b.stress_hydro, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(a.stress_contact, b.stress_contact, rtol=1e-9, atol=1e-12)
    assert a.contacts == 1 and np.abs(a.stress_contact).max() > 0


def test_forces_sum_to_zero_and_matrix_spd(make_engine):
    from sim_server.kernels.blocks import to_dense_np

    eng = make_engine(**{**TINY, "system.n": 30})
    for _ in range(3):
        eng.step()
    f = eng.frame
    eng.evaluate(eng.pos, eng.strain_xy, eng.strain_zy, eng.time)
    rhs = f.rhs.reshape(eng.n, eng.dof)
    assert np.abs(rhs[:, :3].sum(axis=0)).max() < 1e-9 * np.abs(rhs).max()
    a = to_dense_np(f.diag, f.off, f.pi, f.pj)
    np.testing.assert_allclose(a, a.T, atol=1e-9 * np.abs(a).max())
    assert np.linalg.eigvalsh(a).min() > 0


def test_energy_balance_over_a_steady_stretch(make_engine):
    """Power input by the flow = lubrication + drag + sliding dissipation + the numerical terms of
    the contact springs + change of spring energy, and the numerical terms stay small when disp_max
    resolves the contacts (here 2.5e-4 with kn = 1e5: the sliding springs then overshoot the Coulomb
    cone by little). With Euler the bookkeeping is exact up to the solver tolerance and round-off.
    """
    eng = make_engine(**{"system.n": 60, "system.phi": 0.5, "run.disp_max": 2.5e-4, "physics.contacts.kn": 1e5})
    for _ in range(1600):  # leave the start-up transient
        eng.step()
    power = dissipated = numerical = slid = 0.0
    dt, ev, _ = eng.step()
    e0 = ev.elastic
    for _ in range(6000):
        power += (ev.stress_hydro[0, 1] + ev.stress_contact[0, 1]) * ev.rate_xy * dt
        dissipated += (ev.diss_lub + ev.diss_drag) * dt
        numerical += ev.diss_contact * dt
        dt, ev, s = eng.step()
        slid += s / eng.volume
    balance = dissipated + numerical + slid + (ev.elastic - e0)
    assert slid > 0.02 * power  # frictional sliding really happens in this stretch
    assert abs(numerical) < 0.05 * power
    assert balance == pytest.approx(power, rel=0.01)


def test_energy_balance_midpoint_closes_better(make_engine):
    eng = make_engine(**{"system.n": 60, "system.phi": 0.5, "run.integrator": "midpoint",
                         "physics.contacts.mu": 0.0})
    for _ in range(200):
        eng.step()
    power = dissipated = 0.0
    dt, ev, _ = eng.step()
    e0 = ev.elastic
    for _ in range(800):
        power += (ev.stress_hydro[0, 1] + ev.stress_contact[0, 1]) * ev.rate_xy * dt
        dissipated += (ev.diss_lub + ev.diss_drag + ev.diss_contact) * dt
        dt, ev, _ = eng.step()
    assert dissipated + (ev.elastic - e0) == pytest.approx(power, rel=0.005)


def test_stress_signs_in_steady_shear():
    """Presheared steady shear: sigma_xy above the solvent's, and a positive particle pressure
    (from an isotropic start the hydrodynamic pressure is ~0 and needs strain to build up)."""
    res = simulate(small_scene(**{**TINY, "system.n": 60, "run.preshear": 0.3, "run.strain": 0.2,
                                  "run.sample_every": 0.05}))
    for row in res.rows:
        assert row["sigma_xy"] > 1.0  # more than the solvent alone
        assert row["sigma_xy_hydro"] > 0
        assert row["eta_r"] == pytest.approx(row["sigma_xy"] / row["rate_xy"])
    assert np.mean([row["pressure"] for row in res.rows]) > 0


def test_rate_independence_with_stiff_contacts():
    """Hard-sphere limit: mean eta_r at rate 1 and at rate 0.1 agree within their block errors.

    kn is fixed in absolute units, so at rate 0.1 the contacts are ten times stiffer relative to
    the flow; with overlaps small at both rates the viscosity must not change. Before the springs
    were made semi-implicit this failed by a factor 2.5 (explicit springs chattered at rate 0.1).
    """
    base = {"system.n": 100, "system.phi": 0.45, "run.preshear": 0.3, "run.strain": 1.5,
            "run.sample_every": 0.05, "physics.contacts.kn": 1e4, "physics.contacts.kt": 5e3}
    results = [simulate(small_scene(**base, **{"protocol.rate": rate})).summary for rate in (1.0, 0.1)]
    fast, slow = results
    assert fast["eta_r_mean"] > 10 and slow["eta_r_mean"] > 10
    assert fast["max_overlap"] < 0.03
    sem = np.hypot(fast["eta_r_sem"], slow["eta_r_sem"])
    assert np.isfinite(sem) and sem < 0.2 * fast["eta_r_mean"]  # the comparison has teeth
    assert abs(fast["eta_r_mean"] - slow["eta_r_mean"]) < 3 * sem


def test_determinism_bit_for_bit():
    sets = {**TINY, "run.strain": 0.05, "run.sample_every": 0.01}
    a = simulate(small_scene(**sets)).rows
    b = simulate(small_scene(**sets)).rows
    assert len(a) == len(b) > 0
    for ra, rb in zip(a, b):
        for k in ra:
            assert (ra[k] == rb[k]) or (np.isnan(ra[k]) and np.isnan(rb[k])), k


def test_absent_effects_cost_nothing(make_engine):
    """No lubrication: no off-diagonal blocks and no iterative solve; no friction: no springs;
    no rotation: 3 unknowns per particle."""
    eng = make_engine(**{**TINY, "physics.lubrication": "false"})
    dt, ev, _ = eng.step()
    assert eng.lub is None and eng.frame.off is None and ev.iterations == 0
    eng = make_engine(**{**TINY, "physics.contacts.mu": 0.0})
    eng.step()
    assert not eng.contacts.frictional and eng.contacts.spring.size == 0
    eng = make_engine(**{**TINY, "physics.rotation": "false"})
    dt, ev, _ = eng.step()
    assert eng.dof == 3 and ev.vel.shape == (40, 3)

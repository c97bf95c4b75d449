"""Whole-engine physics: Lees-Edwards invariance, force balance, energy balance, rate independence,
determinism, and stress signs. Small systems, real engine."""
from __future__ import annotations

import numpy as np
import pytest

from sim_server.geometry import le_shift
from sim_server.simulation import simulate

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


def _ledger(eng, warm: int, steps: int) -> dict[str, float]:
    """Energies (per volume) over ``steps`` steps after ``warm`` steps: power put into the particles,
    lubrication + drag, sliding, the implicit springs' numerical damping, spring-energy change."""
    for _ in range(warm):
        eng.step()
    out = dict(power=0.0, viscous=0.0, sliding=0.0, numerical=0.0)
    dt, ev, _ = eng.step()
    e0 = ev.elastic
    for _ in range(steps):
        out["power"] += ((ev.stress_hydro[0, 1] + ev.stress_contact[0, 1]) * ev.rate_xy
                         + (ev.stress_hydro[2, 1] + ev.stress_contact[2, 1]) * ev.rate_zy) * dt
        out["viscous"] += (ev.diss_lub + ev.diss_drag) * dt
        out["numerical"] += ev.diss_contact * dt
        dt, ev, slid = eng.step()
        out["sliding"] += slid / eng.volume
    out["elastic"] = ev.elastic - e0
    return out


def test_energy_balance_over_a_steady_stretch(make_engine):
    """At the shipped contact settings (kn = 1e7, disp_max = 1e-3): power input by the flow =
    lubrication + drag + sliding dissipation + the implicit springs' numerical damping + change of
    spring energy. With Euler the bookkeeping is exact up to the solver tolerance and the geometry's
    curvature over a step; the numerical damping is small and positive, the sliding real."""
    e = _ledger(make_engine(**{"system.n": 60, "system.phi": 0.5}), warm=400, steps=1500)
    assert e["sliding"] > 0.01 * e["power"]  # frictional sliding really happens in this stretch
    assert 0 <= e["numerical"] < 0.05 * e["power"]
    balance = e["viscous"] + e["numerical"] + e["sliding"] + e["elastic"]
    assert balance == pytest.approx(e["power"], rel=0.005)


def test_energy_balance_midpoint_with_friction(make_engine):
    """The midpoint scheme's ledger with friction closes to the ledger's 2 % with the active set
    run to the end (friction_tolerance 0), at kn = 1e6, not the steady-shear scene's 1e7: midpoint
    is shipped only in ``lfdem-reference`` (kn = 1e4), and at kn = 1e7 it creates 5.5 % of P
    (measured on this system; 0.95 % at 1e6). That is the scheme's, not the books': the springs
    held through both stages miss only k dt^2 (v0 + v1)^2 / 8 (computed: under 0.02 % of P at
    either kn); the rest comes from pairs with a spring in one stage only (contacts that form, or
    stick, within the step), where the trapezoid averages a spring with none. The run summary warns
    when the remainder passes 2 %. Euler, the shipped integrator, closes to 0.05 % at the shipped
    kn (test above)."""
    e = _ledger(make_engine(**{"system.n": 60, "system.phi": 0.5, "run.integrator": "midpoint",
                               "run.friction_tolerance": 0.0, "physics.contacts.kn": 1e6}), warm=200, steps=500)
    assert e["sliding"] > 0.01 * e["power"]
    balance = e["viscous"] + e["numerical"] + e["sliding"] + e["elastic"]
    assert balance == pytest.approx(e["power"], rel=0.02)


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


def test_determinism_bit_for_bit():
    sets = {**TINY, "run.strain": 0.05, "run.sample_every": 0.01}
    a = simulate(small_scene(**sets)).rows
    b = simulate(small_scene(**sets)).rows
    assert len(a) == len(b) > 0
    for ra, rb in zip(a, b):
        for k in ra:
            assert (ra[k] == rb[k]) or (np.isnan(ra[k]) and np.isnan(rb[k])), k


def test_absent_effects_cost_nothing(make_engine):
    """No lubrication and no contacts: no pair list, no off-diagonal blocks, no solve; no
    lubrication: the pair list reaches contacts only and only touching pairs are coupled; no
    friction: no tangential springs; no rotation: 3 unknowns per particle."""
    eng = make_engine(**{**TINY, "physics.lubrication": "false", "physics.contacts": "false"})
    dt, ev, _ = eng.step()
    assert eng.pairs is None and eng.frame.off is None and ev.iterations == 0 and not eng.implicit
    eng = make_engine(**{**TINY, "physics.lubrication": "false"})
    dt, ev, _ = eng.step()
    touching = eng.frame.gap < 0
    assert eng.pairs.reach == 1.0 and np.array_equal(eng.frame.coupled.astype(bool), touching)
    eng = make_engine(**{**TINY, "physics.contacts.mu": 0.0})
    eng.step()
    assert not eng.effect("contacts").frictional and eng.effect("friction") is None
    eng = make_engine(**{**TINY, "physics.rotation": "false"})
    dt, ev, _ = eng.step()
    assert eng.dof == 3 and ev.vel.shape == (40, 3)

"""Hard cases that must stay numerically stable: no NaN, finite stress, small overlaps."""
from __future__ import annotations

import numpy as np
import pytest

from sim_server.ledger import NUMERICAL_LIMIT, REMAINDER_LIMIT
from sim_server.packing import random_packing
from sim_server.simulation import build_engine, simulate

from conftest import small_scene, two_sphere_system

FIELDS = ("sigma_xy", "sigma_zy", "pressure", "eta_r", "dt", "max_overlap")


def _assert_stable(rows, overlap_limit):
    assert rows, "no samples"
    for row in rows:
        for k in FIELDS:
            if k == "eta_r" and abs(row["rate_xy"]) < 1e-12:
                continue
            assert np.isfinite(row[k]), (k, row)
        assert row["dt"] > 0
        assert row["max_overlap"] < overlap_limit, row["max_overlap"]


@pytest.mark.slow
def test_phi_062_steady_shear():
    """The densest state asked for, sheared from rest at the shipped contact settings (kn = 1e6,
    disp_max = 1e-3): finite everywhere, a dense frictional paste, and the ledger closes.

    Overlap band 7 % of a, not the 5 % asked for, because no contact stiffness gives 5 %: phi = 0.62
    is above the frictional jamming point (~0.58), so the packing is an elastic solid that the
    imposed strain compresses; its overlaps follow the strain, not 1/kn. Measured on this test's
    run (samples every 0.01 strain, ``physics.contacts.kn`` set to 1e6 and 1e7): the largest overlap
    grows by ~0.55 % of a per 0.01 strain, 0.43 / 2.78 / 5.90 % at strain 0.01 / 0.06 / 0.1 with
    kn = 1e6 and 0.49 / 2.99 / 5.48 % with kn = 1e7, while eta_r (the stress) grows linearly and is
    10x larger at kn = 1e7 (27 600 against 258 000 at strain 0.1): the elastic signature. 5 % is
    crossed near strain 0.085 at either stiffness. The value at strain 0.1 also depends on the
    trajectory, which parts at the solver tolerance's level: 5.13 / 6.48 / 4.55 % with block-Jacobi
    PCG at tol 1e-6 / 1e-7 / 1e-8, 5.90 / 5.50 / 5.27 % with D-ILU PCG."""
    res = simulate(small_scene(**{"system.n": 150, "system.phi": 0.62, "run.preshear": 0.0, "run.strain": 0.1,
                                  "run.sample_every": 0.01}))
    _assert_stable(res.rows, 0.07)
    eta = [r["eta_r"] for r in res.rows]
    assert eta[-1] > 50  # far above the solvent
    assert eta[-1] > 5 * eta[1]  # a jammed solid: the stress grows with the strain (elastic loading)
    assert res.summary["energy_warning"] is None


def test_initially_overlapping_state_relaxes():
    """Start from a packing compressed by 2 % (overlaps ~6 % of a): stiff contacts push them apart
    without blowing up, while sheared."""
    pk = random_packing(50, 0.5, seed=3)
    box = pk.box * 0.98
    pos = pk.positions * 0.98
    scene = small_scene(**{"system.n": 50, "run.preshear": 0.0, "run.strain": 0.05, "run.sample_every": 0.005,
                           "physics.contacts.kn": 1e5, "physics.contacts.kt": 5e4})
    eng = build_engine(scene, pos, pk.radii, box)
    res = simulate(scene, engine=eng)
    first, last = res.rows[0]["max_overlap"], res.rows[-1]["max_overlap"]
    assert first > 0.03  # really overlapping at the start
    _assert_stable(res.rows, 0.2)
    assert last < 0.8 * first  # relaxing, not growing (a compressed network unjams by rearranging)


@pytest.mark.parametrize("mu", [0.0, 1.0])
def test_so_at_reduced_frequency_50(mu):
    """SO at phi = 0.56 and reduced frequency 50, shipped contact settings: finite, overlaps < 5 % of a.

    The cross strain is Euler's left sum of its rate gamma0 w cos(w t), so it may exceed gamma0 by
    up to w dt / 2 of it, with dt <= disp_max / (gamma0 w) the step cap: 5 % here (measured: 1.5 % with
    kn = 1e7, where the old 1 % band failed)."""
    scene = small_scene("so", **{"system.n": 60, "system.phi": 0.56, "protocol.omega": 50.0,
                                 "run.preshear": 0.0, "run.strain": 0.01, "run.sample_every": 0.002,
                                 "physics.contacts.mu": mu})
    res = simulate(scene)
    _assert_stable(res.rows, 0.05)
    # the cross shear really oscillates fast: about 8 cycles over 0.01 strain
    zy = np.array([r["strain_zy"] for r in res.rows])
    assert np.abs(zy).max() <= scene.protocol.params["gamma0"] + 0.5 * scene.run.disp_max  # (w dt / 2) gamma0
    assert np.abs([r["rate_zy"] for r in res.rows]).max() > 0.1


@pytest.mark.parametrize("mu", [0.0, 1.0])
def test_dense_shear_with_and_without_friction(mu):
    res = simulate(small_scene(**{"system.n": 50, "system.phi": 0.56, "run.preshear": 0.0, "run.strain": 0.05,
                                  "run.sample_every": 0.01, "physics.contacts.mu": mu}))
    _assert_stable(res.rows, 0.05)
    if mu == 0.0:
        assert all(r["sliding_fraction"] == 0 for r in res.rows)


def test_two_particles_driven_to_minimum_gap(make_engine):
    """Two spheres on the compressional axis of shear flow, starting below the regularisation gap:
    they are squeezed, stay finite, never overlap much, and the lubrication stress stays bounded."""
    pos, radii, box = two_sphere_system(1.0, 1.4, 1e-5, direction=(1.0, -1.0, 0.0), box=20.0)
    eng = make_engine(positions=pos, radii=radii, box=box,
                      **{"run.preshear": 0.0, "physics.contacts.kn": 1e4, "physics.contacts.kt": 5e3})
    gaps = []
    for _ in range(3000):
        dt, ev, _ = eng.step()
        assert np.isfinite(ev.vel).all() and np.isfinite(ev.stress_hydro).all() and dt > 0
        gaps.append(float(eng.frame.gap[0]))
    gaps = np.array(gaps)
    assert gaps.min() > -0.01  # at most 0.6 % overlap of the pair
    assert gaps.min() < 1e-3  # really driven to (or into) the minimum gap
    assert eng.strain_xy > 0.1


@pytest.mark.slow
def test_integrator_damping_is_flagged_and_shrinks_with_the_step():
    """The springs' backward-Euler damping, k (v dt)^2 / 2 a step, is O(dt) per unit time: on a
    jammed packing (phi = 0.62, shipped contacts) fifteen times the shipped step lets it pass 5 %
    of the power put in (6.1 % measured; ten times gave 6.4 % with trial solves at 1e-3 and 4.6 %
    at 1e-2, whose path differs, with the ledger's remainder then at 3.5 %; six times 6.3 % while
    the active set stopped at 2 % of its contacts switching), and the run summary says so; the
    shipped step, from the same packing, keeps it near a sixth of that and under the limit (1.0 %;
    less than first order at the coarse end, where the speed limit shortens the steps). (The coarse
    step is the point here: at the shipped step no short run reaches the limit.)"""
    coarse = 1.5e-2
    runs = {d: simulate(small_scene(**{"system.n": 60, "system.phi": 0.62, "run.preshear": 0.0, "run.strain": 0.1,
                                       "run.sample_every": 0.01, "run.disp_max": d}))
            for d in (coarse, 1e-3)}
    share = {d: r.summary["energy"]["diss_numerical"] / r.summary["energy"]["power"] for d, r in runs.items()}
    assert share[coarse] > NUMERICAL_LIMIT > share[1e-3] > 0
    assert 2.0 < share[coarse] / share[1e-3] < 18.0  # grows with the step (15x; 6.3 measured)
    warning = runs[coarse].summary["energy_warning"]
    assert warning.startswith(f"integrator damping: {share[coarse]:.1%} of the power") and "run.disp_max" in warning
    assert runs[1e-3].summary["energy_warning"] is None
    for r in runs.values():
        assert abs(r.summary["energy"]["remainder"]) <= REMAINDER_LIMIT * r.summary["energy"]["power"]  # still closes

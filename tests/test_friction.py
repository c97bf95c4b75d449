"""Frictional contacts at the settings the built-in scenes ship (kn = 1e7, kt = kn / 2, mu = 1,
disp_max = 1e-3): passivity and the energy ledger, rate independence, time-step convergence.

Systems are small (N = 60 at phi = 0.50, N = 100 at phi = 0.56: N = 60 sits at its finite-size
jamming point there, where single short runs scatter by several times) and runs are short, so the
bands are those of short runs; each test says what its band is made of.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim_server.ledger import NUMERICAL_LIMIT, REMAINDER_LIMIT
from sim_server.simulation import simulate

from conftest import small_scene

N_FOR_PHI = {0.50: 60, 0.56: 100}


def _run(base: str, phi: float, strain: float, preshear: float, **sets):
    scene = small_scene(base, **{"system.n": N_FOR_PHI[phi], "system.phi": phi, "run.preshear": preshear,
                                 "run.strain": strain, "run.sample_every": 0.01, **sets})
    assert scene.contacts.kn == 1e7 and scene.contacts.mu == 1.0  # the shipped contacts
    assert scene.run.disp_max == float(sets.get("run.disp_max", 1e-3))
    return simulate(scene)


def test_contact_only_springs_are_implicit_and_passive():
    """Without lubrication the springs still join a solve (backward Euler): the shipped
    ``contact-only`` scene (kn = 1e5) steps by disp_max, not by the springs' explicit stability limit
    ~1/kn, and its ledger closes. Explicit springs at half their stability limit made the drag
    dissipate 13x the power input here (remainder -9 P, 46x more steps)."""
    scene = small_scene("contact-only", **{"system.n": 40, "run.preshear": 0.02, "run.strain": 0.06,
                                           "run.sample_every": 0.01})
    assert scene.contacts.kn == 1e5 and scene.lubrication is None
    res = simulate(scene)
    e = res.summary["energy"]
    p = e["power"]
    assert p > 0 and e["diss_lub"] == 0.0
    assert abs(e["remainder"]) <= REMAINDER_LIMIT * p
    assert e["contact_dissipation"] >= -REMAINDER_LIMIT * p
    assert all(r["diss_sliding"] >= 0 for r in res.rows)
    dt_explicit = 0.5 / scene.contacts.kn  # zeta / (2 k) in engine units
    assert res.summary["steps_per_strain"] < 0.05 / dt_explicit


@pytest.mark.slow
@pytest.mark.parametrize("base,phi", [("steady-shear", 0.50), ("steady-shear", 0.56), ("so", 0.50), ("so", 0.56)])
def test_contacts_are_passive_and_the_ledger_closes(base, phi):
    """Over a sheared stretch the contacts only store or dissipate (power in >= lubrication + drag +
    spring-energy change, to 2 %), and the ledger P = D_lub + D_drag + D_sliding + D_numerical +
    dE/dt closes to 2 % of P. Before the stick/slip active set, the contacts at these settings
    created about five times the power put in, booked as negative numerical dissipation."""
    res = _run(base, phi, strain=0.1, preshear=0.05)
    e = res.summary["energy"]
    p = e["power"]
    assert p > 0
    assert e["diss_sliding"] > 0.005 * p  # friction really slides in this stretch
    assert e["contact_dissipation"] >= -REMAINDER_LIMIT * p
    assert abs(e["remainder"]) <= REMAINDER_LIMIT * p
    assert 0 <= e["diss_numerical"] <= NUMERICAL_LIMIT * p
    assert res.summary["energy_warning"] is None


@pytest.mark.slow
@pytest.mark.parametrize("base", ["steady-shear", "so"])
def test_rate_independence_at_shipped_settings(base):
    """Hard-sphere limit: steady shear (and SO) at rate 1 and 0.1 from the same packing give the same
    eta_r within 10 % plus the combined block error, and friction slides at both rates. kn is fixed in
    absolute units, so at rate 0.1 the contacts are ten times stiffer relative to the flow. SO's
    omega is the reduced frequency (angular frequency x gamma0 / rate), so scaling the rate scales
    the oscillation's frequency with it. At phi = 0.50 only: at 0.56, N = 100 (N = 60 jams outright) jams
    intermittently, and 1-2 strain per case (3-13 min) left block errors of 16-70 % on three packings
    (docs/friction.md).

    The sliding fraction is not asserted equal: it is not rate independent at kn = 1e7. Over seeds
    1-4 of these runs it fell at rate 0.1 in all eight cases, by 13-37 % for SO and 0.3-34 % for SS;
    the 30 % band this test once had held at seed 1 and failed three of the six others. Stiffer
    contacts (kn = 1e8) lower it too (docs/friction.md; docs/performance.md, *The step
    rule without a |Omega|*). The eta_r band held in all eight."""
    runs = [_run(base, 0.50, strain=0.3, preshear=0.2, **{"protocol.rate": rate}) for rate in (1.0, 0.1)]
    fast, slow = (r.summary for r in runs)
    sem = math.hypot(fast["eta_r_sem"], slow["eta_r_sem"])
    assert np.isfinite(sem) and sem < 0.2 * fast["eta_r_mean"]  # the comparison has teeth
    assert abs(fast["eta_r_mean"] - slow["eta_r_mean"]) <= 0.1 * fast["eta_r_mean"] + 2 * sem
    sliding = [np.mean([row["sliding_fraction"] for row in r.rows[len(r.rows) // 2:]]) for r in runs]
    assert min(sliding) > 0.03  # friction slides at both rates: the comparison is of frictional flows


@pytest.mark.slow
def test_time_step_convergence():
    """disp_max = 1e-3 (shipped) and 2.5e-4 give the same eta_r and sliding fraction from the same
    packing over the same strain: the contact dynamics do not depend on the step beyond the
    integrator's own error. Band: 10 % plus twice the combined block error. At phi = 0.50: at 0.56
    (N = 100, where N = 60 jams) the fine run needs 1-2e5 steps per unit strain, and 1-2 strain per
    case left block errors of 16-70 % on three packings (docs/friction.md).
    Sliding fractions within 30 %: over seeds 1-4 they differed by 15, 7, 28 and 22 % (docs/performance.md,
    *The step rule without a |Omega|*)."""
    runs = [_run("steady-shear", 0.50, strain=0.3, preshear=0.2, **{"run.disp_max": d}) for d in (1e-3, 2.5e-4)]
    coarse, fine = (r.summary for r in runs)
    sem = math.hypot(coarse["eta_r_sem"], fine["eta_r_sem"])
    assert np.isfinite(sem) and sem < 0.2 * fine["eta_r_mean"]
    assert abs(coarse["eta_r_mean"] - fine["eta_r_mean"]) <= 0.1 * fine["eta_r_mean"] + 2 * sem
    sliding = [np.mean([row["sliding_fraction"] for row in r.rows[len(r.rows) // 2:]]) for r in runs]
    assert sliding[0] > 0.03 and abs(sliding[0] - sliding[1]) < 0.3 * max(sliding)


def test_automatic_stiffness_reaches_its_target_and_is_reported():
    """kn = "auto": the preshear rescales kn until the largest overlap is about the target, freezes
    it, and the summary reports the chosen value."""
    scene = small_scene(**{"system.n": 60, "system.phi": 0.5, "physics.contacts.kn": "auto",
                           "physics.contacts.target_overlap": 0.02, "run.preshear": 0.3, "run.strain": 0.1,
                           "run.sample_every": 0.01})
    res = simulate(scene)
    s = res.summary
    assert s["kn_auto"] and 1e3 < s["kn"] < 1e6
    assert 0.005 < s["max_overlap"] < 0.05  # about the target (the largest of a noisy maximum)
    assert s["kn"] != pytest.approx(1e5)  # it moved from where it started


@pytest.mark.parametrize("sets,problem", [
    ({"physics.contacts.kn": "auto", "physics.contacts.kt": 1e4}, "kt follows kn / 2"),
    ({"physics.contacts.kn": "auto", "run.preshear": 0.0}, "needs run.preshear > 0"),
    ({"physics.contacts.kn": "soft"}, "physics.contacts.kn"),
])
def test_automatic_stiffness_is_checked_at_the_scene_edge(sets, problem):
    from sim_server.scene import SceneError

    with pytest.raises(SceneError, match=problem):
        small_scene(**sets)


def test_server_plant_and_simulate_take_the_same_preshear_steps():
    """One run driver: the server's engine plant and ``simulate`` preshear the same packing through
    :func:`sim_server.simulation.preshear`, step for step (bit-identical state afterwards)."""
    from sim_server.plant import EnginePlant
    from sim_server.simulation import build_engine, preshear

    scene = small_scene("extruder", **{"system.n": 24, "run.preshear": 0.05})
    plant = EnginePlant(scene)
    ref = build_engine(scene)
    preshear(ref, scene)
    assert plant.engine.steps == ref.steps > 0
    np.testing.assert_array_equal(plant.engine.pos, ref.pos)
    assert plant.engine.strain_xy == ref.strain_xy and plant.engine.time == ref.time == 0.0

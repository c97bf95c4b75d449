"""The contact springs' time integration (``run.springs``): explicit springs under Heun's scheme are
second order; implicit ones there are first order (the linear analysis in :mod:`sim_server.engine`);
explicit springs are refused without lubrication and named when they go unstable."""
from __future__ import annotations

import numpy as np
import pytest

from sim_server.ledger import ledger_warning
from sim_server.scene_messages import SceneError
from sim_server.simulation import build_engine, simulate

from conftest import small_scene, two_sphere_system

#: time of the comparison: about a third of the way through the pair's relaxation
T = 0.005


def _gap_at(springs: str, integrator: str, disp_max: float) -> float:
    """Gap (units of a) at time T of a pair of the shipped ``lfdem-reference`` contacts (kn 1e4,
    contact dashpot, JO lubrication), overlapping by 2 % and lying along x (no affine approach: a
    relaxation against lubrication and dashpot, turned slowly by the vorticity)."""
    pos, radii, box = two_sphere_system(1.0, 1.4, -0.02, direction=(1.0, 0.0, 0.0), box=20.0)
    scene = small_scene("lfdem-reference", **{"run.preshear": 0.0, "run.springs": springs,
                                              "run.integrator": integrator, "run.disp_max": disp_max})
    eng = build_engine(scene, pos, radii, box)
    while eng.time < T * (1 - 1e-12):
        eng.step(t_limit=T)
    return float(np.linalg.norm(eng.pos[1] - eng.pos[0]) - radii.sum())


def test_heun_with_explicit_springs_is_second_order_and_with_implicit_ones_first():
    """Errors of the gap at T against one fine reference (explicit Heun at disp_max 2e-6; its own
    error ~1e-9): halving disp_max from 5e-4 to 1.25e-4 divides explicit Heun's error by ~4 a
    time (4.3, 4.1 measured), implicit Heun's by ~2 (2.1, 2.1), whose error is then 55x larger.
    The step is disp_max over the pair's speed (34-130 steps here)."""
    ref = _gap_at("explicit", "midpoint", 2e-6)
    steps = (5e-4, 2.5e-4, 1.25e-4)
    explicit = [abs(_gap_at("explicit", "midpoint", d) - ref) for d in steps]
    implicit = [abs(_gap_at("implicit", "midpoint", d) - ref) for d in steps]
    assert abs(ref) > 1e-4  # still overlapping: the springs are acting at T
    for coarse, fine in zip(explicit, explicit[1:]):
        assert coarse / fine > 3.5
    for coarse, fine in zip(implicit, implicit[1:]):
        assert 1.6 < coarse / fine < 2.6
    assert implicit[-1] > 20 * explicit[-1]


def test_explicit_springs_keep_the_ledger_closed_in_the_lfdem_case():
    """The shipped ``lfdem-reference`` (explicit springs, Heun) at N = 60: Heun's trapezoid pays the
    springs' work, so the ledger closes without an implicit-spring term."""
    scene = small_scene("lfdem-reference", **{"system.n": 60, "run.preshear": 0.1, "run.strain": 0.1,
                                              "run.sample_every": 0.01})
    assert scene.run.springs == "explicit" and scene.run.integrator == "midpoint"
    res = simulate(scene)
    e = res.summary["energy"]
    assert e["power"] > 0 and e["diss_numerical"] == 0.0
    assert abs(e["remainder"]) <= 0.02 * e["power"]
    assert res.summary["springs"] == "explicit" and res.summary["energy_warning"] is None


def test_explicit_springs_take_explicit_states_and_one_solve_an_evaluation():
    """With explicit springs the stick/slip states are explicit too (LF_DEM's friction law): each
    evaluation solves once, two solves a Heun step, while contacts do slide (so there were states
    an active set would have iterated: with implicit springs, from the same packing, it takes more
    solves a step)."""
    sets = {"system.n": 60, "run.preshear": 0.1, "run.strain": 0.05, "run.sample_every": 0.01}
    explicit = simulate(small_scene("lfdem-reference", **sets))
    implicit = simulate(small_scene("lfdem-reference", **{**sets, "run.springs": "implicit"}))
    assert explicit.summary["solver_passes_per_step"] == 2.0
    assert max(r["sliding_fraction"] for r in explicit.rows) > 0.0
    assert implicit.summary["solver_passes_per_step"] > 2.2


def test_explicit_springs_need_lubrication():
    with pytest.raises(SceneError, match=r"run\.springs.*needs physics\.lubrication"):
        small_scene("contact-only", **{"run.springs": "explicit"})


def test_unstable_explicit_springs_are_named_in_the_warning():
    """A ledger in which the contacts created energy (as explicit springs at kn = 1e7 did: -3200 %)
    points at the springs when they are explicit, at the step or the active set otherwise."""
    ledger = {"power": 1.0, "diss_lub": 28.0, "diss_drag": 4.0, "elastic_rate": 0.0, "remainder": -130.0,
              "contact_dissipation": -31.0, "diss_numerical": 0.0}
    assert "run.springs = 'implicit'" in ledger_warning(ledger, "explicit")
    assert "run.springs" not in ledger_warning(ledger, "implicit")

"""Paired comparisons from one preshorn state: :func:`sim_server.simulation.continued` and the
block error of ``shearloop bench ledger --paired``."""
from __future__ import annotations

import math
import re

import numpy as np
import pytest

from shearloop.bench.ledger import block_eta
from sim_server.simulation import build_engine, check_continuable, continued, preshear, simulate

from conftest import small_scene

SETS = {"system.n": 24, "system.phi": 0.45, "run.sample_every": 0.01}


def test_continued_copy_goes_on_exactly_as_the_original_and_leaves_it_untouched():
    scene = small_scene(**SETS, **{"run.preshear": 0.02})
    start = build_engine(scene)
    preshear(start, scene)
    pos0, steps0 = start.pos.copy(), start.steps
    go_on = small_scene(**SETS, **{"run.preshear": 0.0, "run.strain": 0.02})
    a = simulate(go_on, engine=continued(start, go_on, scene)).rows
    b = simulate(go_on, engine=continued(start, go_on, scene)).rows
    assert [r["sigma_xy"] for r in a] == [r["sigma_xy"] for r in b]  # deterministic, independent copies
    np.testing.assert_array_equal(start.pos, pos0)
    assert start.steps == steps0


def test_continued_copy_takes_the_new_rate_and_step():
    scene = small_scene(**SETS, **{"run.preshear": 0.02})
    start = build_engine(scene)
    preshear(start, scene)
    slow = small_scene(**SETS, **{"run.preshear": 0.0, "run.strain": 0.01, "protocol.rate": 0.1,
                                  "run.disp_max": 2.5e-4})
    eng = continued(start, slow, scene)
    assert eng.rate_ref == 0.1 and eng.settings.disp_max == 2.5e-4
    rows = simulate(slow, engine=eng).rows
    assert all(math.isclose(r["rate_xy"], 0.1) for r in rows)
    assert math.isclose(rows[-1]["time"], 0.01 / 0.1)  # 0.01 strain at rate 0.1


def test_continued_copy_takes_a_new_contact_stiffness():
    """kn is the one physical parameter a continued run may change: the copy's contacts take it (kt
    following kn / 2, friction's cone with them) and the overlaps shrink, the original keeps its own.
    The preshear runs at kn = 1e6, ten times softer than the scene's, so that the stiffer copy has
    overlaps to shrink: from a state presheared at 1e7 both copies reached 2.1 % of a in this
    0.03 strain at N = 24 (measured), where the largest overlap is still the preshear's. phi = 0.52:
    at 0.55 these 24 particles jam on some paths, and a jammed network's overlaps are set by the
    strain, not by kn (one path kept 1.2 % of a at 1e7 for 0.01 strain; 0.07 % at 1e6 and 0.01 %
    at 1e7 here)."""
    dense = {**SETS, "system.phi": 0.52}
    scene = small_scene(**{**dense, "run.preshear": 0.05, "physics.contacts.kn": 1e6})
    start = build_engine(scene)
    preshear(start, scene)
    runs = {}
    for kn in (1e6, 1e7):
        go_on = small_scene(**{**dense, "run.preshear": 0.0, "run.strain": 0.03, "physics.contacts.kn": kn})
        eng = continued(start, go_on, scene)
        assert eng.effect("contacts").kn_scene == kn and eng.effect("contacts").kt_scene == kn / 2
        runs[kn] = simulate(go_on, engine=eng)
    assert start.effect("contacts").kn_scene == 1e6
    assert runs[1e7].summary["kn"] == 1e7
    late = [max(r["max_overlap"] for r in runs[kn].rows[1:]) for kn in (1e6, 1e7)]
    assert 0 < late[1] < 0.5 * late[0]  # ten times stiffer: much smaller overlaps (force ~ kn overlap)


@pytest.mark.parametrize("sets,named", [
    ({"system.phi": 0.46}, "system.phi"),
    ({"physics.contacts.mu": 0.5}, "physics.contacts.mu"),
    ({"physics.lubrication.delta": 1e-2}, "physics.lubrication.delta"),
    ({"physics.contacts.kt": 0.0}, "kt > 0 exactly when"),
])
def test_continued_run_refuses_what_it_cannot_change(sets, named):
    """The effects are built once: a case changing anything but the protocol, the run settings or a
    fixed stiffness is refused, naming it (it would otherwise silently run the preshorn physics)."""
    scene = small_scene(**SETS, **{"run.preshear": 0.02})
    go_on = small_scene(**{**SETS, "run.preshear": 0.0, **sets})
    with pytest.raises(ValueError, match=re.escape(named)):
        check_continuable(scene, go_on)


def test_block_eta_is_the_mean_and_error_of_block_viscosities():
    rng = np.random.default_rng(0)
    sig = rng.uniform(1, 3, 40)
    rows = [{"sigma_xy": s, "rate_xy": 0.5, "duration": 0.1} for s in sig]  # 0.05 strain per row
    mean, sem = block_eta(rows, block=0.2)  # 4 rows a block, 10 blocks
    blocks = sig.reshape(10, 4).mean(axis=1) / 0.5
    assert math.isclose(mean, blocks.mean()) and math.isclose(sem, blocks.std(ddof=1) / math.sqrt(10))
    assert math.isnan(block_eta(rows[:5], block=0.2)[1])  # one full block: no error

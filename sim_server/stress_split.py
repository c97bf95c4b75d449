"""LF_DEM's split of the particle stress by the source of the velocity (``run.stress_split``).

shearloop's own columns split the stress by force type: ``_hydro`` is every lubrication stresslet,
``_contact`` the contact springs (and the dashpot). LF_DEM splits by what drives the velocity: the
velocities are linear in their sources, so ``U = U_H + U_C`` with ``U_H`` the velocities the
affine flow alone drives through the resistance (Stokes drag, lubrication, the dashpot when
selected; no springs and none of their implicit backward-Euler part, which LF_DEM does not have)
and ``U_C`` the rest, driven by the contact springs. Then

* ``hydro`` (LF_DEM's "hydro" + "dashpot") = the lubrication's (and dashpot's) stresslets at
  ``U_H`` with the affine flow;
* ``contact`` (LF_DEM's "contact") = the rest of the particle stress: the springs' force dipoles
  and every resistance's stresslet at ``U_C``. The solvent's ``2 eta E`` is in neither.

Both parts sum to shearloop's ``_hydro + _contact``. The split needs one more evaluation and one
more solve, so it is taken at the end of each sample window (instantaneous values; their mean
over many windows is the time mean), on a copy of the state: the run's trajectory is unchanged.
"""
from __future__ import annotations

import numpy as np

__all__ = ["split_by_velocity_source"]

#: the effects whose resistance the affine flow drives in LF_DEM's "hydro" part
HYDRODYNAMIC = ("stokes_drag", "lubrication")


def split_by_velocity_source(engine) -> tuple[np.ndarray, np.ndarray]:
    """``(hydro, contact)`` (3, 3) particle stresses per volume at the engine's current state,
    split by velocity source (see the module docstring). Needs lubrication (a velocity solve)."""
    lub = engine.effect("lubrication")
    if lub is None:
        raise ValueError("the stress split by velocity source needs lubrication (a velocity solve)")
    engine._update_pairs()  # what the next step would do first; the state is saved after it
    saved_vel = engine.vel.copy()
    saved_states = [e.state() for e in engine.effects]
    dt = engine._dt_next if engine.implicit else 0.0
    try:
        ev = engine.evaluate(engine.pos, engine.strain_xy, engine.strain_zy, engine.time, dt)
        total = ev.stress_hydro + ev.stress_contact  # per volume
        # the flow alone: drag + lubrication (+ dashpot), no springs (nor their implicit part)
        f = engine.frame
        f.clear_system()
        for e in engine.effects:
            if e.name in HYDRODYNAMIC:
                e.assemble(f, 0.0)
        engine.vel = np.zeros_like(saved_vel)  # cold start
        v_h, _ = engine._solve(f)
        lub.measure(f, v_h)  # its stresslets (the dashpot's into stress_contact) at U_H
        hydro = (f.stress_hydro + f.stress_contact) / engine.volume
        return hydro, total - hydro
    finally:
        engine.vel = saved_vel
        for e, state in zip(engine.effects, saved_states):
            if state is not None:
                e.restore(state)

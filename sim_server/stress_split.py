"""LF_DEM's split of the particle stress by the source of the velocity (``run.stress_split``).

shearloop's own columns split the stress by force type: ``_hydro`` is every lubrication stresslet,
``_contact`` the contact springs (and the dashpot). LF_DEM splits by what drives the velocity: the
velocities are linear in their sources, ``R U = F_flow + F_springs``, so ``U = U_H + U_C`` with
``R U_C = F_springs`` (the contact spring forces and torques) and ``U_H`` the rest (the affine flow
acting through the lubrication). Then

* ``contact`` (LF_DEM's "contact") = the springs' force dipoles + the stresslets every resistance
  (lubrication, dashpot, implicit-spring damping) exerts at ``U_C`` (no affine part);
* ``hydro`` (LF_DEM's "hydro" + "dashpot") = the rest of the particle stress: the resistances'
  stresslets at ``U_H`` with the affine flow. The solvent's ``2 eta E`` is in neither.

Both parts sum to shearloop's ``_hydro + _contact``. The split needs one more evaluation and one
more solve, so it is taken at the end of each sample window (instantaneous values; their mean
over many windows is the time mean), on a copy of the state: the run's trajectory is unchanged.
"""
from __future__ import annotations

import numpy as np

from .kernels import contacts as kc
from .kernels.modes import mode_forces

__all__ = ["split_by_velocity_source"]


def split_by_velocity_source(engine) -> tuple[np.ndarray, np.ndarray]:
    """``(hydro, contact)`` (3, 3) particle stresses per volume at the engine's current state,
    split by velocity source (see the module docstring). Needs lubrication (a velocity solve)."""
    if engine.lub is None:
        raise ValueError("the stress split by velocity source needs lubrication (a velocity solve)")
    c = engine.contacts
    engine._update_pairs()  # what the next step would do first; the state is saved after it
    saved_vel = engine.vel.copy()
    saved_state = c.state() if c is not None else None
    dt = engine._dt_next if engine.implicit else 0.0
    try:
        ev = engine.evaluate(engine.pos, engine.strain_xy, engine.strain_zy, engine.time, dt)
        total = ev.stress_hydro + ev.stress_contact  # per volume
        f = engine.frame
        contact = np.zeros((3, 3))
        if c is not None and c.n_contacts > 0:
            rhs = np.zeros(engine.n * engine.dof)
            force = np.zeros((f.pi.shape[0], 3))
            kc.contact_forces(f.pi, f.pj, f.sep, f.dist, f.radii, c.kn, c.kt, c.mu, f.dof, c.spring, c.sliding,
                              c.direction, rhs, contact, force, c.scaled)
            f.rhs = rhs
            x = np.zeros(engine.n * engine.dof)
            engine._solve(f, x)
            v_c = x.reshape(engine.n, engine.dof)
            scratch = np.zeros((f.pi.shape[0], 3))
            coefs = [engine.lub._coef]
            if engine.lub.dashpot is not None:
                coefs.append(engine.lub._dash)
            if c.implicit_dt > 0.0:
                coefs.append(c._coef)
            for coef in coefs:
                mode_forces(f.pi, f.pj, f.sep, f.dist, coef, f.dof, 0.0, 0.0, v_c, contact, scratch)
            contact /= engine.volume
        return total - contact, contact
    finally:
        engine.vel = saved_vel
        if saved_state is not None:
            c.restore(saved_state)

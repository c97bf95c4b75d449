"""LF_DEM's split of the stress by the source of the velocity (``run.stress_split``).

shearloop's own columns split the particle stress by force type (``_hydro`` every lubrication
stresslet, ``_contact`` the springs and the dashpot). LF_DEM (ryseto/LF_DEM, ``Stress.cpp``,
``System::declareForceComponents``, ``Interaction::RFU_*``) splits by what drives the velocity and
reports three groups, ``Viscosity(hydro)``, ``Viscosity(dashpot)``, ``Viscosity(contact)``, which sum
to its total (solvent included). Its definitions, written in shearloop's terms:

* pairs: *open* pairs ``0 < h < cutoff`` carry lubrication; *touching* pairs ``h <= 0`` carry no
  lubrication at all in LF_DEM: their whole resistance (normal ``4 kn tau`` or ``1/delta``,
  tangential ``log(1/delta)``) is the contact dashpot, booked as a contact force, whatever the
  damping rule (``physics.contacts.damping``);
* ``R`` = Stokes drag + open pairs' lubrication + touching pairs' resistance (no springs: LF_DEM's
  springs are explicit; shearloop's backward-Euler part ``K dt`` is not in it);
* velocity components (non-affine), each solved with the full ``R``: ``V_H = R^-1 R_FE:E`` (the
  open pairs' affine force), ``V_D = R^-1 (-R_dash U_inf)`` (the touching pairs' affine force),
  and the rest ``V_C = V - V_H - V_D`` (the springs drive it; with shearloop's implicit springs it
  also holds their ``K dt`` part);
* ``hydro``   = solvent ``2 eta E`` + open pairs' stresslet ``R_SE:E - R_SU V_H``;
* ``dashpot`` = open pairs' stresslet ``-R_SU V_D`` (only the lubrication's response to the
  dashpot's drive; the dashpot's own force is a contact force);
* ``contact`` = open pairs' ``-R_SU V_C`` + every touching pair's force dipole at the total
  velocity + the springs' dipoles = the particle stress less ``hydro`` and ``dashpot``'s parts.

So ``hydro + dashpot + contact`` is the total stress, solvent included, and divided by the rate
each is LF_DEM's viscosity column of that name. The split needs one more evaluation and two solves,
so it is taken at the end of each sample window (instantaneous values; their mean over many windows
is the time mean), on a copy of the state: the run's trajectory is unchanged.

What it relies on from the engine (read, or saved and restored around its evaluation):
``Engine.evaluate`` and ``Engine._update_pairs`` (the pair list the next step would use),
``_dt_next``/``implicit`` (the step the next evaluation uses),
``_first_solve_settles`` (the active set's memory, restored with the velocities),
``frame`` (the evaluation's geometry), the effects' public parameters (``lub.delta, cutoff, full,
rigid, dashpot``, ``contacts.kn_scene, kt_scene``, ``stokes_drag.diagonal``, by
:meth:`Engine.effect`) and every effect's ``state()`` / ``restore()``. The coefficients are
recomputed with the lubrication kernel, the solves are direct.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .kernels.blocks import to_csc
from .kernels.lubrication import lubrication_coefficients
from .kernels.modes import assemble_modes, mode_forces

__all__ = ["StressSplit", "flow_driven_parts", "solvent_stress", "split_by_velocity_source"]


class StressSplit(NamedTuple):
    """LF_DEM's three groups, (3, 3) stresses per volume (eta rate_ref); they sum to the total."""

    hydro: np.ndarray  # solvent included, as LF_DEM's Viscosity(hydro)
    dashpot: np.ndarray
    contact: np.ndarray


def solvent_stress(rate_xy: float, rate_zy: float) -> np.ndarray:
    """``2 eta E`` for ``u = (rate_xy y, 0, rate_zy y)`` (eta = 1)."""
    s = np.zeros((3, 3))
    s[0, 1] = s[1, 0] = rate_xy
    s[2, 1] = s[1, 2] = rate_zy
    return s


def flow_driven_parts(pi, pj, sep, dist, gap, drag_diag, coef, dash, rate_xy, rate_zy):
    """``(hydro, dashpot)`` particle parts (3, 3), summed over pairs (not divided by the volume).

    ``coef`` (m, 5) the lubrication mode coefficients, ``dash`` (m, 5) the contact dashpot's (zero
    rows where none), ``drag_diag`` (n, dof, dof) the one-body drag; ``gap`` (m,) decides open
    (``h > 0``) and touching (``h <= 0``) pairs. See the module docstring for the definitions."""
    n, dof = drag_diag.shape[0], drag_diag.shape[1]
    touching = (gap <= 0.0)[:, None]
    coef_open = np.where(touching, 0.0, coef)
    coef_touch = np.where(touching, coef, 0.0)
    diag = drag_diag.copy()
    off = np.zeros((pi.shape[0], dof, dof))
    rhs_h, rhs_d = np.zeros(n * dof), np.zeros(n * dof)
    assemble_modes(pi, pj, sep, dist, coef_open, dof, rate_xy, rate_zy, diag, off, rhs_h)
    assemble_modes(pi, pj, sep, dist, coef_touch, dof, rate_xy, rate_zy, diag, off, rhs_d)
    assemble_modes(pi, pj, sep, dist, np.where(touching, dash, 0.0), dof, rate_xy, rate_zy, diag, off, rhs_d)
    from scipy.sparse.linalg import splu

    lu = splu(to_csc(diag, off, pi, pj).tocsc())
    v_h = lu.solve(rhs_h).reshape(n, dof)
    v_d = lu.solve(rhs_d).reshape(n, dof)
    scratch = np.zeros((pi.shape[0], 3))
    hydro, dashpot = np.zeros((3, 3)), np.zeros((3, 3))
    mode_forces(pi, pj, sep, dist, coef_open, dof, rate_xy, rate_zy, v_h, hydro, scratch)
    mode_forces(pi, pj, sep, dist, coef_open, dof, 0.0, 0.0, v_d, dashpot, scratch)
    return hydro, dashpot


def split_by_velocity_source(engine) -> StressSplit:
    """LF_DEM's split at the engine's current state (see the module docstring); the engine's state
    (velocities, springs, stick/slip states) is left as it was. Needs lubrication."""
    lub = engine.effect("lubrication")
    if lub is None:
        raise ValueError("the stress split by velocity source needs lubrication (a velocity solve)")
    c = engine.effect("contacts")
    engine._update_pairs()  # what the next step would do first; the state is saved after it
    saved_vel, saved_first = engine.vel.copy(), engine._first_solve_settles
    saved_states = [e.state() for e in engine.effects]
    dt = engine._dt_next if engine.implicit else 0.0
    try:
        ev = engine.evaluate(engine.pos, engine.strain_xy, engine.strain_zy, engine.time, dt)
    finally:
        engine.vel, engine._first_solve_settles = saved_vel, saved_first
        for e, state in zip(engine.effects, saved_states):
            if state is not None:
                e.restore(state)
    f = engine.frame
    m = f.pi.shape[0]
    coef, dash, active = np.zeros((m, 5)), np.zeros((m, 5)), np.zeros(m, np.int8)
    cx = cy = 0.0
    if lub.dashpot is not None and c is not None:
        cx, cy = 4.0 * c.kn_scene * lub.dashpot[0], 6.0 * c.kt_scene * lub.dashpot[1]
    lubrication_coefficients(f.pi, f.pj, f.dist, f.gap, f.radii, lub.delta, lub.cutoff, lub.full, coef, active,
                             lub.rigid, cx, cy, dash)
    hydro, dashpot = flow_driven_parts(f.pi, f.pj, f.sep, f.dist, f.gap, engine.effect("stokes_drag").diagonal(f.radii, f.dof),
                                       coef, dash, f.rate_xy, f.rate_zy)
    hydro /= engine.volume
    dashpot /= engine.volume
    particle = ev.stress_hydro + ev.stress_contact
    return StressSplit(hydro + solvent_stress(f.rate_xy, f.rate_zy), dashpot, particle - hydro - dashpot)

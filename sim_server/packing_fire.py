"""FIRE 2.0 minimisation of the soft-sphere overlap energy (compiled kernel).

Part of :mod:`sim_server.packing`, which drives it (growth stages, kicks,
retries).  The energy, forces and overlaps come from
:func:`sim_server.packing_overlap._overlap_forces`.

Units and conventions
---------------------
FIRE 2.0 (Bitzek et al., PRL 97, 170201 (2006); Guenole et al., Comput.
Mater. Sci. 175, 109584 (2020)) with unit masses and semi-implicit Euler
steps.  Time is in units where the harmonic stiffness and the masses are 1;
lengths in units of the small-particle radius, as in
:mod:`sim_server.packing_overlap`.  The ``_FIRE_*`` constants below are the
parameters :func:`sim_server.packing.random_packing` passes to
:func:`_fire_relax`; the kernel itself takes every parameter as an argument,
fills caller-owned scratch, does not allocate, never raises and never draws
random numbers.
"""

from __future__ import annotations

import math

from numba import njit

from .geometry import wrap_into_box
from .packing_overlap import _overlap_forces

__all__: list[str] = []

# FIRE 2.0 parameters (time in units where the harmonic stiffness and masses are 1).
_FIRE_DT_START = 0.05
_FIRE_DT_MAX = 0.3
_FIRE_DT_MIN = 1e-4
_FIRE_N_DELAY = 5
_FIRE_F_INC = 1.1
_FIRE_F_DEC = 0.5
_FIRE_ALPHA_START = 0.1
_FIRE_F_ALPHA = 0.99
#: Largest displacement of one particle in one step, in units of the scaled small radius.
_FIRE_MAX_MOVE = 0.1


@njit(cache=True, error_model="numpy", nogil=True)  # nogil: the stop-flag watcher thread can run
def _fire_relax(
    pos,
    radii,
    box_length,
    ncell,
    cell_start,
    order,
    forces,
    vel,
    tol,
    max_steps,
    max_move,
    jam_force,
    dt_start,
    dt_max,
    dt_min,
    n_delay,
    f_inc,
    f_dec,
    alpha_start,
    f_alpha,
    stop,
):
    """Minimise the overlap energy with FIRE 2.0 until the largest overlap < ``tol``.

    ``pos`` (n, 3) is updated in place and kept inside ``[0, box_length)``;
    ``forces`` and ``vel`` (n, 3) are scratch (``vel`` is zeroed on entry);
    ``cell_start`` and ``order`` are the cell-list scratch of
    :func:`_overlap_forces`.  ``max_move`` caps the displacement of any
    particle in one step.  The minimisation stops early, unconverged, when
    every particle's force is below ``jam_force`` while the largest overlap
    is still ``>= tol``: a jammed (or locally stuck) energy minimum that FIRE
    cannot leave. ``stop`` (``uint8[1]``, :func:`sim_server.interrupt.stop_flag`) is polled
    every step: once non-zero the minimisation returns (status 3).

    Returns
    -------
    steps : int
        Number of FIRE steps taken (``<= max_steps``).
    energy : float
        Overlap energy at ``pos``.
    max_delta : float
        Largest overlap at ``pos``.
    status : int
        ``0`` converged (``max_delta < tol``), ``1`` jammed, ``2`` ran out
        of steps, ``3`` interrupted (``stop[0]`` set).
    """
    n = pos.shape[0]
    for i in range(n):
        vel[i, 0] = 0.0
        vel[i, 1] = 0.0
        vel[i, 2] = 0.0
    energy, max_delta = _overlap_forces(pos, radii, box_length, ncell, cell_start, order, forces)
    dt = dt_start
    alpha = alpha_start
    n_pos = 0
    steps = 0
    status = 2
    while True:
        if max_delta < tol:
            status = 0
            break
        fmax2 = 0.0
        for i in range(n):
            fi2 = forces[i, 0] * forces[i, 0] + forces[i, 1] * forces[i, 1]
            fi2 += forces[i, 2] * forces[i, 2]
            if fi2 > fmax2:
                fmax2 = fi2
        if fmax2 < jam_force * jam_force:
            status = 1
            break
        if steps >= max_steps:
            break
        if stop[0] != 0:
            status = 3
            break
        steps += 1
        power = 0.0
        for i in range(n):
            power += (
                forces[i, 0] * vel[i, 0] + forces[i, 1] * vel[i, 1] + forces[i, 2] * vel[i, 2]
            )
        if power > 0.0:
            n_pos += 1
            if n_pos > n_delay:
                dt = min(dt * f_inc, dt_max)
                alpha *= f_alpha
        else:
            n_pos = 0
            if steps > n_delay:
                dt = max(dt * f_dec, dt_min)
                alpha = alpha_start
            # uphill: step back half a step and stop
            for i in range(n):
                for k in range(3):
                    pos[i, k] -= 0.5 * dt * vel[i, k]
                    vel[i, k] = 0.0
        # semi-implicit Euler velocity update, then FIRE mixing
        vnorm2 = 0.0
        fnorm2 = 0.0
        for i in range(n):
            for k in range(3):
                vel[i, k] += dt * forces[i, k]
                vnorm2 += vel[i, k] * vel[i, k]
                fnorm2 += forces[i, k] * forces[i, k]
        if power > 0.0 and fnorm2 > 0.0:
            scale = math.sqrt(vnorm2 / fnorm2)
            for i in range(n):
                for k in range(3):
                    vel[i, k] = (1.0 - alpha) * vel[i, k] + alpha * scale * forces[i, k]
        # position update with a per-particle displacement cap
        for i in range(n):
            sx = dt * vel[i, 0]
            sy = dt * vel[i, 1]
            sz = dt * vel[i, 2]
            s2 = sx * sx + sy * sy + sz * sz
            if s2 > max_move * max_move:
                c = max_move / math.sqrt(s2)
                sx *= c
                sy *= c
                sz *= c
            pos[i, 0] += sx
            pos[i, 1] += sy
            pos[i, 2] += sz
        wrap_into_box(pos, box_length, box_length, box_length, 0.0, 0.0)
        energy, max_delta = _overlap_forces(pos, radii, box_length, ncell, cell_start, order, forces)
    return steps, energy, max_delta, status

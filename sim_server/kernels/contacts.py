"""Cundall-Strack frictional contacts: normal spring, tangential spring with Coulomb sliding.

A listed pair is in contact when ``r < a_i + a_j``; overlap ``delta = a_i + a_j - r``, n from i to j.

* normal force on i: ``-kn delta n`` (repulsive), on j the opposite;
* tangential force on i: ``+kt u``, where ``u`` (3,) is the tangential displacement of j's contact
  point relative to i's, accumulated since the contact formed and kept in the tangent plane;
* Coulomb: ``|kt u| <= mu kn delta``; beyond it the contact slides and ``u`` is scaled back onto the
  limit (the spring energy removed is the sliding dissipation);
* torques: ``T_i = ~a_i n x F_t``, ``T_j = ~a_j n x F_t`` with lever arms ``~a_i = r a_i / (a_i + a_j)``
  summing to ``r``, so each contact conserves angular momentum and a rigid rotation of the pair
  does not load the spring.

The contact slip velocity (j relative to i) is ``v_c = P (U_j - U_i) + ~a_i n x Omega_i + ~a_j n x Omega_j``;
its affine part is ``r P E n``. ``kn`` and ``kt`` here are in engine units (force / length).
Stiffness convention (``scaled``): False, the pair's springs are ``kn`` and ``kt`` as given (force =
``kn x overlap``); True, LF_DEM's, both are multiplied by ``(a_i + a_j) / 2`` (its normal force
``kn ro_12^2 x reduced gap``, ``ro_12 = (a_i + a_j) / 2``, tangential ``kt ro_12 x u``).

When a velocity solve exists (lubrication present), the contacts are integrated implicitly over
the step ``dt`` that is taken (backward Euler), with Coulomb's law imposed at the end of the step:

* normal spring and sticking tangential spring: the end-of-step force ``F(x) - k dt v`` enters the
  solve (:func:`damping_coefficients` adds ``k dt`` to the resistance matrix), so stiff springs are
  stable whatever ``dt`` over the contact relaxation time; their numerical damping is
  ``k (v dt)^2 / 2`` per step, which vanishes as dt -> 0;
* sliding contact: force ``mu kn delta t`` on the cone, no tangential spring in the solve;
* stick/slip active set (:func:`update_states`): after each solve a sticking contact whose trial
  spring ``u + v dt`` leaves the cone slides, a sliding contact whose slip runs against its force
  (or does not reach the cone) sticks, and the velocities are solved again until no contact
  switches; then sticking springs stretch to ``u + v dt`` and sliding ones are return-mapped onto
  the cone (:func:`advance_springs`). A sliding contact therefore never pushes the particles along
  its slip: the contacts are passive, whatever ``dt`` over the Coulomb range ``mu kn delta / kt``.

Without a solve (no lubrication) the springs are explicit and the step is bounded by their
stability limit. With ``run.springs = "explicit"`` (lubrication present) the forces are the
springs' as they are and the states are those :func:`prepare_springs` and :func:`guess_states`
set before the solve: no active set (LF_DEM's friction law; :mod:`sim_server.engine`). The
numpy twins below and the analytic tests in ``tests/test_contacts.py`` check each kernel;
:mod:`sim_server.ledger` checks the energy budget of a whole run.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange


@njit(inline="always")
def _pair_stiffness(kn, kt, ai, aj, scaled):
    """``(kn, kt)`` of one pair: as given, or (``scaled``, LF_DEM's convention) times
    ``(a_i + a_j) / 2``. The Coulomb cone ``kt |u| <= mu kn delta`` does not change."""
    if scaled:
        s = 0.5 * (ai + aj)
        return kn * s, kt * s
    return kn, kt


@njit(cache=True)
def prepare_springs(pi, pj, sep, dist, radii, kn, kt, mu, spring, sliding, direction, scaled=False):
    """Bring every tangential spring to the current geometry, in place, and set the initial guess
    of the stick/slip state.

    Springs of pairs no longer in contact are reset; the others are turned into the new tangent
    plane keeping their length, then clipped to the Coulomb cone ``kt |u| <= mu kn delta``.
    ``sliding`` (m,) int8 comes in as the previous step's final states and leaves as this step's
    first guess: contacts that slid last step, or whose spring is on the cone (clipped here), slide
    along ``direction`` (m, 3) ``= u / |u|``; the others stick. :func:`update_states` corrects
    the guess against the solved velocities.
    Returns the elastic energy removed by the clipping (sliding dissipation when the cone shrinks).
    """
    dissipated = 0.0
    for p in range(pi.shape[0]):
        knp, ktp = _pair_stiffness(kn, kt, radii[pi[p]], radii[pj[p]], scaled)
        i, j = pi[p], pj[p]
        r = dist[p]
        overlap = radii[i] + radii[j] - r
        was_sliding = sliding[p] == 1
        sliding[p] = 0
        if overlap <= 0.0 or kt == 0.0:
            spring[p, 0] = 0.0
            spring[p, 1] = 0.0
            spring[p, 2] = 0.0
            continue
        nx, ny, nz = sep[p, 0] / r, sep[p, 1] / r, sep[p, 2] / r
        ux, uy, uz = spring[p, 0], spring[p, 1], spring[p, 2]
        u2 = ux * ux + uy * uy + uz * uz
        if u2 == 0.0:
            continue
        un = ux * nx + uy * ny + uz * nz
        tx, ty, tz = ux - un * nx, uy - un * ny, uz - un * nz
        t2 = tx * tx + ty * ty + tz * tz
        scale = math.sqrt(u2 / t2) if t2 > 0.0 else 0.0
        tx *= scale
        ty *= scale
        tz *= scale
        limit = mu * knp * overlap
        ft = ktp * math.sqrt(u2)
        if was_sliding or ft >= limit * (1.0 - 1e-9):
            sliding[p] = 1
            inv = 1.0 / math.sqrt(u2)
            direction[p, 0] = tx * inv
            direction[p, 1] = ty * inv
            direction[p, 2] = tz * inv
        if ft > limit:
            f = limit / ft
            dissipated += 0.5 * ktp * u2 * (1.0 - f * f)
            tx *= f
            ty *= f
            tz *= f
        spring[p, 0] = tx
        spring[p, 1] = ty
        spring[p, 2] = tz
    return dissipated


@njit(cache=True)
def contact_forces(pi, pj, sep, dist, radii, kn, kt, mu, dof, spring, sliding, direction, rhs, stress,
                   force_i, scaled=False, normal=True):
    """Add contact forces and torques to ``rhs`` (n * dof,), their stresslets
    ``sym(F_i (x) (x_j - x_i))`` to ``stress`` (3, 3), write ``force_i`` (m, 3) and return
    ``(elastic_energy, contacts, max_overlap)``.

    The tangential force on i is ``kt u`` for a sticking contact and ``mu kn delta t`` (``t`` =
    ``direction``) for a sliding one. ``spring``, ``sliding`` and ``direction`` are not read when
    ``kt == 0``, so frictionless runs pass empty arrays. ``normal = False`` leaves the normal spring
    out (force and energy): the tangential part alone, for the friction effect (``kn`` still sets
    the Coulomb limit)."""
    energy = 0.0
    n_contacts = 0
    max_overlap = 0.0
    for p in range(pi.shape[0]):
        knp, ktp = _pair_stiffness(kn, kt, radii[pi[p]], radii[pj[p]], scaled)
        i, j = pi[p], pj[p]
        r = dist[p]
        asum = radii[i] + radii[j]
        overlap = asum - r
        if overlap <= 0.0:
            force_i[p, 0] = 0.0
            force_i[p, 1] = 0.0
            force_i[p, 2] = 0.0
            continue
        n_contacts += 1
        if overlap > max_overlap:
            max_overlap = overlap
        nx, ny, nz = sep[p, 0] / r, sep[p, 1] / r, sep[p, 2] / r
        ux, uy, uz = 0.0, 0.0, 0.0
        if kt > 0.0:
            ux, uy, uz = spring[p, 0], spring[p, 1], spring[p, 2]
        fn = knp * overlap if normal else 0.0
        energy += 0.5 * fn * overlap + 0.5 * ktp * (ux * ux + uy * uy + uz * uz)
        if kt > 0.0 and sliding[p] == 1:
            limit = mu * knp * overlap
            ftx, fty, ftz = limit * direction[p, 0], limit * direction[p, 1], limit * direction[p, 2]
        else:
            ftx, fty, ftz = ktp * ux, ktp * uy, ktp * uz
        fx = -fn * nx + ftx
        fy = -fn * ny + fty
        fz = -fn * nz + ftz
        force_i[p, 0] = fx
        force_i[p, 1] = fy
        force_i[p, 2] = fz
        rhs[i * dof + 0] += fx
        rhs[i * dof + 1] += fy
        rhs[i * dof + 2] += fz
        rhs[j * dof + 0] -= fx
        rhs[j * dof + 1] -= fy
        rhs[j * dof + 2] -= fz
        if dof == 6:
            # n x F_t
            cx = ny * ftz - nz * fty
            cy = nz * ftx - nx * ftz
            cz = nx * fty - ny * ftx
            li = r * radii[i] / asum
            lj = r * radii[j] / asum
            rhs[i * dof + 3] += li * cx
            rhs[i * dof + 4] += li * cy
            rhs[i * dof + 5] += li * cz
            rhs[j * dof + 3] += lj * cx
            rhs[j * dof + 4] += lj * cy
            rhs[j * dof + 5] += lj * cz
        f = (fx, fy, fz)
        d = (sep[p, 0], sep[p, 1], sep[p, 2])
        for a in range(3):
            for b in range(3):
                stress[a, b] += 0.5 * (f[a] * d[b] + f[b] * d[a])
    return energy, n_contacts, max_overlap


@njit(parallel=True, cache=True)
def damping_coefficients(pi, pj, dist, radii, kn, kt, dt, sliding, coef, scaled=False, normal=True):
    """Mode coefficients (m, 5) of the springs' implicit (backward-Euler) part, ``k dt`` (without
    the normal spring's when ``normal`` is False).

    Over a step the normal force changes by ``kn dt v_X`` and a sticking tangential force by
    ``kt dt v_t``; putting these into the resistance matrix makes stiff springs unconditionally
    stable (a dashpot that vanishes as dt -> 0). Sliding contacts get no tangential term (their
    force sits on the Coulomb limit). Lever arms are the contact's ``~a_i, ~a_j``.
    """
    for p in prange(pi.shape[0]):
        knp, ktp = _pair_stiffness(kn, kt, radii[pi[p]], radii[pj[p]], scaled)
        i, j = pi[p], pj[p]
        r = dist[p]
        asum = radii[i] + radii[j]
        if r >= asum:
            for k in range(5):
                coef[p, k] = 0.0
            continue
        coef[p, 0] = knp * dt if normal else 0.0
        coef[p, 1] = ktp * dt if (kt > 0.0 and sliding[p] != 1) else 0.0
        coef[p, 2] = 0.0
        coef[p, 3] = r * radii[i] / asum
        coef[p, 4] = r * radii[j] / asum


@njit(cache=True)
def slip_velocities(pi, pj, sep, dist, radii, dof, vel, omega_inf, rate_xy, rate_zy, slip):
    """Fill ``slip`` (m, 4): columns 0-2 the tangential slip velocity of every contact (0 elsewhere),
    including the affine part; column 3 the pair's spin about n, ``(Omega_i + Omega_j) . n / 2``
    (total angular velocities), which turns the spring with the pair. Return the largest |slip|."""
    vmax = 0.0
    for p in range(pi.shape[0]):
        i, j = pi[p], pj[p]
        r = dist[p]
        asum = radii[i] + radii[j]
        slip[p, 0] = 0.0
        slip[p, 1] = 0.0
        slip[p, 2] = 0.0
        if r >= asum:
            continue
        nx, ny, nz = sep[p, 0] / r, sep[p, 1] / r, sep[p, 2] / r
        dx = vel[j, 0] - vel[i, 0]
        dy = vel[j, 1] - vel[i, 1]
        dz = vel[j, 2] - vel[i, 2]
        if dof == 6:
            li = r * radii[i] / asum
            lj = r * radii[j] / asum
            wx = li * vel[i, 3] + lj * vel[j, 3]
            wy = li * vel[i, 4] + lj * vel[j, 4]
            wz = li * vel[i, 5] + lj * vel[j, 5]
            dx += ny * wz - nz * wy
            dy += nz * wx - nx * wz
            dz += nx * wy - ny * wx
        # affine part r E n
        dx += r * 0.5 * rate_xy * ny
        dy += r * 0.5 * (rate_xy * nx + rate_zy * nz)
        dz += r * 0.5 * rate_zy * ny
        dn = dx * nx + dy * ny + dz * nz
        sx, sy, sz = dx - dn * nx, dy - dn * ny, dz - dn * nz
        v = math.sqrt(sx * sx + sy * sy + sz * sz)
        if v > vmax:
            vmax = v
        # spin of the pair about n turns the spring with it: (w_n n) x u
        spin = 0.5 * (omega_inf[0] * 2.0 + (vel[i, 3] + vel[j, 3] if dof == 6 else 0.0)) * nx \
            + 0.5 * (omega_inf[1] * 2.0 + (vel[i, 4] + vel[j, 4] if dof == 6 else 0.0)) * ny \
            + 0.5 * (omega_inf[2] * 2.0 + (vel[i, 5] + vel[j, 5] if dof == 6 else 0.0)) * nz
        slip[p, 0] = sx
        slip[p, 1] = sy
        slip[p, 2] = sz
        slip[p, 3] = spin
    return vmax


@njit(inline="always")
def _trial(p, sep, dist, spring, slip, dt):
    """The spring of contact ``p`` advanced by ``dt`` as if it stuck: ``u + (v_slip + w_n n x u) dt``."""
    r = dist[p]
    nx, ny, nz = sep[p, 0] / r, sep[p, 1] / r, sep[p, 2] / r
    ux, uy, uz = spring[p, 0], spring[p, 1], spring[p, 2]
    w = slip[p, 3]
    return (ux + (slip[p, 0] + w * (ny * uz - nz * uy)) * dt,
            uy + (slip[p, 1] + w * (nz * ux - nx * uz)) * dt,
            uz + (slip[p, 2] + w * (nx * uy - ny * ux)) * dt)


@njit(cache=True)
def update_states(pi, pj, sep, dist, radii, kn, kt, mu, dt, spring, slip, sliding, direction):
    """One pass of the stick/slip active set after a velocity solve; return the number of switches.

    Coulomb's law for the step's end-of-step slip ``v`` (the solve's) and trial spring
    ``u_tr = u + v dt``: a sticking contact (``sliding`` 0) whose trial spring leaves the cone
    ``kt |u| <= mu kn delta`` slides (1), along ``u_tr``; a sliding contact whose slip runs against
    its force (``v . t < 0``: friction would drive the motion instead of resisting it), or whose
    trial spring does not reach the cone (the cone grew more than the slip stretched it), sticks for
    the rest of the step (2: the exact solution then sits on the cone's edge, where the two guesses
    would otherwise alternate; the next step's clipping returns its spring to the cone).
    Sliding directions follow the trial spring.
    """
    switches = 0
    for p in range(pi.shape[0]):
        overlap = radii[pi[p]] + radii[pj[p]] - dist[p]
        if overlap <= 0.0:
            continue
        tx, ty, tz = _trial(p, sep, dist, spring, slip, dt)
        tn = math.sqrt(tx * tx + ty * ty + tz * tz)
        if sliding[p] == 0:
            if kt * tn > mu * kn * overlap * (1.0 + 1e-9):
                sliding[p] = 1
                direction[p, 0], direction[p, 1], direction[p, 2] = tx / tn, ty / tn, tz / tn
                switches += 1
        elif sliding[p] == 2:
            continue
        elif (slip[p, 0] * direction[p, 0] + slip[p, 1] * direction[p, 1] + slip[p, 2] * direction[p, 2] < 0.0
              or kt * tn < mu * kn * overlap * (1.0 - 1e-9)):
            sliding[p] = 2
            switches += 1
        else:
            direction[p, 0], direction[p, 1], direction[p, 2] = tx / tn, ty / tn, tz / tn
    return switches


@njit(cache=True)
def guess_states(pi, pj, sep, dist, radii, kn, kt, mu, dt, spring, slip, sliding):
    """Refine the first guess of :func:`prepare_springs` with the previous step's slip ``slip``:
    a contact that slid but whose cone has grown by more than that slip would stretch its spring in
    ``dt`` is guessed to stick (0). Saves active-set passes; the solve still decides."""
    for p in range(pi.shape[0]):
        if sliding[p] != 1:
            continue
        overlap = radii[pi[p]] + radii[pj[p]] - dist[p]
        tx, ty, tz = _trial(p, sep, dist, spring, slip, dt)
        if kt * math.sqrt(tx * tx + ty * ty + tz * tz) < mu * kn * overlap * (1.0 - 1e-9):
            sliding[p] = 0


@njit(cache=True)
def advance_springs(pi, pj, sep, dist, radii, kn, kt, mu, spring, slip, dt, sliding, direction, paid,
                    scaled=False):
    """Advance every contact's spring by ``dt``; return ``(sliding dissipation, unpaid energy)``.

    Sticking contacts: ``u += (v_slip + w_n n x u) dt`` (the step's force ``kt (u + v dt)`` was
    in the solve when ``implicit``). Sliding contacts: return mapping of that trial spring onto the
    cone, ``u = (mu kn delta / kt) u_trial / |u_trial|``; the step's force was ``mu kn delta t``, so the
    sliding dissipation is its work ``mu kn delta (t . v_slip) dt`` less the spring energy gained.
    ``unpaid`` is the energy explicit sticking springs gain without work, ``kt |v dt|^2 / 2``, unless
    ``paid`` (implicit springs, or explicit ones under Heun's scheme, whose mean force pays it).
    """
    dissipated = 0.0
    unpaid = 0.0
    for p in range(pi.shape[0]):
        knp, ktp = _pair_stiffness(kn, kt, radii[pi[p]], radii[pj[p]], scaled)
        overlap = radii[pi[p]] + radii[pj[p]] - dist[p]
        if overlap <= 0.0:
            continue
        tx, ty, tz = _trial(p, sep, dist, spring, slip, dt)
        if sliding[p] == 1:
            limit = mu * knp * overlap
            work = limit * (direction[p, 0] * slip[p, 0] + direction[p, 1] * slip[p, 1]
                            + direction[p, 2] * slip[p, 2]) * dt
            e0 = 0.5 * ktp * (spring[p, 0] ** 2 + spring[p, 1] ** 2 + spring[p, 2] ** 2)
            tn = math.sqrt(tx * tx + ty * ty + tz * tz)
            f = limit / (ktp * tn) if tn > 0.0 else 0.0
            tx, ty, tz = tx * f, ty * f, tz * f
            dissipated += work - (0.5 * ktp * (tx * tx + ty * ty + tz * tz) - e0)
        elif not paid:
            unpaid += 0.5 * ktp * (slip[p, 0] ** 2 + slip[p, 1] ** 2 + slip[p, 2] ** 2) * dt * dt
        spring[p, 0] = tx
        spring[p, 1] = ty
        spring[p, 2] = tz
    return dissipated, unpaid


# --- numpy twins ------------------------------------------------------------------------------------


def contact_pair_np(sep, ai, aj, kn, kt, spring):
    """Force on i and torques on i and j for one contact (numpy twin of :func:`contact_forces`)."""
    sep = np.asarray(sep, float)
    r = np.linalg.norm(sep)
    n = sep / r
    overlap = ai + aj - r
    if overlap <= 0:
        return np.zeros(3), np.zeros(3), np.zeros(3)
    ft = kt * np.asarray(spring, float)
    f = -kn * overlap * n + ft
    li, lj = r * ai / (ai + aj), r * aj / (ai + aj)
    return f, li * np.cross(n, ft), lj * np.cross(n, ft)


def coulomb_clip_np(spring, sep, ai, aj, kn, kt, mu):
    """Numpy twin of :func:`prepare_springs` for one pair: (new spring, sliding, dissipated)."""
    sep = np.asarray(sep, float)
    r = np.linalg.norm(sep)
    n = sep / r
    overlap = ai + aj - r
    u = np.asarray(spring, float)
    if overlap <= 0 or kt == 0:
        return np.zeros(3), False, 0.0
    if not u.any():
        return u.copy(), False, 0.0
    t = u - (u @ n) * n
    t *= np.linalg.norm(u) / np.linalg.norm(t)
    limit, ft = mu * kn * overlap, kt * np.linalg.norm(u)
    if ft > limit:
        f = limit / ft
        return t * f, True, 0.5 * kt * (u @ u) * (1 - f * f)
    return t, False, 0.0

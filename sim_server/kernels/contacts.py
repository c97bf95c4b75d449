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

When a velocity solve exists (lubrication present), the springs are integrated semi-implicitly:
:func:`damping_coefficients` adds their backward-Euler part to the resistance matrix, which keeps
stiff contacts stable whatever the ratio of time step to contact relaxation time.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def prepare_springs(pi, pj, sep, dist, radii, kn, kt, mu, spring, sliding):
    """Bring every tangential spring to the current geometry, in place.

    Springs of pairs no longer in contact are reset; the others are turned into the new tangent
    plane keeping their length, then clipped to the Coulomb cone. ``sliding`` (m,) int8 marks
    clipped contacts. Returns the elastic energy removed by sliding (the sliding dissipation).
    """
    dissipated = 0.0
    for p in range(pi.shape[0]):
        i, j = pi[p], pj[p]
        r = dist[p]
        overlap = radii[i] + radii[j] - r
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
        limit = mu * kn * overlap
        ft = kt * math.sqrt(u2)
        if ft > limit:
            f = limit / ft
            dissipated += 0.5 * kt * u2 * (1.0 - f * f)
            tx *= f
            ty *= f
            tz *= f
            sliding[p] = 1
        spring[p, 0] = tx
        spring[p, 1] = ty
        spring[p, 2] = tz
    return dissipated


@njit(cache=True)
def contact_forces(pi, pj, sep, dist, radii, kn, kt, dof, spring, rhs, stress, force_i):
    """Add contact forces and torques to ``rhs`` (n * dof,), their stresslets (``spring`` is not read
    when ``kt == 0``, so frictionless runs pass an empty array)
    ``sym(F_i (x) (x_j - x_i))`` to ``stress`` (3, 3), write ``force_i`` (m, 3) and return
    ``(elastic_energy, contacts, max_overlap)``."""
    energy = 0.0
    n_contacts = 0
    max_overlap = 0.0
    for p in range(pi.shape[0]):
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
        energy += 0.5 * kn * overlap * overlap + 0.5 * kt * (ux * ux + uy * uy + uz * uz)
        ftx, fty, ftz = kt * ux, kt * uy, kt * uz
        fx = -kn * overlap * nx + ftx
        fy = -kn * overlap * ny + fty
        fz = -kn * overlap * nz + ftz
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


@njit(cache=True)
def damping_coefficients(pi, pj, dist, radii, kn, kt, dt, sliding, coef):
    """Mode coefficients (m, 5) of the springs' implicit (backward-Euler) part, ``k dt``.

    Over a step the normal force changes by ``kn dt v_X`` and a sticking tangential force by
    ``kt dt v_t``; putting these into the resistance matrix makes stiff springs unconditionally
    stable (a dashpot that vanishes as dt -> 0). Sliding contacts get no tangential term (their
    force sits on the Coulomb limit). Lever arms are the contact's ``~a_i, ~a_j``.
    """
    for p in range(pi.shape[0]):
        i, j = pi[p], pj[p]
        r = dist[p]
        asum = radii[i] + radii[j]
        if r >= asum:
            for k in range(5):
                coef[p, k] = 0.0
            continue
        coef[p, 0] = kn * dt
        coef[p, 1] = kt * dt if (kt > 0.0 and sliding[p] == 0) else 0.0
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


@njit(cache=True)
def advance_springs(pi, pj, sep, dist, radii, spring, slip, dt, kt, sliding):
    """``u += (v_slip + w_n n x u) dt`` for every contact.

    Returns the part of the spring energy gained by sliding contacts that no force paid for:
    a sliding contact pushes with its Coulomb-limited ``kt u`` (no implicit term), so of
    ``kt/2 (|u + v dt|^2 - |u|^2)`` only ``kt u . v dt`` was work; the rest, ``kt/2 |v dt|^2``,
    must not be counted as sliding dissipation when the spring is clipped back next step.
    """
    unpaid = 0.0
    for p in range(pi.shape[0]):
        if dist[p] >= radii[pi[p]] + radii[pj[p]]:
            continue
        r = dist[p]
        nx, ny, nz = sep[p, 0] / r, sep[p, 1] / r, sep[p, 2] / r
        ux, uy, uz = spring[p, 0], spring[p, 1], spring[p, 2]
        w = slip[p, 3]
        spring[p, 0] = ux + (slip[p, 0] + w * (ny * uz - nz * uy)) * dt
        spring[p, 1] = uy + (slip[p, 1] + w * (nz * ux - nx * uz)) * dt
        spring[p, 2] = uz + (slip[p, 2] + w * (nx * uy - ny * ux)) * dt
        if sliding[p]:
            unpaid += 0.5 * kt * (slip[p, 0] ** 2 + slip[p, 1] ** 2 + slip[p, 2] ** 2) * dt * dt
    return unpaid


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

"""Pair dissipative modes: the shared machinery of lubrication and implicit contact damping.

A pair interaction that is linear in the velocities is written as up to three frame-invariant
modes with coefficients ``coef = (beta_X, beta_Y, beta_R, c_i, c_j)`` (see
:mod:`sim_server.kernels.lubrication`): squeeze ``v_X = n.(U_j - U_i)``, shear
``v_Y = P (U_j - U_i) + c_i n x Omega_i + c_j n x Omega_j`` and rolling ``v_R = P (Omega_i - Omega_j)``.
With ``v_k = g_k U`` (the mode rows ``g_k``), its resistance is ``M = sum_k beta_k g_k^T g_k``
(symmetric positive semi-definite, assembled in closed form by :func:`pair_resistance`), it dissipates
``sum_k beta_k v_k^2`` and exerts ``-M U`` on the pair. In a background flow the mode velocities
have affine parts ``v_X^inf = l n.E.n``, ``v_Y^inf = l P E n``, ``v_R^inf = 0`` with the pair's
lever length ``l = c_i + c_j``, and a pair's stresslet is ``sym(F_i (x) l n)``. For contact springs
``l = r`` (the relative affine motion of the two centres; a rigid rotation costs nothing). For
Jeffrey-Onishi lubrication ``l = a_i + a_j``, which is what JO's leading G and M functions give
(LF_DEM's ``R_FE : E`` and stresslet), so resistance, affine force and stresslet are all JO's.

Unknowns per particle: ``[U (3), Omega (3)]`` for ``dof = 6``, ``[U (3)]`` for ``dof = 3``.
"""
from __future__ import annotations

import numpy as np
from numba import get_num_threads, njit, prange


@njit(cache=True)
def incidence(pi, pj, n):
    """Each particle's pairs in ascending order: ``inc_pair[inc_ptr[i]:inc_ptr[i+1]]`` (both ends)."""
    m = pi.shape[0]
    inc_ptr = np.zeros(n + 1, np.int64)
    for p in range(m):
        inc_ptr[pi[p] + 1] += 1
        inc_ptr[pj[p] + 1] += 1
    for i in range(n):
        inc_ptr[i + 1] += inc_ptr[i]
    fill = inc_ptr[:-1].copy()
    inc_pair = np.empty(2 * m, np.int64)
    for p in range(m):
        inc_pair[fill[pi[p]]] = p
        fill[pi[p]] += 1
        inc_pair[fill[pj[p]]] = p
        fill[pj[p]] += 1
    return inc_ptr, inc_pair


@njit(cache=True)
def chunk_bounds(m, size):
    """Fixed chunks of ``size`` items covering ``0 .. m-1`` (they set the order of every
    reduction over pairs, so results do not depend on the thread count)."""
    nc = max(1, (m + size - 1) // size)
    b = np.empty(nc + 1, np.int64)
    for c in range(nc + 1):
        b[c] = min(c * size, m)
    return b


#: pairs per chunk of the pair loops (reductions are summed chunk by chunk, in chunk order)
CHUNK = 256


@njit(inline="always")
def _skip(coef, p):
    return coef[p, 0] == 0.0 and coef[p, 1] == 0.0 and coef[p, 2] == 0.0


@njit(inline="always")
def pair_resistance(nx, ny, nz, bx, by, br, ci, cj, dof, ell, rate_xy, rate_zy, mi, mj, mo, v):
    """One pair's resistance ``M = sum_k beta_k g_k^T g_k`` in closed form, by blocks: ``mi`` (i-i),
    ``mj`` (j-j), ``mo`` (i-j), each (dof, dof) and written, and ``v`` (2, dof) its ``M U_inf`` on
    i and j. With ``P = I - n n``, ``N = [n]_x`` (``N^T N = P``, ``P N = N P = N``):
    ``T = bx n n + by P``; ``mi = [[T, -by ci N], [by ci N, (by ci^2 + br) P]]``,
    ``mj = [[T, by cj N], [-by cj N, (by cj^2 + br) P]]``,
    ``mo = [[-T, -by cj N], [-by ci N, (by ci cj - br) P]]``; ``M U_inf`` on ``U_i`` is
    ``-ell (bx (n.E.n) n + by P E n)``, on ``U_j`` its negative, on ``Omega_i``, ``Omega_j``
    ``-by c ell n x E n`` (the module docstring's modes multiplied out; twin :func:`mode_matrix_np`)."""
    n = (nx, ny, nz)
    enx = 0.5 * rate_xy * ny
    eny = 0.5 * (rate_xy * nx + rate_zy * nz)
    enz = 0.5 * rate_zy * ny
    nen = nx * enx + ny * eny + nz * enz
    en = (enx, eny, enz)
    for a in range(3):
        for b in range(3):
            nn = n[a] * n[b]
            t = bx * nn + by * ((1.0 if a == b else 0.0) - nn)
            mi[a, b] = t
            mj[a, b] = t
            mo[a, b] = -t
        u = ell * (bx * nen * n[a] + by * (en[a] - nen * n[a]))
        v[0, a] = -u
        v[1, a] = u
    if dof == 3:
        return
    nmat = ((0.0, -nz, ny), (nz, 0.0, -nx), (-ny, nx, 0.0))
    rii, rjj, rij = by * ci * ci + br, by * cj * cj + br, by * ci * cj - br
    for a in range(3):
        for b in range(3):
            nab = nmat[a][b]
            p_ab = (1.0 if a == b else 0.0) - n[a] * n[b]
            mi[a, 3 + b] = -by * ci * nab
            mi[3 + a, b] = by * ci * nab
            mi[3 + a, 3 + b] = rii * p_ab
            mj[a, 3 + b] = by * cj * nab
            mj[3 + a, b] = -by * cj * nab
            mj[3 + a, 3 + b] = rjj * p_ab
            mo[a, 3 + b] = -by * cj * nab
            mo[3 + a, b] = -by * ci * nab
            mo[3 + a, 3 + b] = rij * p_ab
    cross = (ny * enz - nz * eny, nz * enx - nx * enz, nx * eny - ny * enx)  # n x E n
    for a in range(3):
        v[0, 3 + a] = -by * ci * ell * cross[a]
        v[1, 3 + a] = -by * cj * ell * cross[a]


@njit(inline="always")
def _pair_blocks(p, pi, pj, sep, dist, coef, dof, rate_xy, rate_zy, mo, off, own, vec):
    """Pair ``p``'s resistance: its i-j block added to ``off[p]``, its i-i and j-j blocks to
    ``own[p, 0]``, ``own[p, 1]`` and its ``M U_inf`` to ``vec[p, 0]``, ``vec[p, 1]`` (written)."""
    r = dist[p]
    pair_resistance(sep[p, 0] / r, sep[p, 1] / r, sep[p, 2] / r, coef[p, 0], coef[p, 1], coef[p, 2],
                    coef[p, 3], coef[p, 4], dof, coef[p, 3] + coef[p, 4], rate_xy, rate_zy,
                    own[p, 0], own[p, 1], mo, vec[p])
    for a in range(dof):
        for b in range(dof):
            off[p, a, b] += mo[a, b]


@njit(cache=True)
def _assemble_sequential(pi, pj, sep, dist, coef, dof, rate_xy, rate_zy, diag, off, rhs):
    """:func:`assemble_modes` in one loop over the pairs (the same sums in the same order), for a
    constant block size (:mod:`.blocks`)."""
    if dof == 6:
        _assemble_sequential_d(pi, pj, sep, dist, coef, 6, rate_xy, rate_zy, diag, off, rhs)
    elif dof == 3:
        _assemble_sequential_d(pi, pj, sep, dist, coef, 3, rate_xy, rate_zy, diag, off, rhs)
    else:
        _assemble_sequential_d(pi, pj, sep, dist, coef, dof, rate_xy, rate_zy, diag, off, rhs)


@njit(inline="always")
def _assemble_sequential_d(pi, pj, sep, dist, coef, dof, rate_xy, rate_zy, diag, off, rhs):
    """:func:`_assemble_sequential` with ``dof`` an argument (constant where inlined)."""
    mi = np.empty((dof, dof))
    mj = np.empty((dof, dof))
    mo = np.empty((dof, dof))
    v = np.empty((2, dof))
    for p in range(pi.shape[0]):
        if _skip(coef, p):
            continue
        i, j = pi[p], pj[p]
        r = dist[p]
        pair_resistance(sep[p, 0] / r, sep[p, 1] / r, sep[p, 2] / r, coef[p, 0], coef[p, 1], coef[p, 2],
                        coef[p, 3], coef[p, 4], dof, coef[p, 3] + coef[p, 4], rate_xy, rate_zy, mi, mj, mo, v)
        for a in range(dof):
            rhs[i * dof + a] -= v[0, a]
            rhs[j * dof + a] -= v[1, a]
            for b in range(dof):
                diag[i, a, b] += mi[a, b]
                diag[j, a, b] += mj[a, b]
                off[p, a, b] += mo[a, b]


def assemble_modes(pi, pj, sep, dist, coef, dof, rate_xy, rate_zy, diag, off, rhs) -> None:
    """Add every pair's resistance: i-i and j-j blocks to ``diag`` (n, dof, dof), the i-j block to
    ``off`` (m, dof, dof) (j-i is its transpose), and ``-M U_inf`` to ``rhs`` (n * dof,).
    Pairs with all three ``beta`` zero are skipped.

    With several numba threads and enough pairs, :func:`_assemble_parallel`; else the sequential
    loop :func:`_assemble_sequential` (no scratch arrays). Both give the same bits."""
    if get_num_threads() > 1 and pi.shape[0] >= 2 * CHUNK:
        _assemble_parallel(pi, pj, sep, dist, coef, dof, rate_xy, rate_zy, diag, off, rhs)
    else:
        _assemble_sequential(pi, pj, sep, dist, coef, dof, rate_xy, rate_zy, diag, off, rhs)


@njit(parallel=True, cache=True)
def _assemble_parallel(pi, pj, sep, dist, coef, dof, rate_xy, rate_zy, diag, off, rhs):
    """:func:`assemble_modes` in parallel and race-free: the pairs' blocks are computed chunk by
    chunk, then every particle adds its pairs' blocks in ascending pair order (the order of a
    sequential loop over the pairs, so the sums are bit-identical to it whatever the thread count)."""
    m, n = pi.shape[0], diag.shape[0]
    own = np.empty((m, 2, dof, dof))
    vec = np.empty((m, 2, dof))
    bounds = chunk_bounds(m, CHUNK)
    for c in prange(bounds.shape[0] - 1):
        mo = np.empty((dof, dof))
        for p in range(bounds[c], bounds[c + 1]):
            if not _skip(coef, p):
                _pair_blocks(p, pi, pj, sep, dist, coef, dof, rate_xy, rate_zy, mo, off, own, vec)
    inc_ptr, inc_pair = incidence(pi, pj, n)
    for i in prange(n):
        for e in range(inc_ptr[i], inc_ptr[i + 1]):
            p = inc_pair[e]
            if _skip(coef, p):
                continue
            side = 0 if pi[p] == i else 1
            for a in range(dof):
                rhs[i * dof + a] -= vec[p, side, a]
                for b in range(dof):
                    diag[i, a, b] += own[p, side, a, b]


@njit(inline="always")
def _range_forces(p0, p1, pi, pj, sep, dist, coef, dof, rate_xy, rate_zy, vel, force_i):
    """Pairs ``p0 .. p1-1``: their forces on i added to ``force_i``; returns their dissipated power
    and stresslet sum ``(diss, s_xx, s_yy, s_zz, s_xy, s_xz, s_yz)``, summed in pair order in
    scalars. In closed form: the mode velocities ``v_X = n.dU + l n.E.n``,
    ``v_Y = P dU + c_i n x Omega_i + c_j n x Omega_j + l P E n`` (``dU = U_j - U_i``, ``v_Y`` is
    normal to ``n``), ``v_R = P (Omega_i - Omega_j)``; the force on i is ``F = bx v_X n + by v_Y``,
    the stresslet ``sym(F (x) l n)``, the power ``bx v_X^2 + by |v_Y|^2 + br |v_R|^2``."""
    diss = sxx = syy = szz = sxy = sxz = syz = 0.0
    for p in range(p0, p1):
        bx, by, br = coef[p, 0], coef[p, 1], coef[p, 2]
        if bx == 0.0 and by == 0.0 and br == 0.0:
            continue
        ci, cj = coef[p, 3], coef[p, 4]
        i, j = pi[p], pj[p]
        r = dist[p]
        nx, ny, nz = sep[p, 0] / r, sep[p, 1] / r, sep[p, 2] / r
        ell = ci + cj
        enx = 0.5 * rate_xy * ny
        eny = 0.5 * (rate_xy * nx + rate_zy * nz)
        enz = 0.5 * rate_zy * ny
        nen = nx * enx + ny * eny + nz * enz
        dx, dy, dz = vel[j, 0] - vel[i, 0], vel[j, 1] - vel[i, 1], vel[j, 2] - vel[i, 2]
        ndu = nx * dx + ny * dy + nz * dz
        vx = ndu + ell * nen
        y0 = dx - ndu * nx + ell * (enx - nen * nx)
        y1 = dy - ndu * ny + ell * (eny - nen * ny)
        y2 = dz - ndu * nz + ell * (enz - nen * nz)
        vr2 = 0.0
        if dof == 6:
            wx = ci * vel[i, 3] + cj * vel[j, 3]
            wy = ci * vel[i, 4] + cj * vel[j, 4]
            wz = ci * vel[i, 5] + cj * vel[j, 5]
            y0 += ny * wz - nz * wy
            y1 += nz * wx - nx * wz
            y2 += nx * wy - ny * wx
            if br != 0.0:
                ox, oy, oz = vel[i, 3] - vel[j, 3], vel[i, 4] - vel[j, 4], vel[i, 5] - vel[j, 5]
                no = nx * ox + ny * oy + nz * oz
                vr2 = (ox - no * nx) ** 2 + (oy - no * ny) ** 2 + (oz - no * nz) ** 2
        f0 = bx * vx * nx + by * y0
        f1 = bx * vx * ny + by * y1
        f2 = bx * vx * nz + by * y2
        force_i[p, 0] += f0
        force_i[p, 1] += f1
        force_i[p, 2] += f2
        d0, d1, d2 = ell * nx, ell * ny, ell * nz
        sxx += f0 * d0
        syy += f1 * d1
        szz += f2 * d2
        sxy += 0.5 * (f0 * d1 + f1 * d0)
        sxz += 0.5 * (f0 * d2 + f2 * d0)
        syz += 0.5 * (f1 * d2 + f2 * d1)
        diss += bx * vx * vx + by * (y0 * y0 + y1 * y1 + y2 * y2) + br * vr2
    return diss, sxx, syy, szz, sxy, sxz, syz


@njit(inline="always")
def _add_stresslet(stress, t):
    """Add the sums ``t`` of :func:`_range_forces` to the symmetric ``stress`` (3, 3)."""
    stress[0, 0] += t[1]
    stress[1, 1] += t[2]
    stress[2, 2] += t[3]
    stress[0, 1] += t[4]
    stress[1, 0] += t[4]
    stress[0, 2] += t[5]
    stress[2, 0] += t[5]
    stress[1, 2] += t[6]
    stress[2, 1] += t[6]


@njit(cache=True)
def _forces_sequential(pi, pj, sep, dist, coef, dof, rate_xy, rate_zy, vel, stress, force_i):
    """:func:`mode_forces` in one thread, the same chunks summed in the same order (the same bits)."""
    bounds = chunk_bounds(pi.shape[0], CHUNK)
    diss = 0.0
    for c in range(bounds.shape[0] - 1):
        t = _range_forces(bounds[c], bounds[c + 1], pi, pj, sep, dist, coef, dof, rate_xy, rate_zy, vel, force_i)
        diss += t[0]
        _add_stresslet(stress, t)
    return diss


@njit(parallel=True, cache=True)
def _forces_parallel(pi, pj, sep, dist, coef, dof, rate_xy, rate_zy, vel, stress, force_i):
    """:func:`mode_forces` with the chunks in parallel, their sums then added in chunk order."""
    bounds = chunk_bounds(pi.shape[0], CHUNK)
    nc = bounds.shape[0] - 1
    part = np.zeros((nc, 7))
    for c in prange(nc):
        t = _range_forces(bounds[c], bounds[c + 1], pi, pj, sep, dist, coef, dof, rate_xy, rate_zy, vel, force_i)
        for k in range(7):
            part[c, k] = t[k]
    diss = 0.0
    for c in range(nc):
        diss += part[c, 0]
        _add_stresslet(stress, part[c])
    return diss


def mode_forces(pi, pj, sep, dist, coef, dof, rate_xy, rate_zy, vel, stress, force_i) -> float:
    """Pair forces, stresslets and dissipation from the solved non-affine velocities ``vel`` (n, dof).

    Adds ``sym(F_i (x) l n)`` (``l = c_i + c_j``, see the module docstring) to ``stress`` (3, 3)
    (divide by the volume outside), adds the force on i to ``force_i`` (m, 3) (the force on j is
    its negative) and returns the dissipated power ``sum_k beta_k v_k^2`` in total velocities.
    Pairs with all three ``beta`` zero are skipped. Sums run over fixed chunks of pairs, added in
    chunk order: the same bits whatever the thread count (:func:`_forces_parallel` with several
    numba threads and enough pairs, else :func:`_forces_sequential`)."""
    kernel = _forces_parallel if get_num_threads() > 1 and pi.shape[0] >= 2 * CHUNK else _forces_sequential
    return kernel(pi, pj, sep, dist, coef, dof, rate_xy, rate_zy, vel, stress, force_i)


def mode_matrix_np(sep, coef, dof=6) -> np.ndarray:
    """Numpy twin of the pair resistance built by :func:`assemble_modes`: ``M`` (2 dof, 2 dof)
    from explicit mode vectors, for ``coef = (beta_X, beta_Y, beta_R, c_i, c_j)``."""
    sep = np.asarray(sep, dtype=float)
    n = sep / np.linalg.norm(sep)
    bx, by, br, ci, cj = coef
    proj = np.eye(3) - np.outer(n, n)
    cross = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
    zero = np.zeros((3, 3))
    gx = np.concatenate([-n, np.zeros(3), n, np.zeros(3)])[None, :]
    gy = np.hstack([-proj, ci * cross, proj, cj * cross])
    gr = np.hstack([zero, proj, zero, -proj])
    m = bx * gx.T @ gx + by * gy.T @ gy + br * gr.T @ gr
    if dof == 3:
        keep = [0, 1, 2, 6, 7, 8]
        m = m[np.ix_(keep, keep)]
    return m

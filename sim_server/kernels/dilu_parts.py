"""D-ILU(0) PCG on several cores: the same incomplete factor, in an order whose sweeps run in parallel.

The forward and backward sweeps of :mod:`.dilu` are sequential by nature: row ``i`` needs every
lower row it is paired with. With ``parts`` > 1 the particles are ordered so that the rows fall
into *levels*, each level into ``parts`` *ranges* with no pair between two ranges of one level
(:func:`slab_levels`): the box is cut into ``parts`` slabs along x; the particles of a slab that
pair with no other slab's particle form its range of level 0; of each pair across a slab
boundary, the particle on the right goes up a level, and so on (the few left form one last
range). A sweep then walks the levels in order and the ranges of a level at once, one per thread.
No pair of ``A`` is dropped: the preconditioner is the D-ILU(0) of :mod:`.dilu` in this order
(reverse Cuthill-McKee inside every range), and the PCG is :func:`.dilu.pcg_dilu` step for step.
The backward sweep gathers row by row over the upper blocks (:func:`upper_rows`) instead of
scattering column by column, so no two threads write the same entry.

Determinism: every sum runs in an order fixed by the ordering and ``parts`` alone, never by the
threads' timing or count: a range's rows are sequential, and dot products are range-by-range
partial sums added in range order. So a solve is bit-identical run to run, and for a given
``parts`` whatever ``numba.get_num_threads()`` is. Other orderings (``parts`` = 1: plain reverse
Cuthill-McKee) give other, equally valid preconditioners; the solutions agree to the tolerance.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from .blocks import block_matvec
from .dilu import (_lower_tri_mul, _unit_lower_mul, column_ptr, deflated_residual, deflated_start, factor_rows,
                   forward_rows, gather_row_6, pair_rows)


def slab_levels(x: np.ndarray, box_x: float, pi: np.ndarray, pj: np.ndarray, sep_x: np.ndarray,
                rank: np.ndarray, parts: int, max_levels: int = 6):
    """The parallel ordering (module docstring) of ``n`` particles at x-positions ``x`` in
    ``[0, box_x)`` for the listed pairs ``pi, pj`` (``sep_x = x_j - x_i``, minimum image).

    Returns ``perm`` (n,) (new row -> particle), ``bounds`` (levels * parts + 1,) the row ranges,
    level by level, and the number of levels; ``rank`` (n,) orders the particles inside a range."""
    n = x.shape[0]
    slab = np.minimum((np.mod(x, box_x) / box_x * parts).astype(np.int64), parts - 1)
    remaining = np.ones(n, bool)
    level = np.zeros(n, np.int64)
    group = slab.copy()
    lev = 0
    while remaining.any():
        both = remaining[pi] & remaining[pj]
        cross = both & (slab[pi] != slab[pj])
        up = np.zeros(n, bool)
        up[np.where(sep_x > 0.0, pj, pi)[cross]] = True
        if lev == max_levels - 1 and up.any():  # what is left forms one sequential range
            group[remaining] = 0
            up[:] = False
        current = remaining & ~up
        level[current] = lev
        remaining = up
        lev += 1
    perm = np.lexsort((rank, group, level)).astype(np.int64)
    key = level * parts + group
    counts = np.bincount(key, minlength=lev * parts)
    bounds = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return perm, bounds, lev


@njit(cache=True)
def upper_rows(lo_ptr, lo_col, lhat):
    """Row ``k``'s upper blocks, stored in the order the backward sweep reads them:
    ``lup[e] = Lhat_ik^T`` for the rows ``i = up_row[e] > k`` paired with ``k``,
    ``e = up_ptr[k] .. up_ptr[k+1]-1`` (ascending ``i``)."""
    n, m, d = lo_ptr.shape[0] - 1, lo_col.shape[0], lhat.shape[1]
    up_ptr = column_ptr(lo_col, n)
    fill = up_ptr[:-1].copy()
    up_row = np.empty(m, np.int64)
    lup = np.empty_like(lhat)
    for i in range(n):
        for q in range(lo_ptr[i], lo_ptr[i + 1]):
            e = fill[lo_col[q]]
            fill[lo_col[q]] += 1
            up_row[e] = i
            for a in range(d):
                for b in range(d):
                    lup[e, b, a] = lhat[q, a, b]
    return up_ptr, up_row, lup


#: a level's ranges run in parallel only with at least this many rows per range on average: a
#: parallel region costs about as much as sweeping 100-200 rows (10-20 us with sleeping threads)
MIN_PARALLEL_ROWS = 128


@njit(cache=True)
def _wide(bounds, lev, parts):
    """Whether level ``lev`` has enough rows to be worth its threads."""
    return bounds[(lev + 1) * parts] - bounds[lev * parts] >= MIN_PARALLEL_ROWS * parts


@njit(parallel=True, cache=True)
def factor_levels(diag, off, pi, lo_ptr, lo_col, lo_pair, chol, cinv, lhat, khat, bounds, parts):
    """:func:`.dilu.factor_rows` level by level, the ranges of a level at once; the first bad row
    (in range order), or -1."""
    nr = bounds.shape[0] - 1
    bad = np.empty(nr, np.int64)
    for lev in range(nr // parts):
        for c in prange(parts):
            g = lev * parts + c
            bad[g] = factor_rows(diag, off, pi, lo_ptr, lo_col, lo_pair, chol, cinv, lhat, khat,
                                 bounds[g], bounds[g + 1])
    for g in range(nr):
        if bad[g] >= 0:
            return bad[g]
    return -1


@njit(cache=True)
def _backward_range(r0, r1, d, up_ptr, up_row, lup, r, y):
    """Rows ``r1-1 .. r0`` of ``(I + Lhat^T) y = r``, gathering over their upper blocks (the
    higher rows solved already): each block's product summed, then subtracted, in the order of
    the upper lists."""
    if d == 6:
        for k in range(r1 - 1, r0 - 1, -1):
            gather_row_6(up_ptr, up_row, lup, r, y, k)
        return
    for k in range(r1 - 1, r0 - 1, -1):
        for b in range(d):
            acc = r[k * d + b]
            for e in range(up_ptr[k], up_ptr[k + 1]):
                i = up_row[e] * d
                s = 0.0
                for a in range(d):
                    s += lup[e, b, a] * y[i + a]
                acc -= s
            y[k * d + b] = acc


@njit(parallel=True, cache=True)
def forward_levels(lo_ptr, lo_col, lhat, r, y, bounds, parts):
    """Solve ``(I + Lhat) y = r``, levels ascending, the ranges of a level at once."""
    for lev in range((bounds.shape[0] - 1) // parts):
        for c in prange(parts):
            g = lev * parts + c
            forward_rows(lo_ptr, lo_col, lhat, r, y, bounds[g], bounds[g + 1])  # lower rows solved already


@njit(parallel=True, cache=True)
def backward_levels(up_ptr, up_row, lup, r, y, bounds, parts):
    """Solve ``(I + Lhat^T) y = r``, levels descending, the ranges of a level at once."""
    d = lup.shape[1]
    for lev in range((bounds.shape[0] - 1) // parts - 1, -1, -1):
        for c in prange(parts):
            g = lev * parts + c
            _backward_range(bounds[g], bounds[g + 1], d, up_ptr, up_row, lup, r, y)


@njit(cache=True)
def _sum_ordered(part):
    acc = 0.0
    for g in range(part.shape[0]):
        acc += part[g]
    return acc


@njit(cache=True)
def dot_ranges(a, b, bounds, d):
    """``a . b`` as range-by-range partial sums added in range order (deterministic; a dot product
    is too short for a parallel region)."""
    acc = 0.0
    for g in range(bounds.shape[0] - 1):
        s = 0.0
        for k in range(bounds[g] * d, bounds[g + 1] * d):
            s += a[k] * b[k]
        acc += s
    return acc


@njit(cache=True)
def _cgb_range(g, up_ptr, up_row, lup, rp, beta, first, p, t, bounds):
    """Range ``g`` of :func:`_cg_backward`."""
    d = lup.shape[1]
    for e in range(bounds[g] * d, bounds[g + 1] * d):
        p[e] = rp[e] if first else rp[e] + beta * p[e]
    _backward_range(bounds[g], bounds[g + 1], d, up_ptr, up_row, lup, p, t)


@njit(parallel=True, cache=True)
def _cg_backward(up_ptr, up_row, lup, rp, beta, first, p, t, bounds, parts):
    """``p = rp + beta p`` (``rp`` when ``first``) and ``t = Phat^-T p``, levels descending."""
    for lev in range((bounds.shape[0] - 1) // parts - 1, -1, -1):
        if _wide(bounds, lev, parts):
            for c in prange(parts):
                _cgb_range(lev * parts + c, up_ptr, up_row, lup, rp, beta, first, p, t, bounds)
        else:
            for c in range(parts):
                _cgb_range(lev * parts + c, up_ptr, up_row, lup, rp, beta, first, p, t, bounds)


@njit(cache=True)
def _cgf_range(g, lo_ptr, lo_col, lhat, khat, p, t, u, z, q, part, bounds):
    """Range ``g`` of :func:`_cg_forward`."""
    d = lhat.shape[1]
    r0, r1 = bounds[g], bounds[g + 1]
    for i in range(r0, r1):
        for a in range(d):
            s = p[i * d + a]
            for b in range(d):
                s -= khat[i, a, b] * t[i * d + b]
            u[i * d + a] = s
    forward_rows(lo_ptr, lo_col, lhat, u, z, r0, r1)
    acc = 0.0
    for e in range(r0 * d, r1 * d):
        q[e] = z[e] + t[e]
        acc += p[e] * q[e]
    part[g] = acc


@njit(parallel=True, cache=True)
def _cg_forward(lo_ptr, lo_col, lhat, khat, p, t, u, z, q, part, bounds, parts):
    """``z = Phat^-1 (p - Khat t)``, ``q = z + t``, levels ascending; ``part[g]`` gets range
    ``g``'s share of ``p . q``."""
    for lev in range((bounds.shape[0] - 1) // parts):
        if _wide(bounds, lev, parts):
            for c in prange(parts):
                _cgf_range(lev * parts + c, lo_ptr, lo_col, lhat, khat, p, t, u, z, q, part, bounds)
        else:
            for c in range(parts):
                _cgf_range(lev * parts + c, lo_ptr, lo_col, lhat, khat, p, t, u, z, q, part, bounds)


@njit(cache=True)
def _cg_update(alpha, p, q, y, rp, part, bounds, d):
    """``y += alpha p``, ``rp -= alpha q``; ``part[g]`` gets range ``g``'s share of ``rp . rp``
    (sequential: three vector updates are too short for a parallel region)."""
    for g in range(bounds.shape[0] - 1):
        acc = 0.0
        for k in range(bounds[g] * d, bounds[g + 1] * d):
            y[k] += alpha * p[k]
            rp[k] -= alpha * q[k]
            acc += rp[k] * rp[k]
        part[g] = acc


@njit(cache=True)
def pcg_dilu_levels(diag, off, pi, pj, lo_ptr, lo_col, up_ptr, up_row, lup, chol, cinv, lhat, khat,
                    bounds, parts, b, x, tol, max_iter, zt, c, einv):
    """:func:`.dilu.pcg_dilu` (same preconditioner form, deflation, stopping rule and return
    value) with level-scheduled sweeps and range-ordered dot products (module docstring)."""
    size = b.shape[0]
    d = diag.shape[1]
    r = np.empty(size)
    rp = np.empty(size)
    p = np.empty(size)
    q = np.empty(size)
    t = np.empty(size)
    u = np.empty(size)
    z = np.empty(size)
    y = np.empty(size)
    w = np.empty(size)
    kz = zt.shape[1]
    part = np.empty(bounds.shape[0] - 1)
    bnorm = np.sqrt(dot_ranges(b, b, bounds, d))
    if bnorm == 0.0:
        x[:] = 0.0
        return 0, 0.0
    target = tol * bnorm
    it = 0
    while True:
        block_matvec(diag, off, pi, pj, x, q)
        for k in range(size):
            r[k] = b[k] - q[k]
        rnorm = np.sqrt(dot_ranges(r, r, bounds, d))
        if rnorm <= target or it >= max_iter:
            break
        _lower_tri_mul(cinv, r, u, False)
        forward_levels(lo_ptr, lo_col, lhat, u, rp, bounds, parts)
        guard = 2.0 * target * np.sqrt(dot_ranges(rp, rp, bounds, d)) / rnorm
        if kz == 0:
            y[:] = 0.0
        else:
            deflated_start(einv, zt, c, rp, y)
        rr = dot_ranges(rp, rp, bounds, d)
        beta = 0.0
        first = True
        src = rp
        while it < max_iter:
            it += 1
            if kz > 0:
                deflated_residual(einv, zt, c, rp, w)
                src = w
            _cg_backward(up_ptr, up_row, lup, src, beta, first, p, t, bounds, parts)
            _cg_forward(lo_ptr, lo_col, lhat, khat, p, t, u, z, q, part, bounds, parts)
            first = False
            alpha = rr / _sum_ordered(part)
            _cg_update(alpha, p, q, y, rp, part, bounds, d)
            rr_new = _sum_ordered(part)
            if np.sqrt(rr_new) <= guard:
                _unit_lower_mul(lo_ptr, lo_col, lhat, rp, u)
                _lower_tri_mul(chol, u, t, False)
                true = np.sqrt(dot_ranges(t, t, bounds, d))
                if true <= target:
                    break
                guard = np.sqrt(rr_new) * target / true
            beta = rr_new / rr
            rr = rr_new
        backward_levels(up_ptr, up_row, lup, y, t, bounds, parts)
        _lower_tri_mul(cinv, t, u, True)
        for k in range(size):
            x[k] += u[k]
    if rnorm <= target:
        return it, rnorm / bnorm
    return -max(it, 1), rnorm / bnorm


def factor_levels_all(diag, off, pi, pj, bounds, parts: int):
    """The factor and row structures :func:`pcg_dilu_levels` needs, or None if a pivot is not
    positive definite: ``(lo_ptr, lo_col, up_ptr, up_row, lup, chol, cinv, lhat, khat)``."""
    n = diag.shape[0]
    lo_ptr, lo_col, lo_pair = pair_rows(pi, pj, n)
    chol, cinv, khat = np.empty_like(diag), np.empty_like(diag), np.empty_like(diag)
    lhat = np.empty_like(off)
    if factor_levels(diag, off, pi, lo_ptr, lo_col, lo_pair, chol, cinv, lhat, khat, bounds, parts) >= 0:
        return None
    up_ptr, up_row, lup = upper_rows(lo_ptr, lo_col, lhat)
    return lo_ptr, lo_col, up_ptr, up_row, lup, chol, cinv, lhat, khat

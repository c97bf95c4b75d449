"""Block incomplete factorisation over the pair graph: D-ILU(0), and the PCG that uses it.

For the block-sparse symmetric matrix ``A = D_A + L + L^T`` of :mod:`.blocks` (``L`` the strictly
lower blocks ``A_ik``, ``k < i``, of the listed pairs), the preconditioner is

    ``M = P D^-1 P^T``,  ``P = D + L``,  ``D_i = A_ii - sum_{k < i, k ~ i} A_ik D_k^-1 A_ki``,

the block incomplete Cholesky with no fill whose off-diagonal blocks are those of ``A`` (the
"diagonal" ILU(0)): ``diag(M) = diag(A)`` block by block and ``M`` has ``A``'s sparsity. It is
exact when the pair graph has no cycles; in a packing it drops the fill of the graph's triangles.
The pivots ``D_i`` stay symmetric positive definite for block diagonally dominant matrices (Stokes
drag plus lubrication / springs, whose pair blocks subtract what they add to the diagonal); if one
is not, :func:`dilu_factor` says so and the caller falls back to block Jacobi.

Because ``P`` keeps ``A``'s off-diagonal blocks, the PCG runs with Eisenstat's trick, on the
system scaled to unit pivots (``D_i = C_i C_i^T``, ``S = blockdiag(C)``, ``Phat = I + Lhat`` with
``Lhat = S^-1 L S^-T``): plain CG on ``A' = Phat^-1 S^-1 A S^-T Phat^-T``, where
``A' v = t + Phat^-1 (v - Khat t)``, ``t = Phat^-T v``, ``Khat = 2 I - S^-1 D_A S^-T``. An
iteration is one forward and one backward sweep over the pairs plus one block-diagonal product —
about the cost of one mat-vec — instead of a mat-vec plus two sweeps.

Storage: the pairs are grouped by row (:func:`pair_rows`): row ``i``'s pairs with a lower
particle ``k < i`` are ``q = lo_ptr[i] .. lo_ptr[i+1]-1`` (``lo_col[q] = k``), and ``lhat[q]``
holds the scaled block ``Lhat_ik``; the upper blocks are their transposes, used column-wise (so
each block is stored once). Pair orientation is free: the ``(pi[p], pj[p])`` block is ``off[p]``,
the other one its transpose. :mod:`.dilu_modes` runs the same PCG without ``lhat``, from the pair
blocks' mode form (8 numbers a pair) and the pivot factors: what the engine uses for 6 x 6 blocks
on one thread.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .blocks import _col6, _row6, block_apply, block_matvec

@njit(cache=True)
def pair_rows(pi, pj, n):
    """Group the pairs by row (module docstring); returns ``lo_ptr, lo_col, lo_pair``: row ``i``'s
    pairs ``lo_pair[lo_ptr[i]:lo_ptr[i+1]]`` (ascending) with their lower particle ``lo_col``."""
    m = pi.shape[0]
    lo_ptr = np.zeros(n + 1, np.int64)
    for p in range(m):
        lo_ptr[max(pi[p], pj[p]) + 1] += 1
    for i in range(n):
        lo_ptr[i + 1] += lo_ptr[i]
    fill = lo_ptr[:-1].copy()
    lo_col = np.empty(m, np.int64)
    lo_pair = np.empty(m, np.int64)
    for p in range(m):
        hi = max(pi[p], pj[p])
        q = fill[hi]
        fill[hi] += 1
        lo_col[q] = min(pi[p], pj[p])
        lo_pair[q] = p
    return lo_ptr, lo_col, lo_pair


@njit(inline="always")
def _chol_inv(s, lch, linv):
    """``s = lch lch^T`` and ``linv = lch^-1`` (lower triangular, d x d); False if ``s`` is not
    positive definite."""
    d = s.shape[0]
    lch[:, :] = 0.0
    linv[:, :] = 0.0
    for a in range(d):
        acc = s[a, a]
        for c in range(a):
            acc -= lch[a, c] * lch[a, c]
        if not acc > 0.0:
            return False
        lch[a, a] = np.sqrt(acc)
        for b in range(a + 1, d):
            acc2 = s[b, a]
            for c in range(a):
                acc2 -= lch[b, c] * lch[a, c]
            lch[b, a] = acc2 / lch[a, a]
    for a in range(d):
        linv[a, a] = 1.0 / lch[a, a]
        for b in range(a + 1, d):
            acc = 0.0
            for c in range(a, b):
                acc -= lch[b, c] * linv[c, a]
            linv[b, a] = acc / lch[b, b]
    return True


@njit(cache=True)
def dilu_factor(diag, off, pi, lo_ptr, lo_col, lo_pair, chol, cinv, lhat, khat):
    """The D-ILU(0) of ``A`` in unit-pivot form over all rows (:func:`factor_rows`); returns the
    first row whose pivot is not positive definite, or -1."""
    return factor_rows(diag, off, pi, lo_ptr, lo_col, lo_pair, chol, cinv, lhat, khat, 0, diag.shape[0])


@njit(inline="always")
def _scaled_lower(blk, forward, lk, w, d):
    """``w = A_ik C_k^-T``, with ``A_ik = blk`` (``forward``) or ``blk^T``, ``lk = C_k^-1``."""
    if forward:
        for a in range(d):
            for b in range(d):
                acc = 0.0
                for c in range(b + 1):
                    acc += blk[a, c] * lk[b, c]
                w[a, b] = acc
    else:
        for a in range(d):
            for b in range(d):
                acc = 0.0
                for c in range(b + 1):
                    acc += blk[c, a] * lk[b, c]
                w[a, b] = acc


@njit(inline="always")
def _left_scale(li, w, t, d):
    """``w = C_i^-1 w`` in place (``li = C_i^-1``, lower triangular; ``t`` scratch)."""
    t[:, :] = w
    for a in range(d):
        for b in range(d):
            acc = 0.0
            for c in range(a + 1):
                acc += li[a, c] * t[c, b]
            w[a, b] = acc


@njit(inline="always")
def _factor_row_d(i, diag, off, pi, lo_ptr, lo_col, lo_pair, chol, cinv, lhat, khat, s, t, d):
    """Row ``i`` of :func:`factor_rows` from the pivots of its lower neighbours as they stand:
    ``chol[i]``, ``cinv[i]``, ``khat[i]`` and ``lhat`` of its lower pairs; False if the pivot is not
    positive definite."""
    s[:, :] = diag[i]
    for q in range(lo_ptr[i], lo_ptr[i + 1]):
        p = lo_pair[q]
        w = lhat[q]  # W = A_ik C_k^-T, with A_ik = off[p] if pi[p] == i else off[p]^T
        _scaled_lower(off[p], pi[p] == i, cinv[lo_col[q]], w, d)
        for a in range(d):  # s -= W W^T, upper triangle
            for b in range(a, d):
                acc = 0.0
                for c in range(d):
                    acc += w[a, c] * w[b, c]
                s[a, b] -= acc
    for a in range(d):
        for b in range(a + 1, d):
            s[b, a] = s[a, b]
    li = cinv[i]
    if not _chol_inv(s, chol[i], li):
        return False
    for q in range(lo_ptr[i], lo_ptr[i + 1]):  # lhat = C_i^-1 W
        _left_scale(li, lhat[q], t, d)
    di = diag[i]
    for a in range(d):
        for b in range(d):
            acc = 0.0
            for c in range(a + 1):
                acc += li[a, c] * di[c, b]
            t[a, b] = acc
    for a in range(d):
        for b in range(d):
            acc = 0.0
            for c in range(b + 1):
                acc += t[a, c] * li[b, c]
            khat[i, a, b] = (2.0 if a == b else 0.0) - acc
    return True


@njit(inline="always")
def _lower_row6(m, b, y0, y1, y2, y3, y4, y5):
    """``sum_{c <= b} m[b, c] y_c`` for a 6 x 6 ``m`` (its lower triangle), summed in index order."""
    acc = m[b, 0] * y0
    if b >= 1:
        acc += m[b, 1] * y1
    if b >= 2:
        acc += m[b, 2] * y2
    if b >= 3:
        acc += m[b, 3] * y3
    if b >= 4:
        acc += m[b, 4] * y4
    if b >= 5:
        acc += m[b, 5] * y5
    return acc


@njit(inline="always")
def _scaled_lower_6(blk, forward, lk, w):
    """``w = A_ik C_k^-T`` for 6 x 6 blocks (``A_ik = blk`` when ``forward``, else ``blk^T``;
    ``lk = C_k^-1``), each of the block's rows held in scalars."""
    for a in range(6):
        if forward:
            y0, y1, y2, y3, y4, y5 = blk[a, 0], blk[a, 1], blk[a, 2], blk[a, 3], blk[a, 4], blk[a, 5]
        else:
            y0, y1, y2, y3, y4, y5 = blk[0, a], blk[1, a], blk[2, a], blk[3, a], blk[4, a], blk[5, a]
        for b in range(6):
            w[a, b] = _lower_row6(lk, b, y0, y1, y2, y3, y4, y5)


@njit(inline="always")
def _subtract_outer_6(s, w):
    """``s -= W W^T`` on the upper triangle of the 6 x 6 ``s``."""
    for a in range(6):
        y0, y1, y2, y3, y4, y5 = w[a, 0], w[a, 1], w[a, 2], w[a, 3], w[a, 4], w[a, 5]
        for b in range(a, 6):
            s[a, b] -= w[b, 0] * y0 + w[b, 1] * y1 + w[b, 2] * y2 + w[b, 3] * y3 + w[b, 4] * y4 + w[b, 5] * y5


@njit(inline="always")
def _pivot_6(i, diag, chol, cinv, khat, s, t):
    """Row ``i``'s pivot from ``s`` (its upper triangle, ``A_ii - sum W W^T``): ``chol[i]``,
    ``cinv[i]`` and ``khat[i] = 2 I - C_i^-1 A_ii C_i^-T``; False if it is not positive definite."""
    for a in range(6):
        for b in range(a + 1, 6):
            s[b, a] = s[a, b]
    li = cinv[i]
    if not _chol_inv(s, chol[i], li):
        return False
    di = diag[i]
    for b in range(6):  # t = C_i^-1 A_ii
        y0, y1, y2, y3, y4, y5 = di[0, b], di[1, b], di[2, b], di[3, b], di[4, b], di[5, b]
        for a in range(6):
            t[a, b] = _lower_row6(li, a, y0, y1, y2, y3, y4, y5)
    for a in range(6):  # khat = 2 I - t C_i^-T
        y0, y1, y2, y3, y4, y5 = t[a, 0], t[a, 1], t[a, 2], t[a, 3], t[a, 4], t[a, 5]
        for b in range(6):
            khat[i, a, b] = (2.0 if a == b else 0.0) - _lower_row6(li, b, y0, y1, y2, y3, y4, y5)
    return True


@njit(inline="always")
def _factor_row_6(i, diag, off, pi, lo_ptr, lo_col, lo_pair, chol, cinv, lhat, khat, s, t):
    """:func:`_factor_row_d` for 6 x 6 blocks, each block's row or column held in scalars (the
    same sums in the same order)."""
    s[:, :] = diag[i]
    for q in range(lo_ptr[i], lo_ptr[i + 1]):
        p = lo_pair[q]
        w = lhat[q]
        _scaled_lower_6(off[p], pi[p] == i, cinv[lo_col[q]], w)
        _subtract_outer_6(s, w)
    if not _pivot_6(i, diag, chol, cinv, khat, s, t):
        return False
    li = cinv[i]
    for q in range(lo_ptr[i], lo_ptr[i + 1]):  # lhat = C_i^-1 W
        w = lhat[q]
        for b in range(6):
            y0, y1, y2, y3, y4, y5 = w[0, b], w[1, b], w[2, b], w[3, b], w[4, b], w[5, b]
            for a in range(6):
                w[a, b] = _lower_row6(li, a, y0, y1, y2, y3, y4, y5)
    return True


@njit(inline="always")
def pivot_row_6(i, diag, off, pi, lo_ptr, lo_col, chol, cinv, khat, s, t, w):
    """Row ``i``'s pivot as :func:`_factor_row_6` forms it (pair ``q``'s block ``off[q]``: the pairs
    in row order), without the scaled blocks (``w`` scratch): for :mod:`.dilu_modes`."""
    s[:, :] = diag[i]
    for q in range(lo_ptr[i], lo_ptr[i + 1]):
        _scaled_lower_6(off[q], pi[q] == i, cinv[lo_col[q]], w)
        _subtract_outer_6(s, w)
    return _pivot_6(i, diag, chol, cinv, khat, s, t)


@njit(inline="always")
def _factor_rows_d(diag, off, pi, lo_ptr, lo_col, lo_pair, chol, cinv, lhat, khat, r0, r1, d):
    """:func:`factor_rows` with the block size ``d`` as an argument (constant where inlined)."""
    s = np.empty((d, d))
    t = np.empty((d, d))
    for i in range(r0, r1):
        if not _factor_row_d(i, diag, off, pi, lo_ptr, lo_col, lo_pair, chol, cinv, lhat, khat, s, t, d):
            return i
    return -1


@njit(inline="always")
def _factor_rows_6(diag, off, pi, lo_ptr, lo_col, lo_pair, chol, cinv, lhat, khat, r0, r1):
    """:func:`_factor_rows_d` with 6 x 6 blocks written out (:func:`_factor_row_6`)."""
    s = np.empty((6, 6))
    t = np.empty((6, 6))
    for i in range(r0, r1):
        if not _factor_row_6(i, diag, off, pi, lo_ptr, lo_col, lo_pair, chol, cinv, lhat, khat, s, t):
            return i
    return -1


@njit(cache=True)
def factor_rows(diag, off, pi, lo_ptr, lo_col, lo_pair, chol, cinv, lhat, khat, r0, r1):
    """The D-ILU(0) of ``A`` in unit-pivot form (module docstring): ``chol[i] = C_i`` with
    ``C_i C_i^T = D_i``, ``cinv[i] = C_i^-1``, ``lhat[q] = C_i^-1 A_ik C_k^-T`` for row ``i``'s
    pair ``q`` and ``khat[i] = 2 I - C_i^-1 A_ii C_i^-T``. With ``W = A_ik C_k^-T`` the pivot is
    ``D_i = A_ii - sum W W^T``. Rows ``r0 .. r1-1`` only (their lower pairs must lie in the same
    range: :mod:`.dilu_parts` factors disjoint ranges at once). Returns the first row whose pivot is
    not positive definite, or -1."""
    d = diag.shape[1]
    if d == 6:
        return _factor_rows_6(diag, off, pi, lo_ptr, lo_col, lo_pair, chol, cinv, lhat, khat, r0, r1)
    if d == 3:
        return _factor_rows_d(diag, off, pi, lo_ptr, lo_col, lo_pair, chol, cinv, lhat, khat, r0, r1, 3)
    return _factor_rows_d(diag, off, pi, lo_ptr, lo_col, lo_pair, chol, cinv, lhat, khat, r0, r1, d)


@njit(inline="always")
def _refactor_rows_d(diag, off, pi, lo_ptr, lo_col, lo_pair, up_ptr, up_q, q_row, rows, chol, cinv, lhat,
                     khat, d):
    s = np.empty((d, d))
    t = np.empty((d, d))
    for i in rows:
        if d == 6:
            ok = _factor_row_6(i, diag, off, pi, lo_ptr, lo_col, lo_pair, chol, cinv, lhat, khat, s, t)
        else:
            ok = _factor_row_d(i, diag, off, pi, lo_ptr, lo_col, lo_pair, chol, cinv, lhat, khat, s, t, d)
        if not ok:
            return i
        for u in range(up_ptr[i], up_ptr[i + 1]):  # the pairs (j, i), j > i: rescaled by the new C_i
            q = up_q[u]
            p = lo_pair[q]
            j = q_row[q]
            _scaled_lower(off[p], pi[p] == j, cinv[i], lhat[q], d)
            _left_scale(cinv[j], lhat[q], t, d)
    return -1


@njit(inline="always")
def column_ptr(lo_col, n):
    """``up_ptr`` (n + 1,): column ``k``'s pairs (``lo_col[q] = k``) are ``up_ptr[k] .. up_ptr[k+1]-1``
    of a list sorted by column."""
    up_ptr = np.zeros(n + 1, np.int64)
    for q in range(lo_col.shape[0]):
        up_ptr[lo_col[q] + 1] += 1
    for k in range(n):
        up_ptr[k + 1] += up_ptr[k]
    return up_ptr


@njit(cache=True)
def column_lists(lo_ptr, lo_col, n):
    """The column view of :func:`pair_rows`' lists that :func:`refactor_rows` needs: ``up_ptr``
    (n + 1,) and ``up_q``, the pairs ``q`` with ``lo_col[q] = k`` at ``up_q[up_ptr[k]:up_ptr[k+1]]``
    (ascending), and ``q_row`` (the row of each pair). A counting sort (twin:
    :func:`column_lists_np`)."""
    m = lo_col.shape[0]
    up_ptr = column_ptr(lo_col, n)
    fill = up_ptr[:-1].copy()
    up_q = np.empty(m, np.int64)
    for q in range(m):  # ascending q within each column
        k = lo_col[q]
        up_q[fill[k]] = q
        fill[k] += 1
    q_row = np.empty(m, np.int64)
    for i in range(n):
        for q in range(lo_ptr[i], lo_ptr[i + 1]):
            q_row[q] = i
    return up_ptr, up_q, q_row


def column_lists_np(lo_ptr: np.ndarray, lo_col: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Numpy twin of :func:`column_lists` (a stable argsort)."""
    up_ptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(lo_col, minlength=n), out=up_ptr[1:])
    return up_ptr, np.argsort(lo_col, kind="stable"), np.repeat(np.arange(n, dtype=np.int64), np.diff(lo_ptr))


@njit(inline="always")
def _refresh_block(src, s, dst, k):
    """Copy block ``src[s]`` into ``dst[k]`` where they differ; whether any entry did."""
    changed = False
    for a in range(dst.shape[1]):
        for b in range(dst.shape[2]):
            v = src[s, a, b]
            if v != dst[k, a, b]:
                dst[k, a, b] = v
                changed = True
    return changed


@njit(cache=True)
def changed_rows(src_diag, perm, src_off, act, diag, off, pi, pj, lo_col, q_row):
    """Bring the ordered system ``(diag, off)`` (row ``i`` is particle ``perm[i]``, pair ``q`` is
    ``act[q]``; ``pi, pj`` in the new order) up to the blocks ``src_diag``, ``src_off``, copying only
    those that differ, and return the rows :func:`refactor_rows` must factorise again (ascending):
    those whose diagonal block or a pair's block (at the pair's higher row) changed, and their
    later neighbours, whose pivots they feed (``q_row[q]`` of each pair with such a ``lo_col[q]``)."""
    n = diag.shape[0]
    changed = np.zeros(n, np.bool_)
    for i in range(n):
        if _refresh_block(src_diag, perm[i], diag, i):
            changed[i] = True
    for q in range(act.shape[0]):
        if _refresh_block(src_off, act[q], off, q):
            changed[max(pi[q], pj[q])] = True
    return _with_later_neighbours(changed, lo_col, q_row)


@njit(inline="always")
def _with_later_neighbours(changed, lo_col, q_row):
    """The rows marked in ``changed`` and their later neighbours (the rows ``q_row[q]`` of the pairs
    with ``lo_col[q]`` marked), ascending."""
    direct = changed.copy()
    for q in range(lo_col.shape[0]):
        if direct[lo_col[q]]:
            changed[q_row[q]] = True
    count = 0
    for i in range(changed.shape[0]):
        count += changed[i]
    rows = np.empty(count, np.int64)
    count = 0
    for i in range(changed.shape[0]):
        if changed[i]:
            rows[count] = i
            count += 1
    return rows


@njit(cache=True)
def changed_rows_listed(src_diag, src_off, src_pi, src_pj, listed, perm, inv, q_of, diag, off, lo_col, q_row):
    """:func:`changed_rows` when only the pairs ``listed`` (indices into the source pair list
    ``src_pi``, ``src_pj``, ``src_off``) can have changed: their blocks (pair ``q_of[p]`` of the
    ordered system, -1 when it is not there) and their particles' diagonal blocks (row ``inv[i]``
    holds particle ``i = perm[row]``) are compared and copied, and the rows to factorise again
    returned."""
    changed = np.zeros(diag.shape[0], np.bool_)
    for p in listed:
        ri, rj = inv[src_pi[p]], inv[src_pj[p]]
        q = q_of[p]
        if q >= 0 and _refresh_block(src_off, p, off, q):
            changed[max(ri, rj)] = True
        if _refresh_block(src_diag, perm[ri], diag, ri):
            changed[ri] = True
        if _refresh_block(src_diag, perm[rj], diag, rj):
            changed[rj] = True
    return _with_later_neighbours(changed, lo_col, q_row)


@njit(cache=True)
def refactor_rows(diag, off, pi, lo_ptr, lo_col, lo_pair, up_ptr, up_q, q_row, rows, chol, cinv, lhat, khat):
    """Update a D-ILU(0) of :func:`factor_rows` after the blocks of ``rows`` (ascending; every row
    whose diagonal block or a lower pair's block changed) changed: each such row's pivot is formed
    again from its lower neighbours' pivots as they stand, and every pair block touching it is
    rescaled, while the other rows keep their pivots. The other rows' pivots are then those of the
    old matrix, so ``M`` is an approximation of the new one's D-ILU(0) (exact again after a full
    :func:`factor_rows`); but ``lhat`` and ``khat`` are again the new ``A`` scaled by one set of
    pivots, which is all Eisenstat's identity ``S^-1 A S^-T = Phat + Phat^T - Khat`` needs, so
    :func:`pcg_dilu` still solves the new system exactly. ``up_ptr``, ``up_q``: for each column
    ``k``, the pairs ``q`` with ``lo_col[q] = k``; ``q_row[q]``: the row of pair ``q``. Returns the
    first row whose pivot is not positive definite, or -1."""
    d = diag.shape[1]
    if d == 6:
        return _refactor_rows_d(diag, off, pi, lo_ptr, lo_col, lo_pair, up_ptr, up_q, q_row, rows, chol, cinv,
                                lhat, khat, 6)
    if d == 3:
        return _refactor_rows_d(diag, off, pi, lo_ptr, lo_col, lo_pair, up_ptr, up_q, q_row, rows, chol, cinv,
                                lhat, khat, 3)
    return _refactor_rows_d(diag, off, pi, lo_ptr, lo_col, lo_pair, up_ptr, up_q, q_row, rows, chol, cinv,
                            lhat, khat, d)


@njit(cache=True)
def _dot(a, b):
    acc = 0.0
    for k in range(a.shape[0]):
        acc += a[k] * b[k]
    return acc


@njit(cache=True)
def unit_forward(lo_ptr, lo_col, lhat, r, y):
    """Solve ``(I + Lhat) y = r`` (rows ascending)."""
    forward_rows(lo_ptr, lo_col, lhat, r, y, 0, lo_ptr.shape[0] - 1)


@njit(inline="always")
def _forward_rows_d(lo_ptr, lo_col, lhat, r, y, r0, r1, d):
    """:func:`forward_rows` with the block size ``d`` as an argument (constant where inlined)."""
    w = np.empty(d)
    for i in range(r0, r1):
        for a in range(d):
            w[a] = r[i * d + a]
        for q in range(lo_ptr[i], lo_ptr[i + 1]):
            blk = lhat[q]
            k = lo_col[q] * d
            for a in range(d):
                acc = 0.0
                for b in range(d):
                    acc += blk[a, b] * y[k + b]
                w[a] -= acc
        for a in range(d):
            y[i * d + a] = w[a]


@njit(inline="always")
def gather_row_6(ptr, col, blocks, r, y, i):
    """``y_i = r_i - sum_q blocks[q] y_col[q]`` over row ``i``'s list ``q = ptr[i] .. ptr[i+1]-1``
    (6 x 6 blocks; each block's product summed, then subtracted, in list order), row ``i``'s sums
    and each partner's solution held in scalars: a row of the forward sweep (lower lists) and of
    the threaded backward gather (upper lists, :mod:`.dilu_parts`)."""
    e = 6 * i
    w0, w1, w2, w3, w4, w5 = r[e], r[e + 1], r[e + 2], r[e + 3], r[e + 4], r[e + 5]
    for q in range(ptr[i], ptr[i + 1]):
        k = 6 * col[q]
        y0, y1, y2, y3, y4, y5 = y[k], y[k + 1], y[k + 2], y[k + 3], y[k + 4], y[k + 5]
        w0 -= _row6(blocks, q, 0, y0, y1, y2, y3, y4, y5)
        w1 -= _row6(blocks, q, 1, y0, y1, y2, y3, y4, y5)
        w2 -= _row6(blocks, q, 2, y0, y1, y2, y3, y4, y5)
        w3 -= _row6(blocks, q, 3, y0, y1, y2, y3, y4, y5)
        w4 -= _row6(blocks, q, 4, y0, y1, y2, y3, y4, y5)
        w5 -= _row6(blocks, q, 5, y0, y1, y2, y3, y4, y5)
    y[e], y[e + 1], y[e + 2], y[e + 3], y[e + 4], y[e + 5] = w0, w1, w2, w3, w4, w5


@njit(inline="always")
def _forward_rows_6(lo_ptr, lo_col, lhat, r, y, r0, r1):
    """:func:`_forward_rows_d` for 6 x 6 blocks, unrolled into scalars (1.5x faster, measured;
    the same sums in the same order, so bit for bit the same result)."""
    for i in range(r0, r1):
        gather_row_6(lo_ptr, lo_col, lhat, r, y, i)


@njit(cache=True)
def forward_rows(lo_ptr, lo_col, lhat, r, y, r0, r1):
    """:func:`unit_forward` on rows ``r0 .. r1-1`` (whose lower pairs lie in that range)."""
    d = lhat.shape[1]
    if d == 6:
        _forward_rows_6(lo_ptr, lo_col, lhat, r, y, r0, r1)
    elif d == 3:
        _forward_rows_d(lo_ptr, lo_col, lhat, r, y, r0, r1, 3)
    else:
        _forward_rows_d(lo_ptr, lo_col, lhat, r, y, r0, r1, d)


@njit(cache=True)
def unit_backward(lo_ptr, lo_col, lhat, r, y):
    """Solve ``(I + Lhat^T) y = r`` (rows descending, ``Lhat^T`` column by column)."""
    backward_rows(lo_ptr, lo_col, lhat, r, y, 0, lo_ptr.shape[0] - 1)


@njit(inline="always")
def _backward_rows_d(lo_ptr, lo_col, lhat, r, y, r0, r1, d):
    """:func:`backward_rows` with the block size ``d`` as an argument (constant where inlined)."""
    for k in range(r0 * d, r1 * d):
        y[k] = r[k]
    for i in range(r1 - 1, r0 - 1, -1):
        for q in range(lo_ptr[i], lo_ptr[i + 1]):
            blk = lhat[q]
            k = lo_col[q] * d
            for b in range(d):
                acc = 0.0
                for a in range(d):
                    acc += blk[a, b] * y[i * d + a]
                y[k + b] -= acc


@njit(inline="always")
def _backward_rows_6(lo_ptr, lo_col, lhat, r, y, r0, r1):
    """:func:`_backward_rows_d` for 6 x 6 blocks, row ``i``'s solution held in scalars (1.5x faster,
    measured; bit for bit the same result)."""
    for k in range(6 * r0, 6 * r1):
        y[k] = r[k]
    for i in range(r1 - 1, r0 - 1, -1):
        e = 6 * i
        y0, y1, y2, y3, y4, y5 = y[e], y[e + 1], y[e + 2], y[e + 3], y[e + 4], y[e + 5]
        for q in range(lo_ptr[i], lo_ptr[i + 1]):
            k = 6 * lo_col[q]
            for b in range(6):
                y[k + b] -= _col6(lhat, q, b, y0, y1, y2, y3, y4, y5)


@njit(cache=True)
def backward_rows(lo_ptr, lo_col, lhat, r, y, r0, r1):
    """:func:`unit_backward` on rows ``r0 .. r1-1`` (whose lower pairs lie in that range)."""
    d = lhat.shape[1]
    if d == 6:
        _backward_rows_6(lo_ptr, lo_col, lhat, r, y, r0, r1)
    elif d == 3:
        _backward_rows_d(lo_ptr, lo_col, lhat, r, y, r0, r1, 3)
    else:
        _backward_rows_d(lo_ptr, lo_col, lhat, r, y, r0, r1, d)


@njit(inline="always")
def _unit_lower_mul_d(lo_ptr, lo_col, lhat, v, out, d):
    """:func:`_unit_lower_mul` with the block size ``d`` as an argument (constant where inlined)."""
    n = lo_ptr.shape[0] - 1
    for i in range(n):
        for a in range(d):
            acc = v[i * d + a]
            for q in range(lo_ptr[i], lo_ptr[i + 1]):
                k = lo_col[q] * d
                for b in range(d):
                    acc += lhat[q, a, b] * v[k + b]
            out[i * d + a] = acc


@njit(cache=True)
def _unit_lower_mul(lo_ptr, lo_col, lhat, v, out):
    """``out = (I + Lhat) v``."""
    d = lhat.shape[1]
    if d == 6:
        _unit_lower_mul_d(lo_ptr, lo_col, lhat, v, out, 6)
    elif d == 3:
        _unit_lower_mul_d(lo_ptr, lo_col, lhat, v, out, 3)
    else:
        _unit_lower_mul_d(lo_ptr, lo_col, lhat, v, out, d)


@njit(inline="always")
def _lower_tri_mul_d(blocks, x, y, transpose, d):
    """:func:`_lower_tri_mul` with the block size ``d`` as an argument (constant where inlined)."""
    n = blocks.shape[0]
    for i in range(n):
        for a in range(d):
            acc = 0.0
            if transpose:
                for b in range(a, d):
                    acc += blocks[i, b, a] * x[i * d + b]
            else:
                for b in range(a + 1):
                    acc += blocks[i, a, b] * x[i * d + b]
            y[i * d + a] = acc


@njit(cache=True)
def _lower_tri_mul(blocks, x, y, transpose):
    """``y_i = T_i x_i`` (or ``T_i^T x_i``) for lower triangular blocks ``T_i``."""
    d = blocks.shape[1]
    if d == 6:
        _lower_tri_mul_d(blocks, x, y, transpose, 6)
    elif d == 3:
        _lower_tri_mul_d(blocks, x, y, transpose, 3)
    else:
        _lower_tri_mul_d(blocks, x, y, transpose, d)


@njit(cache=True)
def translation_deflation(diag, off, pi, pj, lo_ptr, lo_col, chol, cinv, lhat):
    """The deflation space of :func:`pcg_dilu`: the three rigid translations of all particles
    together, ``Z`` (n d, 3) with ``Z[i d + a, a] = 1``, carried into the unit-pivot system.

    Lubrication and contact springs resist only relative motion, so ``Z`` feels the Stokes drag
    alone: ``Z^T A Z = sum 6 pi a`` is thousands of times smaller than the pair blocks (``Z`` spans
    the smallest eigenvalues of ``A``), and an incomplete factorisation, being local, cannot
    represent a motion of the whole box. Returns ``(zt, c, einv)``: ``zt = Phat^T S^T Z``,
    ``c = A' zt = Phat^-1 S^-1 A Z`` and ``einv = (Z^T A Z)^-1``, each of the three columns in one
    pass over the blocks; empty (n d, 0) arrays when ``Z^T A Z`` is not positive definite (no drag),
    so that :func:`pcg_dilu` runs undeflated."""
    n, d = diag.shape[0], diag.shape[1]
    size = n * d
    az = drag_columns(diag, off, pi, pj)
    einv = coarse_inverse(az, d)
    if einv.shape[0] == 0:
        return np.empty((size, 0)), np.empty((size, 0)), einv
    c = np.empty((size, 3))  # Phat^-1 S^-1 A Z, rows ascending
    w = np.empty((d, 3))
    for i in range(n):
        for r in range(d):
            for a in range(3):
                acc = 0.0
                for b in range(r + 1):
                    acc += cinv[i, r, b] * az[i * d + b, a]
                w[r, a] = acc
        for q in range(lo_ptr[i], lo_ptr[i + 1]):
            k = lo_col[q] * d
            for r in range(d):
                for b in range(d):
                    blk = lhat[q, r, b]
                    for a in range(3):
                        w[r, a] -= blk * c[k + b, a]
        for r in range(d):
            for a in range(3):
                c[i * d + r, a] = w[r, a]
    zt = np.zeros((size, 3))  # (I + Lhat^T) S^T Z: S^T Z has C_i[a, :] in column a of block i
    for i in range(n):
        for a in range(3):
            for r in range(a + 1):
                zt[i * d + r, a] = chol[i, a, r]
    for i in range(n):
        for q in range(lo_ptr[i], lo_ptr[i + 1]):
            k = lo_col[q] * d
            for b in range(d):
                for r in range(3):  # C_i[a, r] = 0 for r > a
                    blk = lhat[q, r, b]
                    for a in range(r, 3):
                        zt[k + b, a] += blk * chol[i, a, r]
    return zt, c, einv


@njit(cache=True)
def drag_columns(diag, off, pi, pj):
    """``A Z`` (n d, 3): the translation columns of ``A`` (row sums over the pairs), with ``Z``
    the three rigid translations of all particles (:func:`translation_deflation`)."""
    n, d = diag.shape[0], diag.shape[1]
    az = np.empty((n * d, 3))
    for i in range(n):
        for r in range(d):
            for a in range(3):
                az[i * d + r, a] = diag[i, r, a]
    for q in range(pi.shape[0]):
        i, j = pi[q] * d, pj[q] * d
        for r in range(d):
            for a in range(3):
                az[i + r, a] += off[q, r, a]
                az[j + r, a] += off[q, a, r]
    return az


@njit(cache=True)
def coarse_inverse(az, d):
    """``(Z^T A Z)^-1`` from :func:`drag_columns` (``d`` unknowns a particle; symmetrised), or a
    (0, 0) array when ``Z^T A Z`` is not positive definite (no drag)."""
    e = np.zeros((3, 3))
    for i in range(az.shape[0] // d):
        for a in range(3):
            for b in range(3):
                e[a, b] += az[i * d + a, b]
    e = 0.5 * (e + e.T)
    # positive definite: leading minors (Sylvester), then the inverse
    if not (e[0, 0] > 0.0 and e[0, 0] * e[1, 1] - e[0, 1] * e[1, 0] > 0.0 and np.linalg.det(e) > 0.0):
        return np.empty((0, 0))
    return np.linalg.inv(e)


@njit(inline="always")
def _times3(m, g0, g1, g2):
    """``m g`` for a 3 x 3 ``m``."""
    return (m[0, 0] * g0 + m[0, 1] * g1 + m[0, 2] * g2,
            m[1, 0] * g0 + m[1, 1] * g1 + m[1, 2] * g2,
            m[2, 0] * g0 + m[2, 1] * g1 + m[2, 2] * g2)


@njit(cache=True)
def _coarse(einv, basis, v):
    """``einv basis^T v`` for a deflation space of three columns."""
    g0 = g1 = g2 = 0.0
    for k in range(v.shape[0]):
        g0 += basis[k, 0] * v[k]
        g1 += basis[k, 1] * v[k]
        g2 += basis[k, 2] * v[k]
    return _times3(einv, g0, g1, g2)


@njit(cache=True)
def deflated_start(einv, zt, c, rp, y):
    """Start deflated CG on ``A' y = rp`` in the deflation space: ``y = zt mu``, ``rp -= c mu``
    with ``mu = E^-1 zt^T rp`` (then ``zt^T rp = 0``)."""
    m0, m1, m2 = _coarse(einv, zt, rp)
    for k in range(rp.shape[0]):
        y[k] = m0 * zt[k, 0] + m1 * zt[k, 1] + m2 * zt[k, 2]
        rp[k] -= m0 * c[k, 0] + m1 * c[k, 1] + m2 * c[k, 2]


@njit(cache=True)
def deflated_residual(einv, zt, c, rp, w):
    """``w = rp - zt E^-1 c^T rp``: the residual with its part along ``A' zt`` projected out, from
    which deflated CG takes its next direction (``p = w + beta p``)."""
    m0, m1, m2 = _coarse(einv, c, rp)
    for k in range(rp.shape[0]):
        w[k] = rp[k] - (m0 * zt[k, 0] + m1 * zt[k, 1] + m2 * zt[k, 2])


@njit(cache=True)
def _minus_block_apply(blocks, t, p, u):
    """``u_i = p_i - blocks[i] t_i`` (6 x 6 blocks written out, as :func:`.blocks.block_apply`
    then the difference: the same result bit for bit)."""
    d = blocks.shape[1]
    if d == 6:
        for i in range(blocks.shape[0]):
            e = 6 * i
            t0, t1, t2, t3, t4, t5 = t[e], t[e + 1], t[e + 2], t[e + 3], t[e + 4], t[e + 5]
            for a in range(6):
                u[e + a] = p[e + a] - _row6(blocks, i, a, t0, t1, t2, t3, t4, t5)
    else:
        block_apply(blocks, t, u)
        for k in range(u.shape[0]):
            u[k] = p[k] - u[k]


@njit(inline="always")
def residual_norm(diag, off, pi, pj, b, x, q, r):
    """``r = b - A x`` (``q`` scratch) and its norm: the true residual the PCGs stop on."""
    block_matvec(diag, off, pi, pj, x, q)
    for k in range(b.shape[0]):
        r[k] = b[k] - q[k]
    return np.sqrt(_dot(r, r))


@njit(inline="always")
def cg_start(einv, zt, c, rp, y, p):
    """CG's start on ``A' y = rp``: ``y = 0``, ``p = rp``, or deflated (:func:`deflated_start`,
    :func:`deflated_residual`) when ``zt`` has columns; returns ``rp . rp``."""
    if zt.shape[1] == 0:
        y[:] = 0.0
        p[:] = rp
    else:
        deflated_start(einv, zt, c, rp, y)
        deflated_residual(einv, zt, c, rp, p)
    return _dot(rp, rp)


@njit(inline="always")
def cg_update(p, q, t, y, rp, c, rr):
    """One CG update once ``q = Phat^-1 (p - Khat t)`` and ``t = Phat^-T p``: ``q += t`` (so
    ``q = A' p``), ``y += alpha p``, ``r' -= alpha q``; returns ``(r'.r', c^T r')`` (the latter
    zeros without deflation columns)."""
    size = p.shape[0]
    pq = 0.0
    for k in range(size):
        q[k] += t[k]
        pq += p[k] * q[k]
    alpha = rr / pq
    rr_new = g0 = g1 = g2 = 0.0
    if c.shape[1] == 0:
        for k in range(size):
            y[k] += alpha * p[k]
            rp[k] -= alpha * q[k]
            rr_new += rp[k] * rp[k]
    else:  # with c^T r' for the next direction's projection
        for k in range(size):
            y[k] += alpha * p[k]
            rp[k] -= alpha * q[k]
            rr_new += rp[k] * rp[k]
            g0 += c[k, 0] * rp[k]
            g1 += c[k, 1] * rp[k]
            g2 += c[k, 2] * rp[k]
    return rr_new, g0, g1, g2


@njit(inline="always")
def cg_direction(p, rp, beta, einv, zt, g0, g1, g2):
    """The next direction ``p = r' + beta p``, made A'-orthogonal to the deflation space
    (``p -= zt E^-1 c^T r'``) when ``zt`` has columns."""
    if zt.shape[1] == 0:
        for k in range(p.shape[0]):
            p[k] = rp[k] + beta * p[k]
    else:
        m0, m1, m2 = _times3(einv, g0, g1, g2)
        for k in range(p.shape[0]):
            p[k] = rp[k] + beta * p[k] - (m0 * zt[k, 0] + m1 * zt[k, 1] + m2 * zt[k, 2])


@njit(cache=True)
def pcg_dilu(diag, off, pi, pj, lo_ptr, lo_col, chol, cinv, lhat, khat, b, x, tol, max_iter, zt, c, einv):
    """Solve ``A x = b`` in place from the initial guess ``x``, preconditioned by ``M`` (its
    unit-pivot form from :func:`dilu_factor`), by CG with Eisenstat's trick (module docstring): for the correction of the residual ``r``, CG on
    ``A' y = Phat^-1 S^-1 r`` with ``A' v = t + Phat^-1 (v - Khat t)``, ``t = Phat^-T v``, and
    ``dx = S^-T Phat^-T y``. Deflated by the columns ``zt`` (``c = A' zt``, ``einv = (zt^T c)^-1``;
    :func:`translation_deflation`; (n d, 0) arrays for none): CG starts at ``y = zt einv zt^T g``,
    so that ``zt^T r' = 0``, and takes its directions ``p = r' + beta p - zt einv c^T r'``,
    A'-orthogonal to ``zt`` (Saad, Yeung, Erhel & Guyomarc'h 2000, deflated CG).

    Stops when the true residual ``|b - A x| <= tol |b|``: it equals ``|S Phat r'|`` for CG's own
    residual ``r'``, computed (a half mat-vec) once ``|r'|`` is as small as twice (then once) the
    ratio of the two norms last seen predicts the target needs, and recomputed from ``x`` at the
    end (CG restarts if rounding left it short). Returns ``(iterations, relative residual)``, a
    negative count meaning no convergence within ``max_iter``."""
    size = b.shape[0]
    r = np.empty(size)
    rp = np.empty(size)
    p = np.empty(size)
    q = np.empty(size)
    t = np.empty(size)
    u = np.empty(size)
    y = np.empty(size)
    bnorm = np.sqrt(_dot(b, b))
    if bnorm == 0.0:
        x[:] = 0.0
        return 0, 0.0
    target = tol * bnorm
    it = 0
    while True:
        rnorm = residual_norm(diag, off, pi, pj, b, x, q, r)
        if rnorm <= target or it >= max_iter:
            break
        _lower_tri_mul(cinv, r, u, False)
        unit_forward(lo_ptr, lo_col, lhat, u, rp)
        guard = 2.0 * target * np.sqrt(_dot(rp, rp)) / rnorm
        rr = cg_start(einv, zt, c, rp, y, p)
        while it < max_iter:
            it += 1
            unit_backward(lo_ptr, lo_col, lhat, p, t)
            _minus_block_apply(khat, t, p, u)
            unit_forward(lo_ptr, lo_col, lhat, u, q)
            rr_new, g0, g1, g2 = cg_update(p, q, t, y, rp, c, rr)
            if np.sqrt(rr_new) <= guard:
                _unit_lower_mul(lo_ptr, lo_col, lhat, rp, u)
                _lower_tri_mul(chol, u, t, False)
                true = np.sqrt(_dot(t, t))
                if true <= target:
                    break
                guard = np.sqrt(rr_new) * target / true
            cg_direction(p, rp, rr_new / rr, einv, zt, g0, g1, g2)
            rr = rr_new
        unit_backward(lo_ptr, lo_col, lhat, y, t)
        _lower_tri_mul(cinv, t, u, True)
        for k in range(size):
            x[k] += u[k]
    if rnorm <= target:
        return it, rnorm / bnorm
    return -max(it, 1), rnorm / bnorm


def dilu_dense_np(diag, off, pi, pj) -> tuple[np.ndarray, np.ndarray]:
    """Numpy twin: the pivots ``D`` (n, d, d) and the dense ``M`` (n d, n d) of the module docstring."""
    n, d = diag.shape[0], diag.shape[1]
    piv = diag.astype(np.float64).copy()
    lower = np.zeros((n * d, n * d))
    for p, (i, j) in enumerate(zip(pi, pj)):
        blk = off[p] if i > j else off[p].T  # A_hi,lo
        hi, lo = max(i, j), min(i, j)
        lower[hi * d:(hi + 1) * d, lo * d:(lo + 1) * d] += blk
    for i in range(n):
        for k in range(i):
            a_ik = lower[i * d:(i + 1) * d, k * d:(k + 1) * d]
            if np.any(a_ik):
                piv[i] -= a_ik @ np.linalg.solve(piv[k], a_ik.T)
    dmat = np.zeros((n * d, n * d))
    for i in range(n):
        dmat[i * d:(i + 1) * d, i * d:(i + 1) * d] = piv[i]
    m = (dmat + lower) @ np.linalg.solve(dmat, (dmat + lower.T))
    return piv, m

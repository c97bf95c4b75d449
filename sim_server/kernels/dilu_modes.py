"""The D-ILU(0) PCG of :mod:`.dilu` with the pair blocks kept in mode form: 8 numbers a pair, not 36.

Every pair block the effects assemble is a sum of dissipative modes along the pair's unit vector
``n`` (:mod:`.modes`), so with ``P = I - n n`` and ``N = [n]_x`` (``N v = n x v``) an off-diagonal
block is

    ``A_ik = [[t_n n n + t_p P, g_tr N], [g_rt N, r_p P]]``

(:func:`mode_blocks` reads ``n, t_n, t_p, g_tr, g_rt, r_p`` off the assembled blocks and checks
that each block is rebuilt from them to rounding; ``A_ik^T`` is the same form with ``g_tr, g_rt``
replaced by ``-g_rt, -g_tr``). The unit-pivot system of :mod:`.dilu` is applied without its scaled
blocks ``Lhat_ik = C_i^-1 A_ik C_k^-T``: with ``s_k = C_k^-T y_k``,

* forward, ``(I + Lhat) y = r``: ``y_i = r_i - C_i^-1 sum_k A_ik s_k``, rows ascending;
* backward, ``(I + Lhat^T) y = r``: ``y_i = r_i - C_i^-1 z_i``, then ``z_k += A_ik^T s_i``, rows
  descending;

so a sweep reads 64 bytes a pair (and the pivot factor ``C_i^-1`` once a row) where the scaled
blocks take 288 bytes a pair, twice an iteration: the memory traffic that bounds the PCG once the blocks
leave the caches (N in the thousands). The pivots are those of :func:`.dilu.factor_rows`, formed
from the dense blocks; Eisenstat's identity holds for the pivots as they stand, so a partial
refactorisation (:func:`mode_blocks` and :func:`factor_modes` over the changed rows) only forms
their pivots again. 6 x 6 blocks
(rotation) only; :class:`.solve.PcgDilu` uses the dense form otherwise, or when a block is not of
this form.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .dilu import (_dot, _minus_block_apply, cg_direction, cg_start, cg_update, coarse_inverse, drag_columns,
                   pivot_row_6, residual_norm)

#: a block counts as mode form when rebuilt from its modes to this fraction of its largest entry
MODE_RTOL = 1e-12


@njit(inline="always")
def _entry(blk, forward, a, b):
    return blk[a, b] if forward else blk[b, a]


@njit(cache=True)
def mode_blocks(off, pi, lo_ptr, sep, dist, sel, modes, rows, rtol):
    """``modes[q] = (nx, ny, nz, t_n, t_p, g_tr, g_rt, r_p)`` of ``A_ik`` for each lower pair ``q`` of
    the rows ``rows`` (module docstring; ``A_ik = off[q]`` when ``pi[q] == i``, else its transpose;
    ``n = sep[sel[q]] / dist[sel[q]]``). Returns the first pair whose block is not rebuilt from its
    modes to ``rtol`` times its largest entry (or is not finite), or -1."""
    for i in rows:
        for q in range(lo_ptr[i], lo_ptr[i + 1]):
            blk, forward = off[q], pi[q] == i
            p = sel[q]
            r = dist[p]
            n0, n1, n2 = sep[p, 0] / r, sep[p, 1] / r, sep[p, 2] / r
            nv = (n0, n1, n2)
            tn = 0.0
            for a in range(3):
                for b in range(3):
                    tn += nv[a] * _entry(blk, forward, a, b) * nv[b]
            tp = 0.5 * (_entry(blk, forward, 0, 0) + _entry(blk, forward, 1, 1) + _entry(blk, forward, 2, 2) - tn)
            nmat = ((0.0, -n2, n1), (n2, 0.0, -n0), (-n1, n0, 0.0))
            gtr = grt = 0.0
            for a in range(3):
                for b in range(3):
                    gtr += _entry(blk, forward, a, 3 + b) * nmat[a][b]
                    grt += _entry(blk, forward, 3 + a, b) * nmat[a][b]
            gtr *= 0.5
            grt *= 0.5
            rp = 0.5 * (_entry(blk, forward, 3, 3) + _entry(blk, forward, 4, 4) + _entry(blk, forward, 5, 5))
            m = modes[q]
            m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7] = n0, n1, n2, tn, tp, gtr, grt, rp
            big = err = 0.0
            for a in range(3):
                for b in range(3):
                    nn = nv[a] * nv[b]
                    pab = (1.0 if a == b else 0.0) - nn
                    rebuilt = ((tn * nn + tp * pab, gtr * nmat[a][b]), (grt * nmat[a][b], rp * pab))
                    for u in range(2):
                        for w in range(2):
                            e = _entry(blk, forward, 3 * u + a, 3 * w + b)
                            big = max(big, abs(e))
                            miss = abs(e - rebuilt[u][w])
                            if miss > err or np.isnan(miss):  # a NaN, once seen, stays
                                err = miss
            if not err <= rtol * big:  # NaN fails too
                return q
    return -1


@njit(inline="always")
def _mode_apply(m, q, transpose, u0, u1, u2, w0, w1, w2):
    """``A_ik (u, w)`` for the block in mode form ``m[q]`` (``A_ik^T (u, w)`` when ``transpose``)."""
    nx, ny, nz, tn, tp, gtr, grt, rp = m[q, 0], m[q, 1], m[q, 2], m[q, 3], m[q, 4], m[q, 5], m[q, 6], m[q, 7]
    if transpose:
        gtr, grt = -grt, -gtr
    cn = (tn - tp) * (nx * u0 + ny * u1 + nz * u2)
    rn = rp * (nx * w0 + ny * w1 + nz * w2)
    return (tp * u0 + cn * nx + gtr * (ny * w2 - nz * w1),
            tp * u1 + cn * ny + gtr * (nz * w0 - nx * w2),
            tp * u2 + cn * nz + gtr * (nx * w1 - ny * w0),
            grt * (ny * u2 - nz * u1) + rp * w0 - rn * nx,
            grt * (nz * u0 - nx * u2) + rp * w1 - rn * ny,
            grt * (nx * u1 - ny * u0) + rp * w2 - rn * nz)


@njit(inline="always")
def _unscale_row(li, e, r0, r1, r2, r3, r4, r5, a0, a1, a2, a3, a4, a5, y, s):
    """``y_i = r_i - C_i^-1 a`` and ``s_i = C_i^-T y_i`` at ``e = 6 i`` (``li = C_i^-1``, lower),
    written out in scalars; returns ``y_i``."""
    y0 = r0 - li[0, 0] * a0
    y1 = r1 - (li[1, 0] * a0 + li[1, 1] * a1)
    y2 = r2 - (li[2, 0] * a0 + li[2, 1] * a1 + li[2, 2] * a2)
    y3 = r3 - (li[3, 0] * a0 + li[3, 1] * a1 + li[3, 2] * a2 + li[3, 3] * a3)
    y4 = r4 - (li[4, 0] * a0 + li[4, 1] * a1 + li[4, 2] * a2 + li[4, 3] * a3 + li[4, 4] * a4)
    y5 = r5 - (li[5, 0] * a0 + li[5, 1] * a1 + li[5, 2] * a2 + li[5, 3] * a3 + li[5, 4] * a4 + li[5, 5] * a5)
    y[e], y[e + 1], y[e + 2], y[e + 3], y[e + 4], y[e + 5] = y0, y1, y2, y3, y4, y5
    s[e] = li[0, 0] * y0 + li[1, 0] * y1 + li[2, 0] * y2 + li[3, 0] * y3 + li[4, 0] * y4 + li[5, 0] * y5
    s[e + 1] = li[1, 1] * y1 + li[2, 1] * y2 + li[3, 1] * y3 + li[4, 1] * y4 + li[5, 1] * y5
    s[e + 2] = li[2, 2] * y2 + li[3, 2] * y3 + li[4, 2] * y4 + li[5, 2] * y5
    s[e + 3] = li[3, 3] * y3 + li[4, 3] * y4 + li[5, 3] * y5
    s[e + 4] = li[4, 4] * y4 + li[5, 4] * y5
    s[e + 5] = li[5, 5] * y5
    return y0, y1, y2, y3, y4, y5


@njit(inline="always")
def _lower_sum(lo_ptr, lo_col, modes, s, i):
    """``sum_k A_ik s_k`` over row ``i``'s lower pairs."""
    a0 = a1 = a2 = a3 = a4 = a5 = 0.0
    for q in range(lo_ptr[i], lo_ptr[i + 1]):
        k = 6 * lo_col[q]
        o = _mode_apply(modes, q, False, s[k], s[k + 1], s[k + 2], s[k + 3], s[k + 4], s[k + 5])
        a0, a1, a2, a3, a4, a5 = a0 + o[0], a1 + o[1], a2 + o[2], a3 + o[3], a4 + o[4], a5 + o[5]
    return a0, a1, a2, a3, a4, a5


@njit(inline="always")
def _backward_row(lo_ptr, lo_col, modes, cinv, r, y, s, z, i):
    """Row ``i`` of :func:`backward_modes`: ``y_i``, ``s_i`` from ``z_i`` (then zeroed), and row
    ``i``'s ``A_ik^T s_i`` added to its lower partners' ``z_k``."""
    e = 6 * i
    _unscale_row(cinv[i], e, r[e], r[e + 1], r[e + 2], r[e + 3], r[e + 4], r[e + 5],
                 z[e], z[e + 1], z[e + 2], z[e + 3], z[e + 4], z[e + 5], y, s)
    for a in range(6):
        z[e + a] = 0.0
    s0, s1, s2, s3, s4, s5 = s[e], s[e + 1], s[e + 2], s[e + 3], s[e + 4], s[e + 5]
    for q in range(lo_ptr[i], lo_ptr[i + 1]):
        k = 6 * lo_col[q]
        o = _mode_apply(modes, q, True, s0, s1, s2, s3, s4, s5)
        for a in range(6):
            z[k + a] += o[a]


@njit(cache=True)
def forward_modes(lo_ptr, lo_col, modes, cinv, r, y, s):
    """Solve ``(I + Lhat) y = r`` (module docstring); ``s = S^-T y`` on return."""
    for i in range(lo_ptr.shape[0] - 1):
        e = 6 * i
        a0, a1, a2, a3, a4, a5 = _lower_sum(lo_ptr, lo_col, modes, s, i)
        _unscale_row(cinv[i], e, r[e], r[e + 1], r[e + 2], r[e + 3], r[e + 4], r[e + 5], a0, a1, a2, a3, a4, a5, y, s)


@njit(cache=True)
def backward_modes(lo_ptr, lo_col, modes, cinv, r, y, s, z):
    """Solve ``(I + Lhat^T) y = r`` (module docstring; ``z`` scratch, all zero on return);
    ``s = S^-T y`` on return."""
    z[:] = 0.0
    for i in range(lo_ptr.shape[0] - 2, -1, -1):
        _backward_row(lo_ptr, lo_col, modes, cinv, r, y, s, z, i)


@njit(cache=True)
def scaled_residual_modes(lo_ptr, lo_col, modes, chol, cinv, v, s, out):
    """``out = S Phat v`` (``out_i = C_i v_i + sum_k A_ik C_k^-T v_k``): the residual of the
    original system for CG's residual ``v`` of the unit-pivot one; ``s`` scratch."""
    n = lo_ptr.shape[0] - 1
    for i in range(n):
        e, li = 6 * i, cinv[i]
        for a in range(6):
            acc = 0.0
            for c in range(a, 6):
                acc += li[c, a] * v[e + c]
            s[e + a] = acc
    for i in range(n):
        e, ci = 6 * i, chol[i]
        a0 = a1 = a2 = a3 = a4 = a5 = 0.0
        for q in range(lo_ptr[i], lo_ptr[i + 1]):
            k = 6 * lo_col[q]
            o = _mode_apply(modes, q, False, s[k], s[k + 1], s[k + 2], s[k + 3], s[k + 4], s[k + 5])
            a0, a1, a2, a3, a4, a5 = a0 + o[0], a1 + o[1], a2 + o[2], a3 + o[3], a4 + o[4], a5 + o[5]
        acc = (a0, a1, a2, a3, a4, a5)
        for a in range(6):
            v_a = acc[a]
            for c in range(a + 1):
                v_a += ci[a, c] * v[e + c]
            out[e + a] = v_a


@njit(cache=True)
def factor_modes(diag, off, pi, lo_ptr, lo_col, rows, chol, cinv, khat):
    """The pivots of :func:`.dilu.factor_rows` (``chol``, ``cinv``, ``khat``) for the rows ``rows``
    (ascending), from their lower neighbours' pivots as they stand; no scaled blocks. Returns the
    first row whose pivot is not positive definite, or -1."""
    s = np.empty((6, 6))
    t = np.empty((6, 6))
    w = np.empty((6, 6))
    for i in rows:
        if not pivot_row_6(i, diag, off, pi, lo_ptr, lo_col, chol, cinv, khat, s, t, w):
            return i
    return -1


@njit(cache=True)
def translation_deflation_modes(diag, off, pi, pj, lo_ptr, lo_col, modes, chol, cinv):
    """:func:`.dilu.translation_deflation` for the mode form: ``zt = Phat^T S^T Z`` (``zt_k = C_k^T
    Z_k + C_k^-1 sum_i A_ik^T Z_i``), ``c = Phat^-1 S^-1 A Z`` (three forward sweeps) and
    ``einv = (Z^T A Z)^-1``; empty arrays without drag."""
    n = diag.shape[0]
    size = 6 * n
    az = drag_columns(diag, off, pi, pj)
    einv = coarse_inverse(az, 6)
    if einv.shape[0] == 0:
        return np.empty((size, 0)), np.empty((size, 0)), einv
    c = np.empty((size, 3))
    u, y, s = np.empty(size), np.empty(size), np.empty(size)
    for a in range(3):
        for i in range(n):
            for r in range(6):
                acc = 0.0
                for b in range(r + 1):
                    acc += cinv[i, r, b] * az[6 * i + b, a]
                u[6 * i + r] = acc
        forward_modes(lo_ptr, lo_col, modes, cinv, u, y, s)
        c[:, a] = y
    zacc = np.zeros((size, 3))  # sum_i A_ik^T Z_i, column a: A_ik^T applied to a unit translation
    for i in range(n):
        for q in range(lo_ptr[i], lo_ptr[i + 1]):
            k = 6 * lo_col[q]
            for a in range(3):
                o = _mode_apply(modes, q, True, 1.0 if a == 0 else 0.0, 1.0 if a == 1 else 0.0,
                                1.0 if a == 2 else 0.0, 0.0, 0.0, 0.0)
                for r in range(6):
                    zacc[k + r, a] += o[r]
    zt = np.zeros((size, 3))
    for k in range(n):
        for a in range(3):
            for r in range(6):
                acc = chol[k, a, r] if r <= a else 0.0  # (C_k^T Z_k)[r, a] = C_k[a, r]
                for b in range(r + 1):
                    acc += cinv[k, r, b] * zacc[6 * k + b, a]
                zt[6 * k + r, a] = acc
    return zt, c, einv


@njit(cache=True)
def pcg_modes(diag, off, pi, pj, lo_ptr, lo_col, modes, chol, cinv, khat, b, x, tol, max_iter, zt, c, einv):
    """:func:`.dilu.pcg_dilu` with the blocks in mode form (module docstring): the same CG with
    Eisenstat's trick, deflation and stopping test on the true residual ``|b - A x| <= tol |b|``
    (the dense blocks ``off`` give it at the start and the end). Returns ``(iterations, relative
    residual)``, negative iterations when not converged within ``max_iter``."""
    size = b.shape[0]
    r, rp, p, q, t = np.empty(size), np.empty(size), np.empty(size), np.empty(size), np.empty(size)
    u, y, s, z = np.empty(size), np.empty(size), np.empty(size), np.empty(size)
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
        for i in range(diag.shape[0]):  # u = S^-1 r
            e, li = 6 * i, cinv[i]
            for a in range(6):
                acc = 0.0
                for cc in range(a + 1):
                    acc += li[a, cc] * r[e + cc]
                u[e + a] = acc
        forward_modes(lo_ptr, lo_col, modes, cinv, u, rp, s)
        guard = 2.0 * target * np.sqrt(_dot(rp, rp)) / rnorm
        rr = cg_start(einv, zt, c, rp, y, p)
        while it < max_iter:
            it += 1
            backward_modes(lo_ptr, lo_col, modes, cinv, p, t, s, z)
            _minus_block_apply(khat, t, p, u)
            forward_modes(lo_ptr, lo_col, modes, cinv, u, q, s)
            rr_new, g0, g1, g2 = cg_update(p, q, t, y, rp, c, rr)
            if np.sqrt(rr_new) <= guard:
                scaled_residual_modes(lo_ptr, lo_col, modes, chol, cinv, rp, s, t)
                true = np.sqrt(_dot(t, t))
                if true <= target:
                    break
                guard = np.sqrt(rr_new) * target / true
            cg_direction(p, rp, rr_new / rr, einv, zt, g0, g1, g2)
            rr = rr_new
        backward_modes(lo_ptr, lo_col, modes, cinv, y, t, s, z)  # dx = S^-T Phat^-T y = s
        for k in range(size):
            x[k] += s[k]
    if rnorm <= target:
        return it, rnorm / bnorm
    return -max(it, 1), rnorm / bnorm


def mode_block_np(m: np.ndarray) -> np.ndarray:
    """Numpy twin: the 6 x 6 block ``A_ik`` rebuilt from its mode form ``m`` (8,) (module docstring)."""
    n = np.asarray(m[:3], dtype=np.float64)
    tn, tp, gtr, grt, rp = m[3:]
    nn = np.outer(n, n)
    proj = np.eye(3) - nn
    cross = np.array([[0.0, -n[2], n[1]], [n[2], 0.0, -n[0]], [-n[1], n[0], 0.0]])
    return np.block([[tn * nn + tp * proj, gtr * cross], [grt * cross, rp * proj]])

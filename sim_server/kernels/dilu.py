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

Because ``P`` keeps ``A``'s off-diagonal blocks, the PCG runs with Eisenstat's trick: CG on
``A' = P^-1 A P^-T`` (preconditioned by ``D``), where ``A' v = P^-T v + P^-1 (v - K P^-T v)`` with
``K = 2 D - D_A``: one forward and one backward sweep per iteration, about the cost of one mat-vec,
instead of a mat-vec plus two sweeps.

Storage: the pairs are regrouped by row (:func:`pair_csr`): row ``i``'s lower blocks ``A_ik``
(``k < i``) in ``lo_blk[lo_ptr[i]:lo_ptr[i+1]]`` with columns ``lo_col``; the upper blocks are
their transposes, used column-wise (so each block is stored once). Pair orientation is free: the
``(pi[p], pj[p])`` block is ``off[p]``, the other one its transpose.
"""
from __future__ import annotations

import numpy as np
from numba import njit

@njit(cache=True)
def pair_csr(off, pi, pj, n):
    """Regroup the pair blocks by row (module docstring); returns ``lo_ptr, lo_col, lo_blk``, the
    pairs of a row in ascending pair order."""
    m, d = off.shape[0], off.shape[1]
    lo_ptr = np.zeros(n + 1, np.int64)
    for p in range(m):
        lo_ptr[max(pi[p], pj[p]) + 1] += 1
    for i in range(n):
        lo_ptr[i + 1] += lo_ptr[i]
    fill = lo_ptr[:-1].copy()
    lo_col = np.empty(m, np.int64)
    lo_blk = np.empty((m, d, d))
    for p in range(m):
        i, j = pi[p], pj[p]
        hi = max(i, j)
        q = fill[hi]
        fill[hi] += 1
        lo_col[q] = min(i, j)
        blk = off[p]
        if i > j:  # off[p] = A_ij = A_hi,lo
            lo_blk[q] = blk
        else:  # off[p] = A_lo,hi
            for a in range(d):
                for b in range(d):
                    lo_blk[q, b, a] = blk[a, b]
    return lo_ptr, lo_col, lo_blk


@njit(cache=True)
def dilu_factor(diag, lo_ptr, lo_col, lo_blk, piv, pinv):
    """Fill the pivots ``piv[i] = D_i`` and ``pinv[i] = D_i^-1`` (module docstring). Returns the
    first row whose pivot is not positive definite (Cholesky breakdown), or -1 if none."""
    n, d = diag.shape[0], diag.shape[1]
    s = np.empty((d, d))
    t = np.empty((d, d))
    lch = np.zeros((d, d))
    linv = np.zeros((d, d))
    for i in range(n):
        s[:, :] = diag[i]
        for q in range(lo_ptr[i], lo_ptr[i + 1]):
            blk = lo_blk[q]  # A_ik
            dk = pinv[lo_col[q]]
            for a in range(d):  # t = A_ik D_k^-1
                for b in range(d):
                    acc = 0.0
                    for c in range(d):
                        acc += blk[a, c] * dk[c, b]
                    t[a, b] = acc
            for a in range(d):  # s -= t A_ik^T, upper triangle
                for b in range(a, d):
                    acc = 0.0
                    for c in range(d):
                        acc += t[a, c] * blk[b, c]
                    s[a, b] -= acc
        for a in range(d):
            for b in range(a + 1, d):
                s[b, a] = s[a, b]
        piv[i] = s
        # Cholesky s = lch lch^T (checks positive definiteness), then D^-1 = lch^-T lch^-1
        for a in range(d):
            acc = s[a, a]
            for c in range(a):
                acc -= lch[a, c] * lch[a, c]
            if not acc > 0.0:
                return i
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
        for a in range(d):
            for b in range(a, d):
                acc = 0.0
                for c in range(b, d):
                    acc += linv[c, a] * linv[c, b]
                pinv[i, a, b] = acc
                pinv[i, b, a] = acc
    return -1


@njit(cache=True)
def forward_sweep(pinv, lo_ptr, lo_col, lo_blk, r, y):
    """Solve ``(D + L) y = r`` (rows ascending)."""
    n, d = pinv.shape[0], pinv.shape[1]
    w = np.empty(d)
    for i in range(n):
        for a in range(d):
            w[a] = r[i * d + a]
        for q in range(lo_ptr[i], lo_ptr[i + 1]):
            blk = lo_blk[q]
            k = lo_col[q] * d
            for a in range(d):
                acc = 0.0
                for b in range(d):
                    acc += blk[a, b] * y[k + b]
                w[a] -= acc
        di = pinv[i]
        for a in range(d):
            acc = 0.0
            for b in range(d):
                acc += di[a, b] * w[b]
            y[i * d + a] = acc


@njit(cache=True)
def backward_sweep(pinv, lo_ptr, lo_col, lo_blk, r, y):
    """Solve ``(D + L^T) y = r`` (rows descending; ``L^T`` applied column by column)."""
    n, d = pinv.shape[0], pinv.shape[1]
    w = np.empty(d)
    y[:] = r
    for i in range(n - 1, -1, -1):
        di = pinv[i]
        for a in range(d):
            acc = 0.0
            for b in range(d):
                acc += di[a, b] * y[i * d + b]
            w[a] = acc
        for a in range(d):
            y[i * d + a] = w[a]
        for q in range(lo_ptr[i], lo_ptr[i + 1]):
            blk = lo_blk[q]  # A_ik; y_k -= A_ki y_i = A_ik^T y_i
            k = lo_col[q] * d
            for b in range(d):
                acc = 0.0
                for a in range(d):
                    acc += blk[a, b] * w[a]
                y[k + b] -= acc


@njit(cache=True)
def csr_matvec(diag, lo_ptr, lo_col, lo_blk, x, y):
    """``y = A x`` from the row-grouped lower blocks (a fixed summation order)."""
    n, d = diag.shape[0], diag.shape[1]
    for i in range(n):
        di = diag[i]
        for a in range(d):
            acc = 0.0
            for b in range(d):
                acc += di[a, b] * x[i * d + b]
            y[i * d + a] = acc
    for i in range(n):
        for q in range(lo_ptr[i], lo_ptr[i + 1]):
            blk = lo_blk[q]
            k = lo_col[q] * d
            for a in range(d):
                acc = 0.0
                acc_t = 0.0
                for b in range(d):
                    acc += blk[a, b] * x[k + b]
                    acc_t += blk[b, a] * x[i * d + b]
                y[i * d + a] += acc
                y[k + a] += acc_t


@njit(cache=True)
def lower_mul(piv, lo_ptr, lo_col, lo_blk, v, out):
    """``out = P v = (D + L) v``."""
    n, d = piv.shape[0], piv.shape[1]
    w = np.empty(d)
    for i in range(n):
        di = piv[i]
        for a in range(d):
            acc = 0.0
            for b in range(d):
                acc += di[a, b] * v[i * d + b]
            w[a] = acc
        for q in range(lo_ptr[i], lo_ptr[i + 1]):
            blk = lo_blk[q]
            k = lo_col[q] * d
            for a in range(d):
                acc = 0.0
                for b in range(d):
                    acc += blk[a, b] * v[k + b]
                w[a] += acc
        for a in range(d):
            out[i * d + a] = w[a]


@njit(cache=True)
def _dot(a, b):
    acc = 0.0
    for k in range(a.shape[0]):
        acc += a[k] * b[k]
    return acc


@njit(cache=True)
def _block_mul(blocks, x, y):
    n, d = blocks.shape[0], blocks.shape[1]
    for i in range(n):
        for a in range(d):
            acc = 0.0
            for b in range(d):
                acc += blocks[i, a, b] * x[i * d + b]
            y[i * d + a] = acc


@njit(cache=True)
def _eisenstat(piv, pinv, kdiag, lo_ptr, lo_col, lo_blk, v, t, u, out):
    """``out = A' v = t + P^-1 (v - K t)`` with ``t = P^-T v``; ``u`` is scratch."""
    backward_sweep(pinv, lo_ptr, lo_col, lo_blk, v, t)
    _block_mul(kdiag, t, u)
    for k in range(v.shape[0]):
        u[k] = v[k] - u[k]
    forward_sweep(pinv, lo_ptr, lo_col, lo_blk, u, out)
    for k in range(v.shape[0]):
        out[k] += t[k]


@njit(cache=True)
def pcg_dilu(diag, lo_ptr, lo_col, lo_blk, piv, pinv, b, x, tol, max_iter):
    """Solve ``A x = b`` in place from the initial guess ``x``, preconditioned by ``M`` (pivots from
    :func:`dilu_factor`), by CG on ``A' y = P^-1 b``, ``x = P^-T y`` (module docstring).

    Stops when the true residual ``|b - A x| <= tol |b|`` (tracked as ``|P r'|`` from CG's own
    residual ``r'``, and recomputed from ``x`` at the end; CG restarts if rounding left it short).
    Returns ``(iterations, relative residual)``, a negative count meaning no convergence within
    ``max_iter``."""
    size = b.shape[0]
    kdiag = 2.0 * piv - diag
    r = np.empty(size)
    rp = np.empty(size)
    z = np.empty(size)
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
    # y from x: x = P^-T y  <=>  y = P^T x = (D + L^T) x
    it = 0
    while True:
        csr_matvec(diag, lo_ptr, lo_col, lo_blk, x, q)
        for k in range(size):
            r[k] = b[k] - q[k]
        rnorm = np.sqrt(_dot(r, r))
        if rnorm <= target or it >= max_iter:
            break
        # the transformed problem for the correction: A' dy = P^-1 r, x += P^-T dy
        forward_sweep(pinv, lo_ptr, lo_col, lo_blk, r, rp)
        rpnorm = np.sqrt(_dot(rp, rp))
        # |b - A (x + P^-T y)| = |P rp|: checked (a half mat-vec) once CG's own residual is as small
        # as twice (then once) the ratio of the two norms last seen predicts the target needs
        guard = 2.0 * target * rpnorm / rnorm
        y[:] = 0.0
        _block_mul(piv, rp, z)
        p[:] = z
        rz = _dot(rp, z)
        while it < max_iter:
            it += 1
            _eisenstat(piv, pinv, kdiag, lo_ptr, lo_col, lo_blk, p, t, u, q)
            alpha = rz / _dot(p, q)
            rr = 0.0
            for k in range(size):
                y[k] += alpha * p[k]
                rp[k] -= alpha * q[k]
                rr += rp[k] * rp[k]
            if np.sqrt(rr) <= guard:
                lower_mul(piv, lo_ptr, lo_col, lo_blk, rp, u)
                true = np.sqrt(_dot(u, u))
                if true <= target:
                    break
                guard = np.sqrt(rr) * target / true
            _block_mul(piv, rp, z)
            rz_new = _dot(rp, z)
            beta = rz_new / rz
            rz = rz_new
            for k in range(size):
                p[k] = z[k] + beta * p[k]
        backward_sweep(pinv, lo_ptr, lo_col, lo_blk, y, t)
        for k in range(size):
            x[k] += t[k]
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

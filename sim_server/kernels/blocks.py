"""Block-sparse symmetric matrices and a block-Jacobi preconditioned conjugate gradient.

The resistance matrix is stored as ``diag`` (n, d, d), one block per particle, and ``off``
(m, d, d), the i-j block of each listed pair ``(pi[p], pj[p])`` (the j-i block is its transpose).
Pairs whose block is zero (outside the lubrication cut-off) cost a little bandwidth and nothing else.

Kernels over blocks are written once with the block size ``d`` as an argument (``_name_d``, inlined)
and called by a wrapper that passes ``d = 6`` or ``3`` as a constant, so that LLVM unrolls and
vectorises the block loops (2-3.6x a sweep at d = 6, same operations in the same order: the
results are bit-identical to the loops over a run-time ``d``). :mod:`.dilu` does the same. The
hottest, the mat-vec here and :mod:`.dilu`'s sweeps, are also written out for 6 x 6 blocks with
the vectors' entries held in scalars (:func:`_row6`, :func:`_col6`): another 1.5x, measured
(2026-12-25), again the same sums in the same order.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def block_inverse(diag, out):
    """``out[i] = inv(diag[i])`` for the (n, d, d) diagonal blocks (each symmetric positive definite)."""
    for i in range(diag.shape[0]):
        out[i] = np.linalg.inv(diag[i])


@njit(inline="always")
def _row6(m, q, a, y0, y1, y2, y3, y4, y5):
    """Row ``a`` of the 6 x 6 block ``m[q]`` times ``(y0 .. y5)``, summed in index order."""
    return m[q, a, 0] * y0 + m[q, a, 1] * y1 + m[q, a, 2] * y2 + m[q, a, 3] * y3 + m[q, a, 4] * y4 + m[q, a, 5] * y5


@njit(inline="always")
def _col6(m, q, b, y0, y1, y2, y3, y4, y5):
    """Column ``b`` of the 6 x 6 block ``m[q]`` times ``(y0 .. y5)``, summed in index order."""
    return m[q, 0, b] * y0 + m[q, 1, b] * y1 + m[q, 2, b] * y2 + m[q, 3, b] * y3 + m[q, 4, b] * y4 + m[q, 5, b] * y5


@njit(inline="always")
def _block_matvec_6(diag, off, pi, pj, x, y):
    """:func:`_block_matvec_d` for 6 x 6 blocks, the entries of ``x`` held in scalars."""
    for i in range(diag.shape[0]):
        e = 6 * i
        x0, x1, x2, x3, x4, x5 = x[e], x[e + 1], x[e + 2], x[e + 3], x[e + 4], x[e + 5]
        for a in range(6):
            y[e + a] = _row6(diag, i, a, x0, x1, x2, x3, x4, x5)
    for p in range(pi.shape[0]):
        i, j = 6 * pi[p], 6 * pj[p]
        xi0, xi1, xi2, xi3, xi4, xi5 = x[i], x[i + 1], x[i + 2], x[i + 3], x[i + 4], x[i + 5]
        xj0, xj1, xj2, xj3, xj4, xj5 = x[j], x[j + 1], x[j + 2], x[j + 3], x[j + 4], x[j + 5]
        for a in range(6):
            y[i + a] += _row6(off, p, a, xj0, xj1, xj2, xj3, xj4, xj5)
            y[j + a] += _col6(off, p, a, xi0, xi1, xi2, xi3, xi4, xi5)


@njit(inline="always")
def _block_matvec_d(diag, off, pi, pj, x, y, d):
    """:func:`block_matvec` with the block size ``d`` as an argument (constant where inlined)."""
    n = diag.shape[0]
    xb = x.reshape(n, d)
    yb = y.reshape(n, d)
    for i in range(n):
        di = diag[i]
        xi = xb[i]
        for a in range(d):
            s = 0.0
            for b in range(d):
                s += di[a, b] * xi[b]
            yb[i, a] = s
    for p in range(pi.shape[0]):
        i, j = pi[p], pj[p]
        blk = off[p]
        xi = xb[i]
        xj = xb[j]
        for a in range(d):
            s_i = 0.0
            s_j = 0.0
            for b in range(d):
                s_i += blk[a, b] * xj[b]
                s_j += blk[b, a] * xi[b]
            yb[i, a] += s_i
            yb[j, a] += s_j


@njit(cache=True)
def block_matvec(diag, off, pi, pj, x, y):
    """``y = A x`` for x, y (n * d,)."""
    d = diag.shape[1]
    if d == 6:
        _block_matvec_6(diag, off, pi, pj, x, y)
    elif d == 3:
        _block_matvec_d(diag, off, pi, pj, x, y, 3)
    else:
        _block_matvec_d(diag, off, pi, pj, x, y, d)


@njit(inline="always")
def _block_apply_d(blocks, x, y, d):
    """:func:`block_apply` with the block size ``d`` as an argument (constant where inlined)."""
    n = blocks.shape[0]
    for i in range(n):
        for a in range(d):
            s = 0.0
            for b in range(d):
                s += blocks[i, a, b] * x[i * d + b]
            y[i * d + a] = s


@njit(cache=True)
def block_apply(blocks, x, y):
    """``y_i = blocks[i] x_i`` (block-diagonal product)."""
    d = blocks.shape[1]
    if d == 6:
        _block_apply_d(blocks, x, y, 6)
    elif d == 3:
        _block_apply_d(blocks, x, y, 3)
    else:
        _block_apply_d(blocks, x, y, d)


@njit(cache=True)
def pcg(diag, off, pi, pj, dinv, b, x, tol, max_iter):
    """Solve ``A x = b`` in place from the initial guess ``x`` (warm start).

    Stops when ``|b - A x| <= tol |b|``. Returns ``(iterations, relative residual)``; a negative
    iteration count means no convergence within ``max_iter``.
    """
    size = b.shape[0]
    r = np.empty(size)
    z = np.empty(size)
    q = np.empty(size)
    block_matvec(diag, off, pi, pj, x, q)
    bnorm = 0.0
    for k in range(size):
        r[k] = b[k] - q[k]
        bnorm += b[k] * b[k]
    bnorm = np.sqrt(bnorm)
    if bnorm == 0.0:
        x[:] = 0.0
        return 0, 0.0
    target = tol * bnorm
    block_apply(dinv, r, z)
    p = z.copy()
    rz = 0.0
    rr = 0.0
    for k in range(size):
        rz += r[k] * z[k]
        rr += r[k] * r[k]
    if np.sqrt(rr) <= target:
        return 0, np.sqrt(rr) / bnorm
    for it in range(1, max_iter + 1):
        block_matvec(diag, off, pi, pj, p, q)
        pq = 0.0
        for k in range(size):
            pq += p[k] * q[k]
        alpha = rz / pq
        rr = 0.0
        for k in range(size):
            x[k] += alpha * p[k]
            r[k] -= alpha * q[k]
            rr += r[k] * r[k]
        if np.sqrt(rr) <= target:
            return it, np.sqrt(rr) / bnorm
        block_apply(dinv, r, z)
        rz_new = 0.0
        for k in range(size):
            rz_new += r[k] * z[k]
        beta = rz_new / rz
        rz = rz_new
        for k in range(size):
            p[k] = z[k] + beta * p[k]
    return -max_iter, np.sqrt(rr) / bnorm


def to_dense_np(diag, off, pi, pj) -> np.ndarray:
    """Dense (n d, n d) matrix of the block-sparse storage (numpy twin, for tests and small systems)."""
    n, d = diag.shape[0], diag.shape[1]
    a = np.zeros((n * d, n * d))
    for i in range(n):
        a[i * d:(i + 1) * d, i * d:(i + 1) * d] += diag[i]
    for p, (i, j) in enumerate(zip(pi, pj)):
        a[i * d:(i + 1) * d, j * d:(j + 1) * d] += off[p]
        a[j * d:(j + 1) * d, i * d:(i + 1) * d] += off[p].T
    return a


def to_csc(diag, off, pi, pj):
    """The same matrix as a scipy CSC matrix (for the direct solver)."""
    import scipy.sparse as sp

    n, d = diag.shape[0], diag.shape[1]
    ii = np.arange(n)
    rows_d = (ii[:, None, None] * d + np.arange(d)[None, :, None]) + 0 * np.arange(d)[None, None, :]
    cols_d = (ii[:, None, None] * d + np.arange(d)[None, None, :]) + 0 * np.arange(d)[None, :, None]
    rows_o = (pi[:, None, None] * d + np.arange(d)[None, :, None]) + 0 * np.arange(d)[None, None, :]
    cols_o = (pj[:, None, None] * d + np.arange(d)[None, None, :]) + 0 * np.arange(d)[None, :, None]
    rows = np.concatenate([rows_d.ravel(), rows_o.ravel(), cols_o.ravel()])
    cols = np.concatenate([cols_d.ravel(), cols_o.ravel(), rows_o.ravel()])
    vals = np.concatenate([diag.ravel(), off.ravel(), off.ravel()])
    return sp.csc_matrix((vals, (rows, cols)), shape=(n * d, n * d))

"""The velocity solvers (``run.solver``): D-ILU(0) kernels against their numpy twin, every solver
against the exact solve on a real sheared packing, and a short run unchanged in its statistics."""
from __future__ import annotations

import dataclasses
from copy import deepcopy
from types import SimpleNamespace

import numpy as np
import pytest

from sim_server.kernels.blocks import block_matvec, to_dense_np
from sim_server.kernels.dilu import (changed_rows, changed_rows_listed, column_lists, column_lists_np, dilu_factor,
                                     dilu_dense_np, pair_rows, pcg_dilu, refactor_rows, translation_deflation,
                                     unit_backward, unit_forward)
from sim_server.kernels.solve import SOLVERS, PcgDilu, ReusedLDL, direct_solve
from sim_server.simulation import build_engine, simulate

from conftest import small_scene


def _sheared(n: int | None = None, steps: int = 40):
    """The shipped steady-shear scene (N = 500 unless ``n``), stepped from its start."""
    eng = build_engine(small_scene(**({} if n is None else {"system.n": n})))
    for _ in range(steps):
        eng.step()
    return eng


def _residual(f, x) -> float:
    act = np.flatnonzero(f.coupled)
    y = np.empty_like(x)
    block_matvec(f.diag, f.off[act], f.pi[act], f.pj[act], x, y)
    return float(np.linalg.norm(f.rhs - y) / np.linalg.norm(f.rhs))


@pytest.fixture(scope="module")
def small_frame():
    """A real sheared packing small enough for dense twins (n = 80: the dense M is (480, 480))."""
    eng = _sheared(80)
    f = eng.frame
    act = np.flatnonzero(f.coupled)
    assert act.size > 80  # the matrix couples particles
    return f, act


def _factor(f, act):
    n = f.diag.shape[0]
    off, pi, pj = f.off[act], f.pi[act], f.pj[act]
    rows = pair_rows(pi, pj, n)
    chol, cinv, khat = (np.empty_like(f.diag) for _ in range(3))
    lhat = np.empty_like(off)
    bad = dilu_factor(f.diag, off, pi, *rows, chol, cinv, lhat, khat)
    return bad, rows, chol, cinv, lhat, khat


def _no_deflation(size: int):
    """The deflation arguments of :func:`pcg_dilu` for plain (undeflated) PCG."""
    return np.empty((size, 0)), np.empty((size, 0)), np.empty((0, 0))


def test_dilu_factor_and_sweeps_match_the_numpy_twin(small_frame):
    f, act = small_frame
    n, d = f.diag.shape[0], f.dof
    off, pi, pj = f.off[act], f.pi[act], f.pj[act]
    bad, rows, chol, cinv, lhat, khat = _factor(f, act)
    assert bad == -1
    piv_np, m = dilu_dense_np(f.diag, off, pi, pj)
    scale = np.abs(f.diag).max()
    assert np.abs(np.einsum("nab,ncb->nac", chol, chol) - piv_np).max() <= 1e-12 * scale
    assert np.abs(np.einsum("nab,nbc->nac", cinv, chol) - np.eye(d)).max() <= 1e-10
    assert np.abs(khat - (2.0 * np.eye(d) - np.einsum("nab,nbc,ndc->nad", cinv, f.diag, cinv))).max() <= 1e-10
    a = to_dense_np(f.diag, off, pi, pj)
    for i in range(n):  # D-ILU keeps A's diagonal blocks
        blk = np.s_[i * d:(i + 1) * d]
        assert np.abs(m[blk, blk] - a[blk, blk]).max() <= 1e-10 * scale
    # lhat[q] = C_i^-1 A_ik C_k^-T
    lo_ptr, lo_col, lo_pair = rows
    for i in range(n):
        for q in range(lo_ptr[i], lo_ptr[i + 1]):
            k = lo_col[q]
            a_ik = a[i * d:(i + 1) * d, k * d:(k + 1) * d]
            assert np.abs(lhat[q] - cinv[i] @ a_ik @ cinv[k].T).max() <= 1e-10 * np.abs(lhat[q]).max()
    # the preconditioner itself: M^-1 = S^-T Phat^-T Phat^-1 S^-1
    r = np.random.default_rng(3).normal(size=n * d)
    y, z = np.empty_like(r), np.empty_like(r)
    unit_forward(lo_ptr, lo_col, lhat, np.einsum("nab,nb->na", cinv, r.reshape(n, d)).ravel(), y)
    unit_backward(lo_ptr, lo_col, lhat, y, z)
    z = np.einsum("nba,nb->na", cinv, z.reshape(n, d)).ravel()
    ref = np.linalg.solve(m, r)
    assert np.abs(z - ref).max() <= 1e-8 * np.abs(ref).max()


def test_unrolled_6x6_kernels_are_the_generic_loops_bit_for_bit(small_frame):
    """The factorisation, the mat-vec and the sweeps written out for 6 x 6 blocks do the generic
    loops' sums in the same order: equal results, not merely close ones (a trajectory does not
    move with them)."""
    from sim_server.kernels.blocks import _block_matvec_d, block_apply
    from sim_server.kernels.dilu import _backward_rows_d, _factor_rows_d, _forward_rows_d, _minus_block_apply

    f, act = small_frame
    n, d = f.diag.shape[0], f.dof
    assert d == 6
    _, (lo_ptr, lo_col, lo_pair), chol, cinv, lhat, khat = _factor(f, act)
    generic_parts = [np.empty_like(a) for a in (chol, cinv, lhat, khat)]
    assert _factor_rows_d(f.diag, f.off[act], f.pi[act], lo_ptr, lo_col, lo_pair, *generic_parts, 0, n, d) == -1
    for fast_part, generic_part in zip((chol, cinv, lhat, khat), generic_parts):
        assert np.array_equal(fast_part, generic_part)
    r = np.random.default_rng(5).normal(size=n * d)
    fast, generic = np.empty_like(r), np.empty_like(r)
    block_matvec(f.diag, f.off[act], f.pi[act], f.pj[act], r, fast)
    _block_matvec_d(f.diag, f.off[act], f.pi[act], f.pj[act], r, generic, d)
    assert np.array_equal(fast, generic)
    unit_forward(lo_ptr, lo_col, lhat, r, fast)
    _forward_rows_d(lo_ptr, lo_col, lhat, r, generic, 0, n, d)
    assert np.array_equal(fast, generic)
    unit_backward(lo_ptr, lo_col, lhat, r, fast)
    _backward_rows_d(lo_ptr, lo_col, lhat, r, generic, 0, n, d)
    assert np.array_equal(fast, generic)
    p = np.random.default_rng(6).normal(size=n * d)
    _minus_block_apply(khat, r, p, fast)
    block_apply(khat, r, generic)
    assert np.array_equal(fast, p - generic)


def test_pcg_dilu_solves_the_dense_system(small_frame):
    f, act = small_frame
    _, rows, chol, cinv, lhat, khat = _factor(f, act)
    system = (f.diag, f.off[act], f.pi[act], f.pj[act])
    exact = np.linalg.solve(to_dense_np(*system), f.rhs)
    counts = {}
    for name, deflation in (("plain", _no_deflation(f.rhs.size)),
                            ("deflated", translation_deflation(*system, rows[0], rows[1], chol, cinv, lhat))):
        x = np.zeros(f.rhs.size)
        it, res = pcg_dilu(*system, rows[0], rows[1], chol, cinv, lhat, khat, f.rhs, x, 1e-10, 2000, *deflation)
        assert it > 0 and res <= 1e-10
        assert _residual(f, x) <= 1e-10
        assert np.abs(x - exact).max() <= 1e-6 * np.abs(exact).max()
        counts[name] = it
    assert counts["deflated"] < counts["plain"]


def test_translation_deflation_is_the_drag_felt_by_the_whole_suspension(small_frame):
    """``Z`` (all particles translating together) in the unit-pivot system, against dense twins:
    ``zt = W^T Z``, ``c = W^-1 A Z`` with ``M = W W^T``, ``W = S Phat``; and ``Z^T A Z`` is the sum of
    the particles' Stokes drags ``6 pi a`` (pair resistances and springs act on relative motion
    only), though the pair blocks are far larger."""
    f, act = small_frame
    n, d = f.diag.shape[0], f.dof
    system = (f.diag, f.off[act], f.pi[act], f.pj[act])
    _, (lo_ptr, lo_col, _), chol, cinv, lhat, khat = _factor(f, act)
    zt, c, einv = translation_deflation(*system, lo_ptr, lo_col, chol, cinv, lhat)
    z = np.zeros((n * d, 3))
    for a in range(3):
        z[a::d, a] = 1.0
    phat = np.eye(n * d)
    for i in range(n):
        for q in range(lo_ptr[i], lo_ptr[i + 1]):
            k = lo_col[q]
            phat[i * d:(i + 1) * d, k * d:(k + 1) * d] = lhat[q]
    s = np.zeros((n * d, n * d))
    for i in range(n):
        s[i * d:(i + 1) * d, i * d:(i + 1) * d] = chol[i]
    w = s @ phat
    a = to_dense_np(*system)
    assert np.abs(zt - w.T @ z).max() <= 1e-10 * np.abs(zt).max()
    assert np.abs(c - np.linalg.solve(w, a @ z)).max() <= 1e-8 * np.abs(c).max()
    drag = 6.0 * np.pi * f.radii.sum()
    e = np.linalg.inv(einv)
    assert np.abs(e - drag * np.eye(3)).max() <= 1e-6 * drag
    assert np.abs(f.diag[:, :3, :3]).max() > 30 * drag / n  # the mode is soft against the pair blocks


def _switched(f, act, p: int):
    """Copies of ``f``'s coupled system with pair ``act[p]`` given a tangential spring, as a contact
    that sticks (``k dt`` on the tangent plane of its translations): ``(diag, off)``."""
    diag, off = f.diag.copy(), f.off[act].copy()
    i, j = f.pi[act[p]], f.pj[act[p]]
    n_ij = f.sep[act[p]] / np.linalg.norm(f.sep[act[p]])
    k = np.zeros((f.dof, f.dof))
    k[:3, :3] = 300.0 * (np.eye(3) - np.outer(n_ij, n_ij))
    diag[i] += k
    diag[j] += k
    off[p] -= k
    return diag, off


def test_column_lists_match_the_twin(small_frame):
    """The counting sort gives the stable argsort's column lists, and each list names its column."""
    f, act = small_frame
    n = f.diag.shape[0]
    _, (lo_ptr, lo_col, lo_pair), *_ = _factor(f, act)
    lists = column_lists(lo_ptr, lo_col, n)
    for a, b in zip(lists, column_lists_np(lo_ptr, lo_col, n)):
        assert np.array_equal(a, b)
    up_ptr, up_q, q_row = lists
    for k in range(n):
        assert np.all(lo_col[up_q[up_ptr[k]:up_ptr[k + 1]]] == k)
    assert np.all((lo_ptr[q_row] <= np.arange(lo_col.size)) & (np.arange(lo_col.size) < lo_ptr[q_row + 1]))


def test_refactor_rows_over_every_row_is_the_full_factorisation(small_frame):
    f, act = small_frame
    n = f.diag.shape[0]
    off, pi = f.off[act], f.pi[act]
    _, (lo_ptr, lo_col, lo_pair), *full = _factor(f, act)
    again = [np.full_like(a, np.nan) for a in full]
    assert refactor_rows(f.diag, off, pi, lo_ptr, lo_col, lo_pair, *column_lists(lo_ptr, lo_col, n),
                         np.arange(n), *again) == -1
    for a, b in zip(full, again):
        assert np.array_equal(a, b)


def test_refactored_rows_keep_eisenstats_identity_and_solve_the_new_system(small_frame):
    """After a contact switches, only its rows and their later neighbours are factorised again;
    the other pivots are the old matrix's, yet ``lhat`` and ``khat`` are the new matrix scaled by
    one set of pivots, so the PCG solves the *new* system (``dilu`` module docstring)."""
    f, act = small_frame
    n, d = f.diag.shape[0], f.dof
    pi, pj = f.pi[act], f.pj[act]
    _, (lo_ptr, lo_col, lo_pair), chol, cinv, lhat, khat = _factor(f, act)
    old_cinv = cinv.copy()
    # a pair in the middle of the order: its refactorised rows have later neighbours that are not
    # refactorised, whose pair blocks must be rescaled by the new pivots
    p = int(np.argmin(np.abs(np.minimum(pi, pj) - n // 2)))
    diag, off = _switched(f, act, p)
    lists = column_lists(lo_ptr, lo_col, n)
    changed = np.zeros(n, bool)
    changed[[pi[p], pj[p]]] = True
    changed[lists[2][changed[lo_col]]] = True
    rows = np.flatnonzero(changed)
    assert refactor_rows(diag, off, pi, lo_ptr, lo_col, lo_pair, *lists, rows, chol, cinv, lhat, khat) == -1
    kept = ~changed
    assert kept.sum() > n // 2 and np.array_equal(cinv[kept], old_cinv[kept])
    assert not np.isin(lists[2][np.isin(lo_col, rows)], rows).all()  # such neighbours exist
    assert not np.allclose(cinv[changed], old_cinv[changed])
    a = to_dense_np(diag, off, pi, pj)
    for i in range(n):
        for q in range(lo_ptr[i], lo_ptr[i + 1]):
            k = lo_col[q]
            a_ik = a[i * d:(i + 1) * d, k * d:(k + 1) * d]
            assert np.abs(lhat[q] - cinv[i] @ a_ik @ cinv[k].T).max() <= 1e-10 * max(1.0, np.abs(lhat[q]).max())
    assert np.abs(khat - (2.0 * np.eye(d) - np.einsum("nab,nbc,ndc->nad", cinv, diag, cinv))).max() <= 1e-10
    x = np.zeros(f.rhs.size)
    it, res = pcg_dilu(diag, off, pi, pj, lo_ptr, lo_col, chol, cinv, lhat, khat, f.rhs, x, 1e-10, 2000,
                       *translation_deflation(diag, off, pi, pj, lo_ptr, lo_col, chol, cinv, lhat))
    assert it > 0 and res <= 1e-10
    exact = np.linalg.solve(a, f.rhs)
    assert np.abs(x - exact).max() <= 1e-6 * np.abs(exact).max()


def test_changed_rows_copies_the_changed_blocks_and_lists_the_rows_to_refactorise(small_frame):
    """The numba kernel against its numpy twin: after one contact switches, the rows whose blocks
    changed (the pair's two particles) and their later neighbours; the ordered copy (here in
    reverse order) holds the new blocks afterwards."""
    f, act = small_frame
    n = f.diag.shape[0]
    perm = np.arange(n)[::-1].copy()
    inv = np.empty(n, np.int64)
    inv[perm] = np.arange(n)
    pi, pj = inv[f.pi[act]], inv[f.pj[act]]
    lo_ptr, lo_col, _ = pair_rows(pi, pj, n)
    q_row = column_lists(lo_ptr, lo_col, n)[2]
    p = int(np.argmin(np.abs(np.minimum(pi, pj) - n // 2)))
    new_diag, new_off = _switched(f, act, p)
    full_off = f.off.copy()
    full_off[act] = new_off
    diag, off = f.diag[perm].copy(), f.off[act].copy()
    rows = changed_rows(new_diag, perm, full_off, act, diag, off, pi, pj, lo_col, q_row)
    expected = np.zeros(n, bool)
    expected[[pi[p], pj[p]]] = True
    expected[q_row[expected[lo_col]]] = True
    assert np.array_equal(rows, np.flatnonzero(expected)) and rows.size > 2
    assert np.array_equal(diag, new_diag[perm]) and np.array_equal(off, new_off)
    assert changed_rows(new_diag, perm, full_off, act, diag, off, pi, pj, lo_col, q_row).size == 0
    # the same when only the switched pair is named (plus a pair outside the ordered system)
    diag, off = f.diag[perm].copy(), f.off[act].copy()
    q_of = np.full(f.pi.size, -1, np.int64)
    q_of[act] = np.arange(act.size)
    outside = np.setdiff1d(np.arange(f.pi.size), act)[:1]
    listed = np.concatenate([[act[p]], outside]).astype(np.int64)
    rows_listed = changed_rows_listed(new_diag, full_off, f.pi, f.pj, listed, perm, inv, q_of, diag, off, lo_col,
                                      q_row)
    assert np.array_equal(rows_listed, rows)
    assert np.array_equal(diag, new_diag[perm]) and np.array_equal(off, new_off)


def test_a_similar_solve_refactorises_part_and_needs_about_the_iterations_of_a_fresh_one(sheared):
    """``PcgDilu.solve(similar=True)`` on the shipped N = 500 packing after one contact switched: a
    solution to ``tol`` from a partial refactorisation (most pivots kept), within a few iterations
    of a fresh factorisation's; with another pair list it orders and factorises afresh."""
    f = deepcopy(sheared.frame)
    act = np.flatnonzero(f.coupled)
    tol = sheared.settings.tol
    pcg = PcgDilu()
    assert pcg.solve(f, np.zeros(f.rhs.size), tol, 2000)[0] > 0
    pivots = 4 if pcg._in_modes else 3  # cinv's place in the preconditioner tuple
    old_cinv = pcg._system[1][pivots].copy()
    diag, off = _switched(f, act, int(np.argmin(f.gap[act])))
    f.diag[:], f.off[act] = diag, off
    x_fresh, x_similar = np.zeros(f.rhs.size), np.zeros(f.rhs.size)
    it_fresh, _ = PcgDilu().solve(f, x_fresh, tol, 2000)
    it_similar, res = pcg.solve(f, x_similar, tol, 2000, similar=True)
    assert 0 < it_similar <= it_fresh + 5 and res <= tol and _residual(f, x_similar) <= tol
    moved = (pcg._system[1][pivots] != old_cinv).any(axis=(1, 2))
    assert 2 <= moved.sum() < f.diag.shape[0] // 10
    other = deepcopy(f)  # the same matrix over the pairs listed in reverse
    for name in ("pi", "pj", "off", "coupled"):
        setattr(other, name, getattr(f, name)[::-1].copy())
    x = np.zeros(f.rhs.size)
    assert pcg.solve(other, x, tol, 2000, similar=True)[1] <= tol and pcg.orderings == 2
    assert np.abs(x - x_fresh).max() <= 1e-3 * np.abs(x_fresh).max()


def test_broken_pivot_is_reported_and_falls_back_to_block_jacobi():
    """A symmetric positive definite triangle whose D-ILU pivot is negative: 1 x 1 blocks,
    ``A = [[1, a, a], [a, 1, a], [a, a, 1]]`` with ``a = 0.7`` gives ``D_3 = 1 - a^2 - a^2 / (1 - a^2) < 0``."""
    a = 0.7
    f = SimpleNamespace(diag=np.ones((3, 1, 1)), off=np.full((3, 1, 1), a), pi=np.array([0, 0, 1]),
                        pj=np.array([1, 2, 2]), coupled=np.ones(3, np.int8), rhs=np.array([1.0, -2.0, 0.5]))
    assert np.linalg.eigvalsh(to_dense_np(f.diag, f.off, f.pi, f.pj)).min() > 0
    assert _factor(f, np.arange(3))[0] == 2
    solver = PcgDilu()
    x = np.zeros(3)
    it, res = solver.solve(f, x, 1e-12, 100)
    assert it > 0 and res <= 1e-12 and solver.fallbacks == 1
    assert np.allclose(x, np.linalg.solve(to_dense_np(f.diag, f.off, f.pi, f.pj), f.rhs), rtol=1e-10)


@pytest.fixture(scope="module")
def sheared():
    """The shipped steady-shear scene (N = 500, phi = 0.55, friction, rotation) after 40 steps."""
    return _sheared()


@pytest.mark.parametrize("solver", SOLVERS)
def test_each_solver_gives_the_direct_velocities(sheared, solver):
    """Cold-started (the warm start would already be this frame's solution), each solver reaches
    the tolerance ``tol`` in the residual, and its velocities differ from the exact ones by no more
    than that residual allows: ``|dx| <= |r| / lambda_min(A) <= tol |b| / lambda_min(R_one-body)``
    (the pair resistances add positive semi-definite blocks to the one-body drag)."""
    eng = sheared
    f = eng.frame
    exact = direct_solve(f)
    saved = eng.settings, eng.vel.copy()
    try:
        eng.settings = dataclasses.replace(eng.settings, solver=solver)
        eng.vel[:] = 0.0
        v, it = eng._solve(f, eng.settings.tol)
    finally:
        eng.settings, eng.vel[:] = saved[0], saved[1]
    tol = eng.settings.tol
    assert it >= 1
    assert _residual(f, v.ravel()) <= (tol if solver.startswith("cg") else 1e-12)
    lam = np.linalg.eigvalsh(eng._one_body_diagonal()).min()
    assert np.linalg.norm(v.ravel() - exact) <= tol * np.linalg.norm(f.rhs) / lam
    if solver.startswith("cg"):
        assert np.linalg.norm(v.ravel() - exact) > 0  # an iterative answer, not the exact one


def test_dilu_needs_fewer_iterations_than_block_jacobi(sheared):
    eng = sheared
    counts = {}
    for solver in ("cg", "cg-jacobi"):
        saved = eng.settings, eng.vel.copy()
        eng.settings = dataclasses.replace(eng.settings, solver=solver)
        eng.vel[:] = 0.0
        counts[solver] = eng._solve(eng.frame, eng.settings.tol)[1]
        eng.settings, eng.vel[:] = saved[0], saved[1]
    assert 0 < counts["cg"] < 0.6 * counts["cg-jacobi"]


def test_deflation_cuts_the_iterations_of_a_full_solve_not_of_a_trial(sheared):
    """On the shipped N = 500 packing, deflating the common translation (the smallest eigenvalues:
    the Stokes drag alone resists it) takes fewer iterations to the scene's tolerance, from the
    same cold start, to velocities closer to the exact ones: its residual carries no net force
    (``Z^T r = 0``), and since ``A Z`` is the drag alone, the particles' mean velocity is exact to
    rounding, where plain D-ILU leaves its largest error. A solve looser than ``DEFLATE_BELOW``
    (the active set's trials) runs undeflated, identical to plain D-ILU."""
    from sim_server.kernels.solve import DEFLATE_BELOW

    f, tol = sheared.frame, sheared.settings.tol
    exact = direct_solve(f)
    runs = {}
    for deflate in (True, False):
        for t in (tol, 10 * DEFLATE_BELOW):
            x = np.zeros(f.rhs.size)
            it, res = PcgDilu(deflate=deflate).solve(f, x, t, 2000)
            assert it > 0 and res <= t
            runs[deflate, t] = it, x
    assert runs[True, tol][0] < 0.9 * runs[False, tol][0]
    err = {deflate: runs[deflate, tol][1] - exact for deflate in (True, False)}
    assert np.linalg.norm(err[True]) < np.linalg.norm(err[False]) <= tol * np.linalg.norm(exact) * 1e3
    mean = {deflate: np.abs(e.reshape(f.n, -1)[:, :3].mean(axis=0)).max() for deflate, e in err.items()}
    assert mean[True] < 1e-6 * np.abs(exact).max() < mean[False]
    assert runs[True, 10 * DEFLATE_BELOW][0] == runs[False, 10 * DEFLATE_BELOW][0]
    assert np.array_equal(runs[True, 10 * DEFLATE_BELOW][1], runs[False, 10 * DEFLATE_BELOW][1])


def test_reused_ldl_keeps_its_analysis_while_the_pair_list_holds(sheared):
    f = sheared.frame
    ldl = ReusedLDL()
    x1 = ldl.solve(f)
    f2 = SimpleNamespace(diag=f.diag * 2.0, off=f.off * 2.0, pi=f.pi, pj=f.pj, rhs=f.rhs)
    x2 = ldl.solve(f2)
    assert ldl.analyses == 1
    assert np.allclose(x2, 0.5 * x1, rtol=1e-10, atol=1e-12 * np.abs(x1).max())
    f3 = SimpleNamespace(diag=f.diag, off=f.off[1:], pi=f.pi[1:], pj=f.pj[1:], rhs=f.rhs)
    ldl.solve(f3)
    assert ldl.analyses == 2


def test_unknown_solver_is_refused_by_the_engine(sheared):
    from sim_server.engine import Engine

    eng = sheared
    bad = dataclasses.replace(eng.settings, solver="gmres")
    with pytest.raises(ValueError, match="unknown solver 'gmres'"):
        Engine(eng.pos, eng.radii, eng.box, eng.effects, eng.dof == 6, eng.flow, bad)


def test_short_run_is_statistically_unchanged():
    """The same short run with D-ILU PCG and with block-Jacobi PCG: their sample means of eta_r
    agree within three combined standard errors (trajectories part at the tolerance's level, so
    only statistics can agree). n = 100 and strain 0.3 keep it to a minute; the shipped N = 500
    costs several."""
    sets = {"system.n": 100, "run.preshear": 0.05, "run.strain": 0.3, "run.sample_every": 0.01}
    eta = {}
    for solver in ("cg", "cg-jacobi"):
        rows = simulate(small_scene(**sets, **{"run.solver": solver})).rows
        eta[solver] = np.array([r["eta_r"] for r in rows])
    a, b = eta["cg"], eta["cg-jacobi"]
    assert a.size == b.size == 30
    assert not np.array_equal(a, b)
    sem = np.sqrt(a.var(ddof=1) / a.size + b.var(ddof=1) / b.size)
    assert abs(a.mean() - b.mean()) <= 3 * sem


def test_bench_solver_measures_every_method_on_the_same_matrices():
    """The benchmark's own code path (not its timings): every method gives a row, the iterative
    ones reach the tolerance, the direct ones the exact answer. n = 60, 2 matrices: seconds."""
    from shearloop.bench.solver import METHODS, measure

    rows = measure(60, 0.55, 2, 1e-6, METHODS, repeat=1)
    by = {r["method"]: r for r in rows}
    assert set(METHODS) <= set(by)
    for name in METHODS:
        r = by[name]
        assert r["median_ms"] > 0 and r["iterations"] >= 1
        assert r["residual"] <= (1e-6 if name.startswith("cg") else 1e-12)
    assert by["cg-jacobi warm"]["ratio"] == 1.0
    assert by["(info)"]["orderings"] >= 1 and by["(info)"]["analyses"] >= 1


def test_bench_solver_steps_time_each_variant_from_one_state():
    """``bench solver --steps``: every variant (block Jacobi, D-ILU, D-ILU undeflated) steps from a
    copy of the same state; ratios are to the first. n = 60, 3 steps: seconds."""
    from shearloop.bench.solver import STEP_VARIANTS, measure_steps

    rows = measure_steps(60, 0.55, 3, rounds=1)
    assert [r["solver"] for r in rows] == list(STEP_VARIANTS)
    assert all(r["cpu_ms"] > 0 and r["its"] > 0 for r in rows) and rows[0]["ratio"] == 1.0


def test_a_reused_factorisation_solves_as_a_fresh_one(sheared):
    """``reuse`` (the refinement of a trial solve) keeps the last call's ordered system and
    factorisation: the answer is bit for bit the fresh solve's, and reaches the tolerance."""
    f = sheared.frame
    trial, x = PcgDilu(), np.zeros(f.rhs.size)
    trial.solve(f, x, 1e-3, 2000)
    assert 1e-6 < _residual(f, x) <= 1e-3
    refined, fresh = x.copy(), x.copy()
    kept = trial._system
    it_reused, _ = trial.solve(f, refined, 1e-6, 2000, reuse=True)
    assert trial._system is kept  # not factorised again
    it_fresh, _ = PcgDilu().solve(f, fresh, 1e-6, 2000)
    assert it_reused == it_fresh > 0
    assert np.array_equal(refined, fresh)
    assert _residual(f, refined) <= 1e-6


def test_trial_solves_end_the_step_on_a_solution_to_tol():
    """The active set's trial solves (``friction_trial_tol`` = 1e-2, shipped) against full solves
    (``friction_trial_tol = tol``) from the same state and step: both end on velocities within
    ``tol`` of the system of the states they keep, with at most ``friction_tolerance`` of the
    contacts left to switch on those velocities. Over ten steps from the same state the trial
    solves need fewer CG iterations (one step alone may settle at once either way)."""
    eng = _sheared()  # its own (the fixture's may hold an LDL factorisation, which does not copy)
    shipped = eng.settings.friction_trial_tol
    assert shipped == 1e-2  # the shipped setting is the one tested
    iterations = {}
    for trial_tol in (eng.settings.tol, shipped):
        copy = deepcopy(eng)
        copy.settings = dataclasses.replace(eng.settings, friction_trial_tol=trial_tol)
        copy._first_solve_settles = False  # this step's first guess needs revising: trial solves
        fr = copy.effect("friction")
        ev = copy.evaluate(copy.pos, copy.strain_xy, copy.strain_zy, copy.time, copy._dt_next)
        assert _residual(copy.frame, ev.vel.ravel()) <= copy.settings.tol
        switches, contacts = fr.revise(copy.frame, ev.vel, copy._dt_next)
        fr.settle()
        assert contacts > 100 and switches <= copy.settings.friction_tolerance * contacts
        copy = deepcopy(eng)
        copy.settings = dataclasses.replace(eng.settings, friction_trial_tol=trial_tol)
        iterations[trial_tol] = sum(copy.step()[1].iterations for _ in range(10))
    assert iterations[shipped] < 0.8 * iterations[eng.settings.tol]


@pytest.mark.parametrize("solver", ["ldl", "direct"])
def test_exact_solvers_take_no_trial_solves(sheared, solver):
    """A trial solve is only cheaper for an iterative solver: with an exact one each active-set
    pass is one solve, with or without ``friction_trial_tol``."""
    eng = sheared
    fr = eng.effect("friction")
    saved = fr.state(), fr._slip.copy(), eng.vel.copy(), eng.settings
    passes = {}
    try:
        for trial_tol in (1e-3, 1e-6):
            fr.restore(saved[0])
            fr._slip, eng.vel[:] = saved[1].copy(), saved[2]
            eng.settings = dataclasses.replace(saved[3], solver=solver, friction_trial_tol=trial_tol)
            eng._first_solve_settles = False
            passes[trial_tol] = eng.evaluate(eng.pos, eng.strain_xy, eng.strain_zy, eng.time, eng._dt_next).passes
    finally:
        fr.restore(saved[0])
        fr._slip, eng.vel[:], eng.settings = saved[1], saved[2], saved[3]
    assert passes[1e-3] == passes[1e-6] >= 1


def test_the_pairs_friction_names_are_all_the_blocks_a_pass_changes():
    """Between the active set's passes the engine names the contacts that switched
    (``Friction.switched``) and the solver compares only their blocks; comparing every block
    instead takes the same steps bit for bit, so no changed block goes unseen (the shipped
    steady-shear scene, N = 500, 40 steps from its packing, then 15 steps each way)."""
    named = _sheared()
    every = deepcopy(named)
    every._pcg.listed = False
    before = named._pcg.listed_updates, every._pcg.listed_updates
    for _ in range(15):
        named.step()
        every.step()
    assert named._pcg.listed_updates > before[0] and every._pcg.listed_updates == before[1]
    assert np.array_equal(named.pos, every.pos) and np.array_equal(named.vel, every.vel)

"""The D-ILU(0) PCG over pair blocks in mode form (:mod:`sim_server.kernels.dilu_modes`): the
assembled blocks are of that form, its sweeps are the scaled-block sweeps of :mod:`.dilu`, its PCG
solves the dense system, and a block of another form sends :class:`PcgDilu` to the dense blocks."""
from __future__ import annotations

from copy import deepcopy

import numpy as np
import pytest

from sim_server.kernels.blocks import to_dense_np
from sim_server.kernels.dilu import dilu_factor, pair_rows, pcg_dilu, translation_deflation, unit_backward, unit_forward
from sim_server.kernels.dilu_modes import (MODE_RTOL, backward_modes, factor_modes, forward_modes, mode_block_np,
                                           mode_blocks, pcg_modes, scaled_residual_modes, translation_deflation_modes)
from sim_server.kernels.solve import PcgDilu
from sim_server.simulation import build_engine

from conftest import small_scene


@pytest.fixture(scope="module")
def ordered():
    """The shipped steady-shear scene at N = 80 after 40 steps (friction, rotation: every effect's
    blocks), its coupled pairs in row order as :class:`PcgDilu` keeps them, and the frame."""
    eng = build_engine(small_scene(**{"system.n": 80}))
    for _ in range(40):
        eng.step()
    f = eng.frame
    n = f.diag.shape[0]
    act = np.flatnonzero(f.coupled)
    assert act.size > n and (f.gap[act] < 0).any()  # lubrication and contacts
    lo_ptr, lo_col, lo_pair = pair_rows(f.pi[act], f.pj[act], n)
    sel = act[lo_pair]
    return f, sel, (f.diag, f.off[sel], f.pi[sel], f.pj[sel]), lo_ptr, lo_col


def _modes(f, sel, system, lo_ptr):
    modes = np.empty((sel.size, 8))
    bad = mode_blocks(system[1], system[2], lo_ptr, f.sep, f.dist, sel, modes, np.arange(f.diag.shape[0]), MODE_RTOL)
    return bad, modes


def _a_ik(system, lo_ptr, i, q):
    off, pi = system[1], system[2]
    return off[q] if pi[q] == i else off[q].T


def test_assembled_blocks_are_in_mode_form_and_a_twist_is_not(ordered):
    """Every coupled block (lubrication, dashpot, normal and tangential springs) is rebuilt from
    its eight numbers to rounding; a twisting resistance (``n n`` in the rotation block, no mode
    of the model) and a NaN are refused, by the pair's index."""
    f, sel, system, lo_ptr, _ = ordered
    bad, modes = _modes(f, sel, system, lo_ptr)
    assert bad == -1
    for i in range(f.diag.shape[0]):
        for q in range(lo_ptr[i], lo_ptr[i + 1]):
            a_ik = _a_ik(system, lo_ptr, i, q)
            assert np.abs(mode_block_np(modes[q]) - a_ik).max() <= 1e-12 * np.abs(a_ik).max()
    q = lo_ptr.searchsorted(40)  # a pair of a row in the middle
    twisted = list(system)
    twisted[1] = system[1].copy()
    n_ij = f.sep[sel[q]] / f.dist[sel[q]]
    twisted[1][q, 3:, 3:] += 1e-6 * np.abs(system[1][q]).max() * np.outer(n_ij, n_ij)
    assert _modes(f, sel, twisted, lo_ptr)[0] == q
    twisted[1][q] = system[1][q]
    twisted[1][q, 0, 0] = np.nan  # not finite: refused, not passed on
    assert _modes(f, sel, twisted, lo_ptr)[0] == q


def test_mode_sweeps_are_the_scaled_block_sweeps(ordered):
    """The pivots are :func:`dilu_factor`'s bit for bit; the sweeps and the residual map agree with
    the scaled blocks ``Lhat_ik = C_i^-1 A_ik C_k^-T`` to rounding, and ``s = S^-T y``."""
    f, sel, system, lo_ptr, lo_col = ordered
    n = f.diag.shape[0]
    _, modes = _modes(f, sel, system, lo_ptr)
    dense = [np.empty_like(f.diag) for _ in range(3)]
    lhat = np.empty_like(system[1])
    assert dilu_factor(system[0], system[1], system[2], lo_ptr, lo_col, np.arange(sel.size), dense[0], dense[1],
                       lhat, dense[2]) == -1
    chol, cinv, khat = (np.full_like(f.diag, np.nan) for _ in range(3))
    assert factor_modes(system[0], system[1], system[2], lo_ptr, lo_col, np.arange(n), chol, cinv, khat) == -1
    for a, b in zip((chol, cinv, khat), dense):
        assert np.array_equal(a, b)
    r = np.random.default_rng(7).normal(size=6 * n)
    sweeps = ((forward_modes, unit_forward, ()), (backward_modes, unit_backward, (np.empty(6 * n),)))
    for sweep, ref_sweep, extra in sweeps:
        y, s, ref = np.empty(6 * n), np.empty(6 * n), np.empty(6 * n)
        sweep(lo_ptr, lo_col, modes, cinv, r, y, s, *extra)
        ref_sweep(lo_ptr, lo_col, lhat, r, ref)
        assert np.abs(y - ref).max() <= 1e-12 * np.abs(ref).max()
        assert np.abs(s - np.einsum("nba,nb->na", cinv, y.reshape(n, 6)).ravel()).max() <= 1e-14 * np.abs(s).max()
    out, s = np.empty(6 * n), np.empty(6 * n)
    scaled_residual_modes(lo_ptr, lo_col, modes, chol, cinv, r, s, out)
    phat_r = r.copy()
    for i in range(n):
        for q in range(lo_ptr[i], lo_ptr[i + 1]):
            phat_r[6 * i:6 * i + 6] += lhat[q] @ r[6 * lo_col[q]:6 * lo_col[q] + 6]
    ref = np.einsum("nab,nb->na", chol, phat_r.reshape(n, 6)).ravel()
    assert np.abs(out - ref).max() <= 1e-12 * np.abs(ref).max()


def test_pcg_modes_solves_the_dense_system_as_the_scaled_blocks_do(ordered):
    """Plain and deflated, to a relative residual of 1e-10, the exact velocities; the deflation
    space is the scaled blocks' to rounding, and the iterations are theirs (the same Krylov space)."""
    f, sel, system, lo_ptr, lo_col = ordered
    n = f.diag.shape[0]
    _, modes = _modes(f, sel, system, lo_ptr)
    chol, cinv, khat = (np.empty_like(f.diag) for _ in range(3))
    lhat = np.empty_like(system[1])
    dilu_factor(*system[:3], lo_ptr, lo_col, np.arange(sel.size), chol, cinv, lhat, khat)
    rhs = f.rhs.reshape(n, 6).ravel()
    exact = np.linalg.solve(to_dense_np(*system), rhs)
    deflated = translation_deflation_modes(*system, lo_ptr, lo_col, modes, chol, cinv)
    for a, b in zip(deflated, translation_deflation(*system, lo_ptr, lo_col, chol, cinv, lhat)):
        assert a.shape == b.shape and np.abs(a - b).max() <= 1e-10 * np.abs(b).max()
    empty = (np.empty((rhs.size, 0)), np.empty((rhs.size, 0)), np.empty((0, 0)))
    for deflation in (empty, deflated):
        x, x_dense = np.zeros(rhs.size), np.zeros(rhs.size)
        it, res = pcg_modes(*system, lo_ptr, lo_col, modes, chol, cinv, khat, rhs, x, 1e-10, 2000, *deflation)
        it_dense, _ = pcg_dilu(*system, lo_ptr, lo_col, chol, cinv, lhat, khat, rhs, x_dense, 1e-10, 2000, *deflation)
        assert it > 0 and res <= 1e-10 and abs(it - it_dense) <= 1
        assert np.abs(x - exact).max() <= 1e-6 * np.abs(exact).max()


def test_pcg_dilu_takes_the_dense_blocks_when_a_block_is_not_in_mode_form(ordered):
    """:class:`PcgDilu` solves in mode form by default and to the same tolerance as with dense
    blocks; given a twisting resistance (kept positive definite) it counts the factorisation, uses
    the dense blocks and still solves the system; a similar solve re-reads the modes it changed."""
    f = deepcopy(ordered[0])
    act = np.flatnonzero(f.coupled)
    x_modes, x_dense = np.zeros(f.rhs.size), np.zeros(f.rhs.size)
    modes, dense = PcgDilu(), PcgDilu(modes=False)
    it_modes, res = modes.solve(f, x_modes, 1e-8, 2000)
    it_dense, _ = dense.solve(f, x_dense, 1e-8, 2000)
    assert modes._in_modes and not dense._in_modes and res <= 1e-8 and abs(it_modes - it_dense) <= 1
    assert np.abs(x_modes - x_dense).max() <= 1e-5 * np.abs(x_dense).max()
    p = act[np.argmin(f.gap[act])]
    n_ij = f.sep[p] / f.dist[p]
    q = int(np.flatnonzero(modes._pattern[1] == p)[0])  # its place in the ordered pairs
    t_p = modes._system[1][2][q, 4]
    k = np.zeros((6, 6))
    k[:3, :3] = 300.0 * (np.eye(3) - np.outer(n_ij, n_ij))  # a sticking spring: still mode form
    f.diag[f.pi[p]] += k
    f.diag[f.pj[p]] += k
    f.off[p] -= k
    x = np.zeros(f.rhs.size)
    assert modes.solve(f, x, 1e-8, 2000, similar=True)[1] <= 1e-8 and modes._in_modes and modes.dense_blocks == 0
    assert modes._system[1][2][q, 4] == pytest.approx(t_p - 300.0, rel=1e-12)  # the spring's tangential part
    twist = 300.0 * np.outer(n_ij, n_ij)
    f.diag[f.pi[p], 3:, 3:] += twist
    f.diag[f.pj[p], 3:, 3:] += twist
    f.off[p, 3:, 3:] -= twist
    x = np.zeros(f.rhs.size)
    it, res = modes.solve(f, x, 1e-8, 2000)
    assert it > 0 and res <= 1e-8 and not modes._in_modes and modes.dense_blocks == 1
    ref = np.linalg.solve(to_dense_np(f.diag, f.off[act], f.pi[act], f.pj[act]), f.rhs)
    assert np.abs(x - ref).max() <= 1e-5 * np.abs(ref).max()

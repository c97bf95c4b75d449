"""Both cores: the parallel kernels against their sequential forms, determinism for a given thread
count, 1 and 2 threads agreeing to the solver tolerance, and ``run.threads`` at the scene edge."""
from __future__ import annotations

import numba
import numpy as np
import pytest

from sim_server.kernels.blocks import block_matvec, to_dense_np
from sim_server.kernels.dilu import dilu_factor, pair_rows, unit_backward, unit_forward
from sim_server.kernels.dilu_parts import backward_levels, factor_levels_all, forward_levels
from sim_server.kernels.modes import CHUNK, assemble_modes, mode_forces, mode_matrix_np
from sim_server.kernels.solve import PcgDilu
from sim_server.simulation import build_engine

from conftest import small_scene

two_threads = pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two numba threads")


@pytest.fixture
def threads():
    """Set numba's thread count inside a test; restored afterwards."""
    before = numba.get_num_threads()
    yield numba.set_num_threads
    numba.set_num_threads(before)


@pytest.fixture(scope="module")
def sheared():
    """The shipped steady-shear scene at N = 400 (two ranges of 200) after 15 steps, one thread."""
    eng = build_engine(small_scene(**{"system.n": 400, "run.threads": 1}))
    for _ in range(15):
        eng.step()
    return eng


def _ordered(f, parts):
    """The system of ``f`` in the slab-level order: ``(solver, diag, off, pi, pj, rhs)``."""
    s = PcgDilu(parts=parts)
    s._ordering(f)
    n, d = f.diag.shape[0], f.dof
    act = np.flatnonzero(f.coupled)
    inv = s._inv
    return s, f.diag[s._perm], f.off[act], inv[f.pi[act]], inv[f.pj[act]], f.rhs.reshape(n, d)[s._perm].ravel()


@pytest.mark.parametrize("parts", [2, 3])
def test_no_listed_pair_joins_two_ranges_of_one_level(sheared, parts):
    f = sheared.frame
    s = PcgDilu(parts=parts)
    s._ordering(f)
    n = f.diag.shape[0]
    assert np.array_equal(np.sort(s._perm), np.arange(n))
    bounds = s._bounds
    assert bounds[0] == 0 and bounds[-1] == n and np.all(np.diff(bounds) >= 0)
    rng = np.searchsorted(bounds, np.arange(n), side="right") - 1  # range of each new row
    a, b = rng[s._inv[f.pi]], rng[s._inv[f.pj]]
    same_level = a // parts == b // parts
    assert np.all(a[same_level] == b[same_level])
    assert np.diff(bounds)[:parts].min() > 0.25 * n / parts  # level 0 holds most rows


def test_level_factor_and_sweeps_are_the_sequential_dilu_of_the_same_order(sheared, threads):
    """Same rows in the same order: the factor is bit-identical to :func:`dilu_factor`; the sweeps
    (gathering instead of scattering) agree to rounding."""
    threads(2)
    s, diag, off, pi, pj, _ = _ordered(sheared.frame, 2)
    n, d = diag.shape[0], diag.shape[1]
    lo_ptr, lo_col, up_ptr, up_row, lup, chol, cinv, lhat, khat = factor_levels_all(diag, off, pi, pj, s._bounds, 2)
    rows = pair_rows(pi, pj, n)
    ref = [np.empty_like(diag) for _ in range(3)] + [np.empty_like(off)]
    assert dilu_factor(diag, off, pi, *rows, ref[0], ref[1], ref[3], ref[2]) == -1
    assert np.array_equal(chol, ref[0]) and np.array_equal(cinv, ref[1])
    assert np.array_equal(khat, ref[2]) and np.array_equal(lhat, ref[3])
    r = np.random.default_rng(5).normal(size=n * d)
    y, y_ref = np.empty_like(r), np.empty_like(r)
    forward_levels(lo_ptr, lo_col, lhat, r, y, s._bounds, 2)
    unit_forward(lo_ptr, lo_col, lhat, r, y_ref)
    assert np.abs(y - y_ref).max() <= 1e-12 * np.abs(y_ref).max()
    backward_levels(up_ptr, up_row, lup, r, y, s._bounds, 2)
    unit_backward(lo_ptr, lo_col, lhat, r, y_ref)
    assert np.abs(y - y_ref).max() <= 1e-12 * np.abs(y_ref).max()


@two_threads
def test_parallel_solve_is_bit_identical_for_one_and_two_threads(sheared, threads):
    """For a given ordering the sums do not depend on the thread count; and the solve reaches
    the tolerance in the true residual."""
    f = sheared.frame
    out = []
    for t in (1, 2, 2):
        threads(t)
        x = np.zeros(f.rhs.size)
        it, res = PcgDilu(parts=2).solve(f, x, 1e-8, 2000)
        out.append(x)
    assert it > 0 and res <= 1e-8
    assert np.array_equal(out[0], out[1]) and np.array_equal(out[1], out[2])
    act = np.flatnonzero(f.coupled)
    y = np.empty_like(x)
    block_matvec(f.diag, f.off[act], f.pi[act], f.pj[act], x, y)
    assert np.linalg.norm(f.rhs - y) <= 1e-8 * np.linalg.norm(f.rhs)


@two_threads
def test_assembly_is_bit_identical_across_thread_counts_and_matches_the_twin(threads):
    """``assemble_modes`` and ``mode_forces`` on a random cluster with enough pairs for their
    parallel forms: 1 thread (the sequential loops) and 2 threads give the same bits, and the dense
    matrix, forces, stresslets and dissipation are the pairs' numpy-twin values summed."""
    rng = np.random.default_rng(11)
    n, dof = 120, 6
    pos = rng.uniform(0, 8, size=(n, 3))
    ii, jj = np.triu_indices(n, 1)
    keep = np.linalg.norm(pos[jj] - pos[ii], axis=1) < 3.0
    pi, pj = ii[keep].astype(np.int64), jj[keep].astype(np.int64)
    sep = pos[pj] - pos[pi]
    dist = np.linalg.norm(sep, axis=1)
    coef = np.column_stack([rng.uniform(0.1, 5, pi.size), rng.uniform(0, 2, pi.size), rng.uniform(0, 1, pi.size),
                            rng.uniform(0.5, 1.2, pi.size), rng.uniform(0.5, 1.2, pi.size)])
    coef[::7, :3] = 0.0  # skipped pairs
    assert pi.size >= 2 * CHUNK
    vel = rng.normal(size=(n, dof))
    out, forces = [], []
    for t in (1, 2):
        threads(t)
        diag, off, rhs = np.zeros((n, dof, dof)), np.zeros((pi.size, dof, dof)), np.zeros(n * dof)
        assemble_modes(pi, pj, sep, dist, coef, dof, 0.7, -0.2, diag, off, rhs)
        out.append((diag, off, rhs))
        stress, force = np.zeros((3, 3)), np.zeros((pi.size, 3))
        diss = mode_forces(pi, pj, sep, dist, coef, dof, 0.7, -0.2, vel, stress, force)
        forces.append((np.array([diss]), stress, force))
    for a, b in [*zip(*out), *zip(*forces)]:
        assert np.array_equal(a, b)
    dense, rhs_np = np.zeros((n * dof, n * dof)), np.zeros(n * dof)
    strain_rate = np.array([[0, 0.35, 0], [0.35, 0, -0.1], [0, -0.1, 0]])  # E of rates (0.7, -0.2)
    for p, (i, j) in enumerate(zip(pi, pj)):
        m = mode_matrix_np(sep[p], coef[p], dof)
        idx = np.r_[i * dof:(i + 1) * dof, j * dof:(j + 1) * dof]
        dense[np.ix_(idx, idx)] += m
        affine = np.zeros(2 * dof)  # the pair's affine motion: U_j - U_i = E (c_i + c_j) n
        affine[dof:dof + 3] = strain_rate @ (sep[p] / dist[p]) * (coef[p, 3] + coef[p, 4])
        rhs_np[idx] -= m @ affine
    diag, off, rhs = out[0]
    assert np.abs(to_dense_np(diag, off, pi, pj) - dense).max() <= 1e-12 * np.abs(dense).max()
    assert np.abs(rhs - rhs_np).max() <= 1e-12 * np.abs(rhs_np).max()
    # the pair forces, stresslets and dissipation at random velocities, against the same twin
    (diss,), stress, force = forces[0]
    stress_np, diss_np = np.zeros((3, 3)), 0.0
    for p, (i, j) in enumerate(zip(pi, pj)):
        m = mode_matrix_np(sep[p], coef[p], dof)
        lever = (coef[p, 3] + coef[p, 4]) * sep[p] / dist[p]
        u = np.concatenate([vel[i], vel[j]])
        u[dof:dof + 3] += strain_rate @ lever
        f_i = -(m @ u)[:3]
        np.testing.assert_allclose(force[p], f_i, rtol=1e-9, atol=1e-12 * np.abs(m).max() * np.abs(u).max())
        stress_np += 0.5 * (np.outer(f_i, lever) + np.outer(lever, f_i))
        diss_np += u @ m @ u
    np.testing.assert_allclose(stress, stress_np, rtol=1e-10)
    assert diss == pytest.approx(diss_np, rel=1e-10)


def _engines(*thread_counts: int, n: int = 400, **overrides):
    """Engines of the shipped steady-shear scene (one packing: the same seed) per thread count."""
    return [build_engine(small_scene(**{"system.n": n, "run.threads": t, **overrides})) for t in thread_counts]


@two_threads
def test_one_and_two_threads_agree_to_the_solver_tolerance():
    """Same packing, same scene: each step's velocities differ by no more than two solutions
    within ``tol`` of the same system can (``|dv| <= 2 tol |b| / lambda_min``, the one-body drag
    bounding A from below), so after 10 steps the positions stay within the sum of those bounds
    times the steps (``|b|`` holds the spring forces, so the bound grows with kn; measured at the
    shipped kn = 1e7: 3.8e-5 a against 2.2e-4, where one stick/slip state of ~15 differs in the
    10th step; 3e-6 against 3.7e-5 at 1e6), and the stress agrees to 0.1 %.

    Every solve runs to ``tol`` here (``friction_trial_tol = tol``): the shipped trial solves
    decide the stick/slip states on solutions good to 1e-3, where the two thread counts' rounding
    can already pick different states (admissible within the active set's 2 %, the stress then
    0.6 % apart), and this test is about the kernels, not the active set's path."""
    e1, e2 = _engines(1, 2, **{"run.friction_trial_tol": 1e-6})
    assert (e1.threads, e2.threads) == (1, 2)
    lam = np.linalg.eigvalsh(e1._one_body_diagonal()).min()

    def step_both():
        """One step of each engine: (dt, the velocity bound of that step's system, ev1, ev2)."""
        dt, ev1 = e1.step()[:2]
        return dt, 2 * e1.settings.tol * np.linalg.norm(e1.frame.rhs) / lam, ev1, e2.step()[1]

    dt, dv_max, ev1, ev2 = step_both()
    assert (e1._pcg.parts, e2._pcg.parts) == (1, 2)
    assert 0 < np.linalg.norm(ev1.vel - ev2.vel) <= dv_max
    drift = dt * dv_max
    for _ in range(9):
        dt, dv_max, ev1, ev2 = step_both()
        drift += dt * dv_max
    assert np.abs(e1.pos - e2.pos).max() <= drift
    s1, s2 = ev1.stress_hydro + ev1.stress_contact, ev2.stress_hydro + ev2.stress_contact
    assert abs(s1[0, 1] - s2[0, 1]) <= 1e-3 * abs(s1[0, 1])


@two_threads
def test_a_thread_count_is_bit_identical_run_to_run():
    e1, e2 = _engines(2, 2)
    ev1 = [e1.step()[1] for _ in range(6)]
    ev2 = [e2.step()[1] for _ in range(6)]
    assert np.array_equal(e1.pos, e2.pos) and np.array_equal(e1.vel, e2.vel)
    assert [ev.iterations for ev in ev1] == [ev.iterations for ev in ev2]
    assert np.array_equal(ev1[-1].stress_contact, ev2[-1].stress_contact)
    assert np.array_equal(ev1[-1].stress_hydro, ev2[-1].stress_hydro)


def test_run_threads_is_checked():
    from sim_server.scene_messages import SceneError

    with pytest.raises(SceneError, match="threads"):
        small_scene(**{"run.threads": -1})
    with pytest.raises(ValueError, match="at most"):
        build_engine(small_scene(**{"system.n": 20, "run.threads": numba.config.NUMBA_NUM_THREADS + 1}))
    eng = build_engine(small_scene(**{"system.n": 20, "run.threads": 0}))
    assert eng.threads == 1  # at most one thread per ROWS_PER_PART particles
    eng = build_engine(small_scene(**{"system.n": 200 * numba.config.NUMBA_NUM_THREADS, "run.threads": 0}))
    assert eng.threads == numba.config.NUMBA_NUM_THREADS

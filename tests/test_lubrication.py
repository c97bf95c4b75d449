"""Lubrication: analytic two-sphere results, Jeffrey-Onishi terms, frame invariance, symmetry."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim_server.kernels import lubrication as lub
from sim_server.kernels.blocks import to_dense_np
from sim_server.kernels.modes import assemble_modes, mode_forces

RNG = np.random.default_rng(42)


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _pair_arrays(sep, ai, aj):
    sep = np.asarray(sep, float)[None, :]
    r = np.linalg.norm(sep, axis=1)
    gap = 2 * (r - ai - aj) / (ai + aj)
    return (np.array([0]), np.array([1]), sep, r, gap, np.array([ai, aj], float))


def _coef(pi, pj, r, gap, radii, delta, cutoff, full, rigid=False):
    coef = np.zeros((1, 5))
    act = np.zeros(1, np.int8)
    lub.lubrication_coefficients(pi, pj, r, gap, radii, delta, cutoff, full, coef, act, rigid)
    return coef, act


def _assemble(sep, ai, aj, delta=1e-3, cutoff=0.5, full=True, dof=6, rates=(0.0, 0.0), rigid=False):
    pi, pj, s, r, gap, radii = _pair_arrays(sep, ai, aj)
    diag = np.zeros((2, dof, dof))
    off = np.zeros((1, dof, dof))
    rhs = np.zeros(2 * dof)
    coef, act = _coef(pi, pj, r, gap, radii, delta, cutoff, full, rigid)
    assemble_modes(pi, pj, s, r, coef, dof, rates[0], rates[1], diag, off, rhs)
    return to_dense_np(diag, off, pi, pj), rhs, act


def _forces(sep, ai, aj, vel, delta=1e-3, full=True, dof=6, rates=(0.0, 0.0), rigid=False):
    pi, pj, s, r, gap, radii = _pair_arrays(sep, ai, aj)
    stress = np.zeros((3, 3))
    f = np.zeros((1, 3))
    coef, _ = _coef(pi, pj, r, gap, radii, delta, 0.5, full, rigid)
    d = mode_forces(pi, pj, s, r, coef, dof, rates[0], rates[1], np.asarray(vel, float), stress, f)
    return f[0], stress, d


@pytest.mark.parametrize("a", [1.0, 1.4])
@pytest.mark.parametrize("h_dim", [1e-2, 1e-3])
def test_squeeze_force_equal_spheres(a, h_dim):
    """Two equal spheres approaching at v: F = (3/2) pi eta a^2 v / h to leading order."""
    v = 0.37
    sep = np.array([2 * a + h_dim, 0, 0])
    vel = np.zeros((2, 6))
    vel[0, 0], vel[1, 0] = 0.5 * v, -0.5 * v  # approaching along x
    f, _, _ = _forces(sep, a, a, vel, delta=1e-12, full=False)
    expected = 1.5 * math.pi * a**2 * v / h_dim
    # the force on i pushes it away from j (-x)
    assert f[0] == pytest.approx(-expected, rel=1e-7)  # delta = 1e-12 and round-off in h
    assert abs(f[1]) < 1e-12 and abs(f[2]) < 1e-12


@pytest.mark.parametrize("ai,aj", [(1.0, 1.0), (1.0, 1.4), (1.4, 1.0), (1.0, 2.0)])
def test_matches_jeffrey_onishi_leading_terms(ai, aj):
    """The three-mode resistance equals JO's X^A, Y^A, Y^B, Y^C leading terms (to O(h))."""
    n = _unit(RNG.normal(size=3))
    for gap in (1e-4, 1e-3):
        sep = n * (ai + aj) * (1 + gap / 2)
        m_model = lub.pair_resistance_np(sep, ai, aj, delta=1e-3)
        m_jo = lub.jeffrey_onishi_matrix_np(sep, ai, aj, delta=1e-3)
        scale = np.abs(m_jo).max()
        assert np.abs(m_model - m_jo).max() < 5 * gap * scale
        # the rotation blocks carry only log terms: check them separately, at their own scale
        rot = np.ix_(range(3, 12), range(3, 12))
        assert np.abs(m_model[rot] - m_jo[rot]).max() < 5 * gap * np.abs(m_jo[rot]).max() + 1e-12


@pytest.mark.parametrize("full", [True, False])
@pytest.mark.parametrize("dof", [6, 3])
def test_kernel_matches_numpy_twin(full, dof):
    ai, aj = 1.0, 1.4
    sep = _unit(RNG.normal(size=3)) * (ai + aj) * 1.05
    m_kernel, _, act = _assemble(sep, ai, aj, full=full, dof=dof)
    m_np = lub.pair_resistance_np(sep, ai, aj, full=full, dof=dof)
    assert act[0] == 1
    np.testing.assert_allclose(m_kernel, m_np, rtol=1e-12, atol=1e-9)


def test_symmetric_positive_semidefinite():
    for _ in range(20):
        ai, aj = RNG.choice([1.0, 1.4], size=2)
        gap = 10 ** RNG.uniform(-5, -0.4)
        sep = _unit(RNG.normal(size=3)) * (ai + aj) * (1 + gap / 2)
        m, _, _ = _assemble(sep, ai, aj)
        np.testing.assert_allclose(m, m.T, rtol=0, atol=1e-9 * np.abs(m).max())
        assert np.linalg.eigvalsh(m).min() > -1e-9 * np.abs(m).max()


def test_rigid_motion_costs_nothing():
    """Rigid form: rigid translation and rigid rotation of a pair give zero force, torque and
    dissipation (the JO form's rotation residual is checked in test_lubrication_jo.py)."""
    ai, aj = 1.0, 1.4
    sep = _unit([0.3, -0.8, 0.5]) * (ai + aj) * 1.002
    m = lub.pair_resistance_np(sep, ai, aj, rigid=True)
    xi, xj = np.zeros(3), sep
    for _ in range(5):
        u, w = RNG.normal(size=3), RNG.normal(size=3)
        rigid = np.concatenate([u + np.cross(w, xi), w, u + np.cross(w, xj), w])
        assert np.abs(m @ rigid).max() < 1e-10 * np.abs(m).max()
        vel = rigid.reshape(2, 6)
        f, _, d = _forces(sep, ai, aj, vel, rigid=True)
        assert np.abs(f).max() < 1e-8 and abs(d) < 1e-8


@pytest.mark.parametrize("rigid", [True, False])
def test_newton_third_law_and_angular_momentum(rigid):
    """Generalised pair forces: F_j = -F_i; the total torque about the origin vanishes in the rigid
    form and is ``(r - a_i - a_j) n x F_j`` in the JO form (its truncation at O(h))."""
    ai, aj = 1.4, 1.0
    sep = _unit([1, 2, -0.5]) * (ai + aj) * 1.01
    m = lub.pair_resistance_np(sep, ai, aj, rigid=rigid)
    vel = RNG.normal(size=12)
    gen = -m @ vel
    f_i, t_i, f_j, t_j = gen[0:3], gen[3:6], gen[6:9], gen[9:12]
    np.testing.assert_allclose(f_i, -f_j, atol=1e-9 * np.abs(gen).max())
    total_torque = t_i + t_j + np.cross(np.zeros(3), f_i) + np.cross(sep, f_j)
    r = np.linalg.norm(sep)
    expected = 0.0 if rigid else (r - ai - aj) * np.cross(sep / r, f_j)
    np.testing.assert_allclose(total_torque, expected, atol=1e-9 * np.abs(gen).max())


def test_affine_flow_rhs_equals_resistance_times_affine_velocity():
    """Rigid form: the background-flow term is -M U_inf for U_inf = Gamma x, Omega_inf =
    (rzy/2, 0, -rxy/2) (the JO form's is JO's R_FE : E, test_lubrication_jo.py)."""
    ai, aj = 1.0, 1.4
    sep = _unit([0.4, 0.7, -0.2]) * (ai + aj) * 1.03
    rates = (0.8, -0.35)
    m, rhs, _ = _assemble(sep, ai, aj, rates=rates, rigid=True)
    gamma = np.array([[0, rates[0], 0], [0, 0, 0], [0, rates[1], 0]])
    om = np.array([rates[1] / 2, 0, -rates[0] / 2])
    x_i = np.array([3.0, 5.0, 7.0])
    x_j = x_i + sep
    u_inf = np.concatenate([gamma @ x_i, om, gamma @ x_j, om])
    np.testing.assert_allclose(rhs, -m @ u_inf, rtol=1e-10, atol=1e-8)


def test_force_along_line_from_stress_sign_in_shear():
    """A pair on the compressional axis of shear flow pushes apart and gives sigma_xy > 0."""
    ai = aj = 1.0
    sep = _unit([1, -1, 0]) * 2.01
    vel = np.zeros((2, 6))
    f, stress, d = _forces(sep, ai, aj, vel, rates=(1.0, 0.0))
    assert np.dot(f, sep) < 0  # force on i points away from j
    assert stress[0, 1] > 0 and d > 0


def test_cutoff_and_regularisation():
    ai = aj = 1.0
    far = np.array([2 * (1 + 0.6 / 2), 0, 0])  # gap 0.6 > cutoff 0.5
    m, rhs, act = _assemble(far, ai, aj, rates=(1, 0))
    assert act[0] == 0 and not m[:6, 6:].any()
    # overlapping pair: coefficients stay at their h = 0 value, finite
    bx, by, br, ci, cj = lub.pair_coefficients(1.0, 1.0, 1.99, -0.01, 1e-3, True)
    np.testing.assert_allclose([bx, by, br, ci, cj], lub.pair_coefficients_np(1.0, 1.0, 1.99, -0.01, 1e-3))
    assert bx == pytest.approx(6 * math.pi * 0.25 / 1e-3)
    assert by == pytest.approx(math.pi * math.log(1e3))
    assert all(np.isfinite([bx, by, br, ci, cj])) and ci + cj == pytest.approx(2.0)
    assert sum(lub.pair_coefficients(1.0, 1.0, 1.99, -0.01, 1e-3, True, True)[3:]) == pytest.approx(1.99)

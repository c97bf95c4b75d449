"""Lubrication against an independent leading-order Jeffrey-Onishi (1984) pair, as LF_DEM writes it.

The reference below is written from JO's resistance functions (LF_DEM's normalisations, ``Lubrication
Coefficients``: X ~ 1/h_eff, Y ~ log(1/h_eff), h_eff = h + delta) and the textbook tensor forms of
A, B, C (resistance) and G, H, M (stresslet), without the kernels' mode machinery. Checked at gaps
1e-3 ... 0.49 and size ratios 1, 1.4, 1/1.4: the resistance, the affine force R_FE : E and the pair
stresslet (deviatoric part; JO's trace terms are dropped by LF_DEM too).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim_server.kernels import lubrication as lub
from sim_server.kernels.blocks import to_dense_np
from sim_server.kernels.modes import assemble_modes, mode_forces

GAPS = [1e-3, 1e-2, 0.1, 0.3, 0.49]
RATIOS = [(1.0, 1.0), (1.0, 1.4), (1.4, 1.0)]
DELTA = 1e-3
EPS = np.zeros((3, 3, 3))
EPS[0, 1, 2] = EPS[1, 2, 0] = EPS[2, 0, 1] = 1.0
EPS[0, 2, 1] = EPS[2, 1, 0] = EPS[1, 0, 2] = -1.0


# --- JO scalar functions (lambda = a_j / a_i) ---------------------------------------------------
def _g(name, l):
    p = 1 + l
    return {
        "XA": 2 * l**2 / p**3, "YA": 4 / 15 * l * (2 + l + 2 * l**2) / p**3,
        "YB": -1 / 5 * l * (4 + l) / p**2, "YC": 2 / 5 * l / p, "YC4": 4 / 5 * l**2 / p**4,
        "XG": 3 * l**2 / p**3, "YG": 1 / 10 * l * (4 - l + 7 * l**2) / p**3,
        "YH": 1 / 10 * l * (2 - l) / p**2, "YH5": 1 / 20 * l**2 * (1 + 7 * l) / p**2,
        "XM": 6 / 5 * l**2 / p**3, "XM4": 6 / 5 * l**3 / p**3,
        "YM": 6 / 25 * l * (1 - l + 4 * l**2) / p**3, "YM5": 3 / 50 * l**2 * (7 - 10 * l + 7 * l**2) / p**3,
    }[name]


def jo_scalars(ai, aj, h):
    """Dimensional (eta = 1) JO scalars, keyed (family, alpha, beta), alpha, beta in {1, 2}."""
    lam, il, s = aj / ai, ai / aj, ai + aj
    inv, lg = 1 / (h + DELTA), math.log(1 / (h + DELTA))
    u = 6 * math.pi  # LF_DEM's force unit 6 pi eta a
    c = {}
    for fam, sing in (("XA", inv), ("YA", lg)):
        c[fam, 1, 1] = u * ai * _g(fam, lam) * sing
        c[fam, 1, 2] = c[fam, 2, 1] = u * s / 2 * (-2 / (1 + lam)) * _g(fam, lam) * sing
        c[fam, 2, 2] = u * aj * _g(fam, il) * sing
    for fam, sing in (("YB", lg), ("XG", inv), ("YG", lg)):  # X_ab(l) = -X_{3-a,3-b}(1/l)
        c[fam, 1, 1] = u * 2 / 3 * ai**2 * _g(fam, lam) * sing
        c[fam, 1, 2] = u * s**2 / 6 * (-4 / (1 + lam) ** 2) * _g(fam, lam) * sing
        c[fam, 2, 1] = u * s**2 / 6 * (4 * lam**2 / (1 + lam) ** 2) * _g(fam, il) * sing
        c[fam, 2, 2] = -u * 2 / 3 * aj**2 * _g(fam, il) * sing
    c["YC", 1, 1] = u * 4 / 3 * ai**3 * _g("YC", lam) * lg
    c["YC", 1, 2] = c["YC", 2, 1] = u * s**3 / 6 * _g("YC4", lam) * lg
    c["YC", 2, 2] = u * 4 / 3 * aj**3 * _g("YC", il) * lg
    c["YH", 1, 1] = u * 4 / 3 * ai**3 * _g("YH", lam) * lg
    c["YH", 1, 2] = u * s**3 / 6 * (8 / (1 + lam) ** 3) * _g("YH5", lam) * lg
    c["YH", 2, 1] = u * s**3 / 6 * (8 * lam**3 / (1 + lam) ** 3) * _g("YH5", il) * lg
    c["YH", 2, 2] = u * 4 / 3 * aj**3 * _g("YH", il) * lg
    for fam, f4, sing in (("XM", "XM4", inv), ("YM", "YM5", lg)):
        c[fam, 1, 1] = u * 10 / 9 * ai**3 * _g(fam, lam) * sing
        c[fam, 1, 2] = c[fam, 2, 1] = u * 5 / 36 * s**3 * (8 / (1 + lam) ** 3) * _g(f4, lam) * sing
        c[fam, 2, 2] = u * 10 / 9 * aj**3 * _g(fam, il) * sing
    return c


def jo_tensors(n, c):
    """JO's A, B, C, G, H, M tensors per (alpha, beta) from the scalars ``c``."""
    d = np.eye(3)
    nn = np.outer(n, n)
    p = d - nn
    en = np.einsum("ijk,k->ij", EPS, n)
    t = {}
    for a in (1, 2):
        for b in (1, 2):
            t["A", a, b] = c["XA", a, b] * nn + c["YA", a, b] * p
            t["B", a, b] = c["YB", a, b] * en  # torque on a from U_b
            t["C", a, b] = c["YC", a, b] * p
            t["G", a, b] = (c["XG", a, b] * np.einsum("ij,k->ijk", nn - d / 3, n)
                            + c["YG", a, b] * (np.einsum("i,jk->ijk", n, d) + np.einsum("j,ik->ijk", n, d)
                                               - 2 * np.einsum("i,j,k->ijk", n, n, n)))
            t["H", a, b] = c["YH", a, b] * (np.einsum("i,jk->ijk", n, en) + np.einsum("j,ik->ijk", n, en))
            d0 = 1.5 * np.einsum("ij,kl->ijkl", nn - d / 3, nn - d / 3)
            d1 = 0.5 * (np.einsum("i,jl,k->ijkl", n, d, n) + np.einsum("j,il,k->ijkl", n, d, n)
                        + np.einsum("i,jk,l->ijkl", n, d, n) + np.einsum("j,ik,l->ijkl", n, d, n)
                        - 4 * np.einsum("i,j,k,l->ijkl", n, n, n, n))
            t["M", a, b] = c["XM", a, b] * d0 + c["YM", a, b] * d1
    return t


def jo_resistance(n, c):
    """(12, 12) resistance, unknowns [U_i, Omega_i, U_j, Omega_j], generalised force = -R U."""
    t = jo_tensors(n, c)
    r = np.zeros((12, 12))
    for a in (1, 2):
        for b in (1, 2):
            ia, ib = 6 * (a - 1), 6 * (b - 1)
            r[ia:ia + 3, ib:ib + 3] = t["A", a, b]
            r[ia + 3:ia + 6, ib:ib + 3] = t["B", a, b]
            r[ib:ib + 3, ia + 3:ia + 6] = t["B", a, b].T  # B~ = B^T (reciprocal theorem)
            r[ia + 3:ia + 6, ib + 3:ib + 6] = t["C", a, b]
    return r


def jo_stresslet(n, c, vel, e):
    """Pair stresslet S_1 + S_2 = sum_ab [-G^ab U_b - H^ab Omega_b + M^ab : E] (non-affine velocities)."""
    t = jo_tensors(n, c)
    s = np.zeros((3, 3))
    for a in (1, 2):
        for b in (1, 2):
            u, w = vel[b - 1, :3], vel[b - 1, 3:]
            s += -t["G", a, b] @ u - t["H", a, b] @ w + np.einsum("ijkl,kl->ij", t["M", a, b], e)
    return s


def jo_affine_force(n, c, e):
    """R_FE : E, the generalised force of the strain on [F_i, T_i, F_j, T_j] (G~ = G^T, H~ = H^T)."""
    t = jo_tensors(n, c)
    out = np.zeros(12)
    for a in (1, 2):
        for b in (1, 2):
            out[6 * (a - 1):6 * (a - 1) + 3] += np.einsum("ijk,ij->k", t["G", b, a], e)
            out[6 * (a - 1) + 3:6 * (a - 1) + 6] += np.einsum("ijk,ij->k", t["H", b, a], e)
    return out


# --- the kernels, for one pair ------------------------------------------------------------------
def _kernel(n, ai, aj, h, rates, vel=None, rigid=False):
    sep = (n * (ai + aj) * (1 + h / 2))[None, :]
    r = np.linalg.norm(sep, axis=1)
    gap = 2 * (r - ai - aj) / (ai + aj)
    pi, pj, radii = np.array([0]), np.array([1]), np.array([ai, aj])
    coef, act = np.zeros((1, 5)), np.zeros(1, np.int8)
    lub.lubrication_coefficients(pi, pj, r, gap, radii, DELTA, 0.5, True, coef, act, rigid)
    diag, off, rhs = np.zeros((2, 6, 6)), np.zeros((1, 6, 6)), np.zeros(12)
    assemble_modes(pi, pj, sep, r, coef, 6, rates[0], rates[1], diag, off, rhs)
    stress, force = np.zeros((3, 3)), np.zeros((1, 3))
    v = np.zeros((2, 6)) if vel is None else vel
    diss = mode_forces(pi, pj, sep, r, coef, 6, rates[0], rates[1], v, stress, force)
    return to_dense_np(diag, off, pi, pj), rhs, stress, diss


def _dev(s):
    return s - np.trace(s) / 3 * np.eye(3)


def _strain(rates):
    e = np.zeros((3, 3))
    e[0, 1] = e[1, 0] = rates[0] / 2
    e[2, 1] = e[1, 2] = rates[1] / 2
    return e


RNG = np.random.default_rng(11)
N = RNG.normal(size=3)
N /= np.linalg.norm(N)


@pytest.mark.parametrize("ai,aj", RATIOS)
@pytest.mark.parametrize("h", GAPS)
def test_resistance_equals_jeffrey_onishi(ai, aj, h):
    m, _, _, _ = _kernel(N, ai, aj, h, (0.0, 0.0))
    ref = jo_resistance(N, jo_scalars(ai, aj, h))
    np.testing.assert_allclose(m, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    assert np.linalg.eigvalsh(m).min() > -1e-12 * np.abs(m).max()  # SPSD


@pytest.mark.parametrize("ai,aj", RATIOS)
@pytest.mark.parametrize("h", GAPS)
def test_affine_force_and_stresslet_equal_jeffrey_onishi(ai, aj, h):
    rates = (0.8, -0.3)
    e = _strain(rates)
    vel = RNG.normal(size=(2, 6))
    c = jo_scalars(ai, aj, h)
    m, rhs, stress, diss = _kernel(N, ai, aj, h, rates, vel)
    np.testing.assert_allclose(rhs, jo_affine_force(N, c, e), rtol=0, atol=1e-12 * np.abs(rhs).max())
    ref = jo_stresslet(N, c, vel, e)
    np.testing.assert_allclose(_dev(stress), _dev(ref), rtol=0, atol=1e-11 * np.abs(ref).max())
    # energy: the pair dissipates what the strain and the particle velocities put in
    gen = -m @ vel.reshape(-1) + rhs
    assert diss == pytest.approx(np.sum(stress * e) - gen @ vel.reshape(-1), rel=1e-10)


@pytest.mark.parametrize("h", GAPS)
def test_equal_sphere_squeeze_stresslet_analytic(h):
    """Two equal spheres on the extensional axis, no particle motion: S = (3 pi / 2)... i.e. the
    X^M term alone, S_xy-part = 2 X^M_11+12 (3/2)(n.E.n)(nn) with n.E.n = rate/2, written by hand."""
    n = np.array([1.0, 1.0, 0.0]) / math.sqrt(2)
    rates = (1.0, 0.0)
    _, _, stress, _ = _kernel(n, 1.0, 1.0, h, rates)
    # X^M_11 + X^M_12 = 6 pi (10/9 * 3/20 + 10/9 * 3/20) / h_eff = 2 pi / h_eff (leading, lambda = 1)
    xm = 2 * math.pi / (h + DELTA)
    nen = 0.5
    expected_xy = 2 * 1.5 * xm * nen * n[0] * n[1]  # both spheres
    # the Y^M (log) part adds (1/2) Y^M (n_x E_yk n_k + ... - 4 n n n n E) per sphere
    ym = 2 * 6 * math.pi * (10 / 9 * _g("YM", 1.0) + 5 / 36 * 8 * 8 / 8 * _g("YM5", 1.0)) * math.log(1 / (h + DELTA))
    e = _strain(rates)
    en = e @ n
    d1 = 0.5 * (n[0] * en[1] + n[1] * en[0] + n[0] * en[1] + n[1] * en[0] - 4 * n[0] * n[1] * (n @ en))
    expected_xy += ym * d1
    assert stress[0, 1] == pytest.approx(expected_xy, rel=1e-10)


@pytest.mark.parametrize("h", [1e-3, 0.1, 0.49])
def test_rigid_motions(h):
    """JO form: rigid translation costs nothing; a rigid rotation dissipates exactly
    beta_Y (r - a_i - a_j)^2 |P Omega|^2. The 'rigid' form puts both in the null space."""
    ai, aj = 1.0, 1.4
    sep = N * (ai + aj) * (1 + h / 2)
    m = lub.pair_resistance_np(sep, ai, aj)
    m_rigid = lub.pair_resistance_np(sep, ai, aj, rigid=True)
    by = lub.pair_coefficients_np(ai, aj, np.linalg.norm(sep), h, DELTA)[1]
    for _ in range(3):
        u, w = RNG.normal(size=3), RNG.normal(size=3)
        trans = np.concatenate([u, np.zeros(3), u, np.zeros(3)])
        assert np.abs(m @ trans).max() < 1e-10 * np.abs(m).max()
        rot = np.concatenate([np.zeros(3), w, np.cross(w, sep), w])
        pw = w - N * (N @ w)
        assert rot @ m @ rot == pytest.approx(by * (h * (ai + aj) / 2) ** 2 * (pw @ pw), rel=1e-9,
                                            abs=1e-13 * np.abs(m).max() * (rot @ rot))
        assert np.abs(m_rigid @ rot).max() < 1e-10 * np.abs(m_rigid).max()


def test_contact_dashpot_replaces_squeeze_and_splits():
    """LF_DEM's contact dashpot: at overlap 1/h_eff -> 4 kn tau (X family), log -> log + 6 kt tau_t
    (Y family); the split lubrication + dashpot sums to it; open gaps are untouched."""
    ai, aj = 1.0, 1.4
    radii = np.array([ai, aj])
    pi, pj = np.array([0, 0]), np.array([1, 1])
    r = np.array([(ai + aj) * 0.99, (ai + aj) * 1.01])
    gap = 2 * (r - ai - aj) / (ai + aj)
    cx, cy = 40.0, 3.0
    coef, dash, act = np.zeros((2, 5)), np.zeros((2, 5)), np.zeros(2, np.int8)
    lub.lubrication_coefficients(pi, pj, r, gap, radii, DELTA, 0.5, True, coef, act, False, cx, cy, dash)
    c = jo_scalars(ai, aj, 0.0)
    g1 = c["XA", 1, 1] * DELTA  # 6 pi a_i g1
    assert coef[0, 0] == 0.0 and dash[0, 0] == pytest.approx(g1 * cx)
    assert coef[0, 1] == pytest.approx(c["YA", 1, 1]) and dash[0, 1] == pytest.approx(c["YA", 1, 1] / math.log(1 / DELTA) * cy)
    assert not dash[1].any()
    ref = np.zeros(5)
    ref[:] = lub.pair_coefficients(ai, aj, r[1], gap[1], DELTA, True)
    np.testing.assert_allclose(coef[1], ref)

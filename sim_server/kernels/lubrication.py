"""Near-field lubrication between two unequal spheres, as three frame-invariant dissipative modes.

Leading singular terms of Jeffrey & Onishi (1984), with ``lambda = a_j / a_i``, gap
``h = 2 (r - a_i - a_j) / (a_i + a_j)`` regularised to ``h_eff = max(h, 0) + delta`` and cut off at
``h >= cutoff``. Dimensional (eta = 1) coefficients:

* squeeze   ``beta_X = 6 pi a_i g1(lambda) / h_eff``                        (X^A ~ 1/h)
* shear     ``beta_Y = 6 pi a_i g2_YA(lambda) L``,  ``L = max(log(1 / h_eff), 0)``   (Y^A, Y^B)
* rolling   ``beta_R = [8 pi a_i^3 g2_YC(lambda) - 6 pi a_i g2_YA(lambda) c_i^2] L``    (rest of Y^C)

The pair dissipates ``D = beta_X v_X^2 + beta_Y |v_Y|^2 + beta_R |v_R|^2`` with mode velocities,
in *total* (lab) velocities, n the unit vector from i to j and P = I - n n:

* ``v_X = n . (U_j - U_i)``                                          normal approach
* ``v_Y = P (U_j - U_i) + c_i n x Omega_i + c_j n x Omega_j``   gap shear
* ``v_R = P (Omega_i - Omega_j)``                                     rolling

The lever arms are ``c^_i = (2/3) a_i |g2_YB(lambda)| / g2_YA(lambda)``; JO's coefficients give
``c^_i + c^_j = a_i + a_j``. Two forms (``rigid``):

* ``rigid = False`` (default, "jeffrey-onishi"): ``c_i = c^_i``. Then ``M = sum_k beta_k g_k^T g_k``
  equals LF_DEM's leading-order JO matrices X^A (1/h), Y^A, Y^B, Y^C (log 1/h) at *every* gap (the
  rolling mode supplies C11, C22 and C12 at once because all three carry the same log), the affine
  force is JO's ``R_FE : E`` (X^G, Y^G) and the stresslet ``sym(F_i (x) (a_i + a_j) n)`` is JO's
  leading G, H, M stresslet (all checked against an independent numpy JO in
  ``tests/test_lubrication_jo.py``). M is symmetric positive semi-definite by construction and rigid
  translations are in its null space; a rigid rotation of the pair at distance r is not: it
  dissipates ``beta_Y (r - a_i - a_j)^2 |P Omega|^2`` = ``beta_Y (h (a_i + a_j) / 2)^2 |P Omega|^2``,
  as JO's truncated leading terms do (the exact resistance is non-singular there). A global
  rotation of the suspension costs nothing either way (only E enters the affine velocities).
* ``rigid = True``: ``c_i = r c^_i / (c^_i + c^_j)`` (sum r): also rigid rotations are in the null
  space (Ball & Melrose 1997's relative surface velocity), but away from contact Y^B scales as
  ``(1 + h/2)``, C11/C22/C12 and the affine stresslet (``(r / (a_i + a_j))^2``) drift from JO.

Both are SPSD; they coincide at contact. The background flow enters only through the affine mode
velocities ``v_X^inf = l n.E.n`` and ``v_Y^inf = l P E n`` with ``l = c_i + c_j`` (see
:mod:`sim_server.kernels.modes`).

Layout: a particle's unknowns are ``[U (3), Omega (3)]`` when rotation is on (``dof = 6``), else
``[U (3)]`` (``dof = 3``, rotations slaved to the vorticity). The pair's 12 (or 6) unknowns are
``[i-block, j-block]``.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# --- Jeffrey-Onishi leading-order functions (lambda = a_j / a_i) -----------------------------------


@njit(inline="always")
def g1_xa(lam):
    return 2.0 * lam * lam / (1.0 + lam) ** 3


@njit(inline="always")
def g2_ya(lam):
    return (4.0 / 15.0) * lam * (2.0 + lam + 2.0 * lam * lam) / (1.0 + lam) ** 3


@njit(inline="always")
def g2_yb(lam):
    return -(1.0 / 5.0) * lam * (4.0 + lam) / (1.0 + lam) ** 2


@njit(inline="always")
def g2_yc(lam):
    return (2.0 / 5.0) * lam / (1.0 + lam)


@njit(inline="always")
def g4_yc(lam):
    return (4.0 / 5.0) * lam * lam / (1.0 + lam) ** 4


@njit(inline="always")
def pair_coefficients(ai, aj, r, gap, delta, full, rigid=False, contact_x=0.0, contact_y=0.0):
    """Return ``(beta_X, beta_Y, beta_R, c_i, c_j)`` for one pair.

    ``rigid`` False (JO form): lever arms ``c^_i, c^_j`` (sum ``a_i + a_j``); True: scaled to sum
    ``r``. For an overlapping pair (``gap < 0``) a ``contact_x > 0`` replaces ``1 / h_eff`` (LF_DEM's
    normal contact dashpot ``4 kn tau``) and ``contact_y > 0`` is added to ``log(1 / h_eff)``
    (its tangential one, ``6 kt tau_t``). Squeeze-only (``full`` False) pairs keep their lever arms
    (they fix the affine length ``c_i + c_j``) with ``beta_Y = beta_R = 0``.
    """
    lam = aj / ai
    h_eff = max(gap, 0.0) + delta
    inv = 1.0 / h_eff
    log_term = max(math.log(1.0 / h_eff), 0.0)
    if gap < 0.0:
        if contact_x > 0.0:
            inv = contact_x
        log_term += contact_y
    beta_x = 6.0 * math.pi * ai * g1_xa(lam) * inv
    chat_i = (2.0 / 3.0) * ai * abs(g2_yb(lam)) / g2_ya(lam)
    chat_j = (2.0 / 3.0) * aj * abs(g2_yb(1.0 / lam)) / g2_ya(1.0 / lam)
    scale = r / (chat_i + chat_j) if rigid else 1.0
    if not full:
        return beta_x, 0.0, 0.0, chat_i * scale, chat_j * scale
    ya = 6.0 * math.pi * ai * g2_ya(lam)
    beta_y = ya * log_term
    beta_r = (8.0 * math.pi * ai ** 3 * g2_yc(lam) - ya * chat_i * chat_i) * log_term
    return beta_x, beta_y, max(beta_r, 0.0), chat_i * scale, chat_j * scale


@njit(parallel=True, cache=True)
def lubrication_coefficients(pi, pj, dist, gap, radii, delta, cutoff, full, coef, active, rigid=False,
                             contact_x=0.0, contact_y=0.0, dash=None):
    """Fill ``coef`` (m, 5) with ``(beta_X, beta_Y, beta_R, c_i, c_j)`` per listed pair (zeros beyond
    the cut-off) and ``active`` (m,) with 1 inside the cut-off.

    With ``dash`` (m, 5) given, overlapping pairs get LF_DEM's contact dashpot (``contact_x``,
    ``contact_y``, see :func:`pair_coefficients`) split off into ``dash``: ``coef`` keeps the
    lubrication proper (``beta_X = 0`` when the dashpot replaces it), ``dash`` the extra resistance,
    so that the two dissipations can be booked apart; ``coef + dash`` is the pair's resistance."""
    for p in prange(pi.shape[0]):
        if dash is not None:
            for k in range(5):
                dash[p, k] = 0.0
        if gap[p] >= cutoff:
            active[p] = 0
            for k in range(5):
                coef[p, k] = 0.0
            continue
        active[p] = 1
        ai, aj = radii[pi[p]], radii[pj[p]]
        bx, by, br, ci, cj = pair_coefficients(ai, aj, dist[p], gap[p], delta, full, rigid)
        if dash is not None and gap[p] < 0.0 and (contact_x > 0.0 or contact_y > 0.0):
            tx, ty, tr, _, _ = pair_coefficients(ai, aj, dist[p], gap[p], delta, full, rigid, contact_x, contact_y)
            if contact_x > 0.0:
                dash[p, 0] = tx
                bx = 0.0
            dash[p, 1] = ty - by
            dash[p, 2] = tr - br
            dash[p, 3] = ci
            dash[p, 4] = cj
        coef[p, 0] = bx
        coef[p, 1] = by
        coef[p, 2] = br
        coef[p, 3] = ci
        coef[p, 4] = cj


@njit(cache=True)
def with_dashpot(coef, dash, out):
    """``out`` (m, 5) = ``coef`` with the betas of ``dash`` added: the pair's whole resistance
    (lubrication and dashpot share the lever arms, and the resistance is linear in the betas)."""
    for p in range(coef.shape[0]):
        for k in range(3):
            out[p, k] = coef[p, k] + dash[p, k]
        out[p, 3] = coef[p, 3]
        out[p, 4] = coef[p, 4]


# --- numpy twins (reference for tests) -------------------------------------------------------------


def pair_coefficients_np(ai, aj, r, gap, delta, full=True, rigid=False):
    """Numpy twin of :func:`pair_coefficients` (without the contact dashpot)."""
    lam = aj / ai
    h_eff = max(gap, 0.0) + delta
    g1 = 2 * lam**2 / (1 + lam) ** 3
    bx = 6 * np.pi * ai * g1 / h_eff
    ya_f = lambda l: 4 / 15 * l * (2 + l + 2 * l * l) / (1 + l) ** 3  # noqa: E731
    yb_f = lambda l: -1 / 5 * l * (4 + l) / (1 + l) ** 2  # noqa: E731
    chat_i = 2 / 3 * ai * abs(yb_f(lam)) / ya_f(lam)
    chat_j = 2 / 3 * aj * abs(yb_f(1 / lam)) / ya_f(1 / lam)
    s = r / (chat_i + chat_j) if rigid else 1.0
    if not full:
        return bx, 0.0, 0.0, chat_i * s, chat_j * s
    log_term = max(np.log(1 / h_eff), 0.0)
    ya = 6 * np.pi * ai * ya_f(lam)
    yc = 2 / 5 * lam / (1 + lam)
    br = (8 * np.pi * ai**3 * yc - ya * chat_i**2) * log_term
    return bx, ya * log_term, max(br, 0.0), chat_i * s, chat_j * s


def pair_resistance_np(sep, ai, aj, delta=1e-3, full=True, dof=6, rigid=False):
    """The pair's lubrication resistance ``M`` ((2 dof, 2 dof)) from explicit mode vectors."""
    from .modes import mode_matrix_np

    sep = np.asarray(sep, dtype=float)
    r = np.linalg.norm(sep)
    gap = 2 * (r - ai - aj) / (ai + aj)
    return mode_matrix_np(sep, pair_coefficients_np(ai, aj, r, gap, delta, full, rigid), dof)


def jeffrey_onishi_matrix_np(sep, ai, aj, delta=1e-3):
    """JO's leading singular resistance matrix (12, 12) written term by term (reference for tests).

    Uses the textbook structure ``A = X^A nn + Y^A (I - nn)``, ``B~ = Y^B eps.n``, ``C = Y^C (I - nn)``
    with JO's normalisations (6 pi a_i, 4 pi a_i^2, 8 pi a_i^3 for 11; 3 pi (a_i+a_j),
    pi (a_i+a_j)^2, pi (a_i+a_j)^3 for 12), and the symmetry relations for 21 and 22.
    """
    sep = np.asarray(sep, dtype=float)
    r = np.linalg.norm(sep)
    n = sep / r
    lam = aj / ai
    h_eff = max(2 * (r - ai - aj) / (ai + aj), 0.0) + delta
    inv, log_term = 1 / h_eff, max(np.log(1 / h_eff), 0.0)
    g1 = lambda l: 2 * l**2 / (1 + l) ** 3  # noqa: E731
    ya = lambda l: 4 / 15 * l * (2 + l + 2 * l * l) / (1 + l) ** 3  # noqa: E731
    yb = lambda l: -1 / 5 * l * (4 + l) / (1 + l) ** 2  # noqa: E731
    yc = lambda l: 2 / 5 * l / (1 + l)  # noqa: E731
    y4c = lambda l: 4 / 5 * l**2 / (1 + l) ** 4  # noqa: E731
    nn = np.outer(n, n)
    proj = np.eye(3) - nn
    eps_n = np.array([[0, n[2], -n[1]], [-n[2], 0, n[0]], [n[1], -n[0], 0]])  # (eps . n)_{ab} = eps_abk n_k
    s = ai + aj
    # translation-translation
    a11 = 6 * np.pi * ai * (g1(lam) * inv * nn + ya(lam) * log_term * proj)
    a22 = 6 * np.pi * aj * (g1(1 / lam) * inv * nn + ya(1 / lam) * log_term * proj)
    a12 = 3 * np.pi * s * (-2 / (1 + lam)) * (g1(lam) * inv * nn + ya(lam) * log_term * proj)
    # rotation-translation: torque on alpha from U_beta is B^(alpha beta) = Y^B_{alpha beta} eps.n,
    # with Y^B_11 = 4 pi a_i^2 g2_YB(l), Y^B_12 = -pi s^2 (4/(1+l)^2) g2_YB(l),
    # Y^B_22 = -4 pi a_j^2 g2_YB(1/l), Y^B_21 = pi s^2 (4/(1+1/l)^2) g2_YB(1/l) * (-1)^... via symmetry.
    yb11 = 4 * np.pi * ai**2 * yb(lam) * log_term
    yb22 = -4 * np.pi * aj**2 * yb(1 / lam) * log_term
    yb12 = np.pi * s**2 * (-4 / (1 + lam) ** 2) * yb(lam) * log_term
    yb21 = -np.pi * s**2 * (-4 / (1 + 1 / lam) ** 2) * yb(1 / lam) * log_term
    b11, b12, b21, b22 = yb11 * eps_n, yb12 * eps_n, yb21 * eps_n, yb22 * eps_n
    c11 = 8 * np.pi * ai**3 * yc(lam) * log_term * proj
    c22 = 8 * np.pi * aj**3 * yc(1 / lam) * log_term * proj
    c12 = np.pi * s**3 * y4c(lam) * log_term * proj
    m = np.zeros((12, 12))
    # unknowns [U_i, Om_i, U_j, Om_j]; forces [F_i, T_i, F_j, T_j]
    m[0:3, 0:3], m[0:3, 6:9], m[6:9, 0:3], m[6:9, 6:9] = a11, a12, a12.T, a22
    m[3:6, 0:3], m[3:6, 6:9], m[9:12, 0:3], m[9:12, 6:9] = b11, b12, b21, b22
    m[0:3, 3:6], m[0:3, 9:12], m[6:9, 3:6], m[6:9, 9:12] = b11.T, b21.T, b12.T, b22.T
    m[3:6, 3:6], m[3:6, 9:12], m[9:12, 3:6], m[9:12, 9:12] = c11, c12, c12.T, c22
    return m

"""Contacts: Coulomb limit, sliding, tangent-plane springs under rotation, torque sign, twins."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim_server.kernels import contacts as ck


def _arrays(sep, ai, aj):
    sep = np.asarray(sep, float)[None, :]
    return np.array([0]), np.array([1]), sep, np.linalg.norm(sep, axis=1), np.array([ai, aj], float)


def _forces(sep, ai, aj, kn, kt, spring, dof=6, mu=1.0, sliding=0, direction=(0.0, 0.0, 0.0)):
    pi, pj, s, r, radii = _arrays(sep, ai, aj)
    rhs = np.zeros(2 * dof)
    stress = np.zeros((3, 3))
    f = np.zeros((1, 3))
    e, nc, mo = ck.contact_forces(pi, pj, s, r, radii, kn, kt, mu, dof, np.asarray(spring, float)[None, :],
                                  np.array([sliding], np.int8), np.asarray(direction, float)[None, :],
                                  rhs, stress, f)
    return rhs.reshape(2, dof), stress, e, nc, mo


def test_normal_force_repulsive_and_newton():
    kn = 1000.0
    sep = np.array([0, 1.98, 0])  # overlap 0.02 between two unit spheres
    gen, stress, e, nc, mo = _forces(sep, 1, 1, kn, 0.0, np.zeros(3))
    np.testing.assert_allclose(gen[0, :3], [0, -kn * 0.02, 0], atol=1e-12)
    np.testing.assert_allclose(gen[1, :3], -gen[0, :3])
    assert nc == 1 and mo == pytest.approx(0.02) and e == pytest.approx(0.5 * kn * 0.02**2)
    assert -np.trace(stress) > 0  # repulsion gives positive pressure


def test_torque_sign_is_r_cross_f_at_contact_point():
    """Spring pulling i along +x at its top (n = +y): torque on i is (a_i n) x F = -a_i F z."""
    kt = 500.0
    ai, aj = 1.0, 1.4
    r = 2.39
    sep = np.array([0, r, 0])
    u = np.array([1e-3, 0, 0])
    gen, _, _, _, _ = _forces(sep, ai, aj, 1e4, kt, u)
    li, lj = r * ai / (ai + aj), r * aj / (ai + aj)
    ft = kt * u
    np.testing.assert_allclose(gen[0, :3] - gen[0, :3] * [0, 1, 0], ft, atol=1e-12)  # tangential part on i
    np.testing.assert_allclose(gen[0, 3:], np.cross(li * np.array([0, 1, 0]), ft), atol=1e-12)
    np.testing.assert_allclose(gen[1, 3:], np.cross(-lj * np.array([0, 1, 0]), -ft), atol=1e-12)
    assert gen[0, 5] < 0
    # twin
    f, ti, tj = ck.contact_pair_np(sep, ai, aj, 1e4, kt, u)
    np.testing.assert_allclose(gen[0, :3], f)
    np.testing.assert_allclose(gen[0, 3:], ti)
    np.testing.assert_allclose(gen[1, 3:], tj)
    # total angular momentum of the contact is conserved
    total = gen[0, 3:] + gen[1, 3:] + np.cross(sep, gen[1, :3])
    np.testing.assert_allclose(total, 0, atol=1e-12)


def _prepare(spring, sep, ai, aj, kn, kt, mu):
    pi, pj, s, r, radii = _arrays(sep, ai, aj)
    u = np.asarray(spring, float)[None, :].copy()
    sl = np.zeros(1, np.int8)
    d = ck.prepare_springs(pi, pj, s, r, radii, kn, kt, mu, u, sl, np.zeros((1, 3)))
    return u[0], bool(sl[0]), d


def test_coulomb_limit_and_sliding():
    kn, kt, mu = 1e4, 5e3, 0.5
    sep = np.array([1.99, 0, 0])
    overlap = 0.01
    limit = mu * kn * overlap / kt  # largest |u|
    u, sliding, d = _prepare([0, 0.5 * limit, 0], sep, 1, 1, kn, kt, mu)
    assert not sliding and d == 0 and np.linalg.norm(u) == pytest.approx(0.5 * limit)
    u, sliding, d = _prepare([0, 3 * limit, 0], sep, 1, 1, kn, kt, mu)
    assert sliding
    assert kt * np.linalg.norm(u) == pytest.approx(mu * kn * overlap)
    assert d == pytest.approx(0.5 * kt * ((3 * limit) ** 2 - limit**2))
    twin = ck.coulomb_clip_np([0, 3 * limit, 0], sep, 1, 1, kn, kt, mu)
    np.testing.assert_allclose(u, twin[0])
    assert twin[1] and twin[2] == pytest.approx(d)
    # mu = 0: no tangential load survives; open contact: reset
    u, _, _ = _prepare([0, 1e-4, 0], sep, 1, 1, kn, kt, 0.0)
    assert not u.any()
    u, _, _ = _prepare([0, 1e-4, 0], np.array([2.01, 0, 0]), 1, 1, kn, kt, mu)
    assert not u.any()


def test_spring_follows_rigid_rotation_in_tangent_plane():
    """Rotate a contacting pair rigidly about z in many small steps: the spring stays in the tangent
    plane, keeps its length, and turns with the pair."""
    kn, kt, mu = 1e4, 5e3, 1.0
    ai, aj = 1.0, 1.4
    r = 2.38
    omega = 1.0
    u = np.array([0.0, 2e-4, 3e-4])  # tangent to n = x
    steps, total_angle = 2000, 0.5 * math.pi
    dt = total_angle / omega / steps
    length0 = np.linalg.norm(u)
    for k in range(steps + 1):
        ang = omega * k * dt
        n = np.array([math.cos(ang), math.sin(ang), 0.0])
        sep = r * n
        u, sliding, _ = _prepare(u, sep, ai, aj, kn, kt, mu)
        assert not sliding
        assert abs(u @ n) < 1e-12
        if k == steps:
            break
        # rigid rotation about z: velocities w x x, angular velocities w; no slip
        vel = np.zeros((2, 6))
        x_i, x_j = np.zeros(3), sep
        w = np.array([0, 0, omega])
        vel[0, :3], vel[1, :3] = np.cross(w, x_i), np.cross(w, x_j)
        vel[0, 3:], vel[1, 3:] = w, w
        pi, pj, s, rr, radii = _arrays(sep, ai, aj)
        slip = np.zeros((1, 4))
        vmax = ck.slip_velocities(pi, pj, s, rr, radii, 6, vel, np.zeros(3), 0.0, 0.0, slip)
        assert vmax < 1e-12
        spring = u[None, :].copy()
        ck.advance_springs(pi, pj, s, rr, radii, kn, kt, mu, spring, slip, dt, np.zeros(1, np.int8),
                           np.zeros((1, 3)), True)
        u = spring[0]
    assert np.linalg.norm(u) == pytest.approx(length0, rel=1e-9)
    # after a quarter turn about z the y component has turned into -x, z is unchanged
    np.testing.assert_allclose(u, [-2e-4, 0.0, 3e-4], atol=2e-6)


def test_spin_about_normal_turns_spring():
    """Both spheres spinning about n (rigid twist): the spring turns about n with them."""
    sep = np.array([2.0 - 1e-3, 0, 0])
    u = np.array([0, 1e-4, 0])
    vel = np.zeros((2, 6))
    vel[:, 3] = 2.0  # spin about x
    pi, pj, s, rr, radii = _arrays(sep, 1, 1)
    slip = np.zeros((1, 4))
    ck.slip_velocities(pi, pj, s, rr, radii, 6, vel, np.zeros(3), 0.0, 0.0, slip)
    spring = u[None, :].copy()
    ck.advance_springs(pi, pj, s, rr, radii, 1e4, 5e3, 1.0, spring, slip, 1e-3, np.zeros(1, np.int8),
                       np.zeros((1, 3)), True)
    np.testing.assert_allclose(spring[0], [0, 1e-4, 2e-3 * 1e-4], rtol=1e-9, atol=1e-15)


def test_implicit_damping_is_spring_times_dt():
    """The backward-Euler part of a sticking contact: kn dt along n, kt dt on the contact slip mode
    (lever arms summing to r), nothing tangential when sliding; symmetric PSD, rigid-motion free."""
    from sim_server.kernels.blocks import to_dense_np
    from sim_server.kernels.modes import assemble_modes, mode_matrix_np

    kn, kt, dt = 2e5, 1e5, 3e-4
    ai, aj = 1.0, 1.4
    sep = np.array([0.3, 2.3, -0.4])
    sep *= 2.39 / np.linalg.norm(sep)
    pi, pj, s, r, radii = _arrays(sep, ai, aj)
    for sliding, by in ((0, kt * dt), (1, 0.0)):
        coef = np.zeros((1, 5))
        ck.damping_coefficients(pi, pj, r, radii, kn, kt, dt, np.array([sliding], np.int8), coef)
        li, lj = r[0] * ai / (ai + aj), r[0] * aj / (ai + aj)
        np.testing.assert_allclose(coef[0], [kn * dt, by, 0.0, li, lj])
        diag, off, rhs = np.zeros((2, 6, 6)), np.zeros((1, 6, 6)), np.zeros(12)
        assemble_modes(pi, pj, s, r, coef, 6, 0.0, 0.0, diag, off, rhs)
        m = to_dense_np(diag, off, pi, pj)
        np.testing.assert_allclose(m, mode_matrix_np(sep, coef[0]), rtol=1e-12, atol=1e-9)
        w = np.array([0.2, -1.0, 0.5])
        rigid = np.concatenate([np.cross(w, np.zeros(3)), w, np.cross(w, sep), w])
        assert np.abs(m @ rigid).max() < 1e-9 * np.abs(m).max()
    # the tangential dashpot is exactly the spring's response to the contact slip over dt
    vel = np.zeros((2, 6))
    vel[1, 0] = 0.7  # j slides along x relative to i
    slip = np.zeros((1, 4))
    ck.slip_velocities(pi, pj, s, r, radii, 6, vel, np.zeros(3), 0.0, 0.0, slip)
    coef = np.zeros((1, 5))
    ck.damping_coefficients(pi, pj, r, radii, kn, kt, dt, np.zeros(1, np.int8), coef)
    gen = -mode_matrix_np(sep, coef[0]) @ vel.reshape(-1)
    n = sep / np.linalg.norm(sep)
    expected_t = kt * dt * slip[0, :3]
    expected_n = kn * dt * (n @ vel[1, :3]) * n
    np.testing.assert_allclose(gen[0:3], expected_t + expected_n, rtol=1e-10, atol=1e-12)


def _one_contact(slip_vec, spin=0.0):
    sep = np.array([1.99, 0.0, 0.0])  # overlap 0.01, n = x
    pi, pj, s, r, radii = _arrays(sep, 1, 1)
    slip = np.array([[*slip_vec, spin]], float)
    return pi, pj, s, r, radii, slip


def test_active_set_applies_coulomb_law_at_the_end_of_the_step():
    """Stick -> slide when the trial spring u + v dt leaves the cone (sliding along the trial
    direction); slide -> stick (frozen, state 2) when the slip runs against the sliding force;
    a sliding contact whose slip follows its force keeps sliding, its direction following the trial."""
    kn, kt, mu, dt = 1e4, 5e3, 0.5, 1e-3
    cone = mu * kn * 0.01 / kt  # largest |u| = 1e-2
    pi, pj, s, r, radii, slip = _one_contact([0.0, 0.0, 0.0])
    cases = [
        # (state, spring, slip, expected state, expected direction or None)
        (0, [0, 0.5 * cone, 0], [0, 0.4 * cone / dt, 0], 0, None),       # stays inside: sticks
        (0, [0, 0.5 * cone, 0], [0, 0.6 * cone / dt, 0], 1, [0, 1, 0]),  # leaves the cone: slides
        (1, [0, cone, 0], [0, -1.0, 0], 2, None),                        # slip reverses: sticks
        (1, [0, cone, 0], [0, 1.0, 1.0], 1, None),                       # follows: slides on
        (2, [0, cone, 0], [0, 50 * cone / dt, 0], 2, None),              # frozen for the step
    ]
    for state, spring, v, want, direction in cases:
        sl = np.array([state], np.int8)
        d = np.array([[0.0, 1.0, 0.0]])
        slip[0, :3] = v
        switches = ck.update_states(pi, pj, s, r, radii, kn, kt, mu, dt, np.array([spring], float), slip, sl, d)
        assert sl[0] == want and switches == int(want != state)
        if direction is not None:
            np.testing.assert_allclose(d[0], direction)
    # a contact that slides on turns its direction toward the trial spring u + v dt
    sl, d = np.array([1], np.int8), np.array([[0.0, 1.0, 0.0]])
    slip[0, :3] = [0, 0, 3 * cone / dt]
    ck.update_states(pi, pj, s, r, radii, kn, kt, mu, dt, np.array([[0, cone, 0]]), slip, sl, d)
    np.testing.assert_allclose(d[0], np.array([0, 1, 3]) / math.sqrt(10))


def test_return_mapping_keeps_sliding_springs_on_the_cone_and_dissipates_their_work():
    """A sliding contact ends on the cone along the trial spring; its sliding dissipation is the
    work of the Coulomb force mu kn delta t over the step less the spring energy it gained, and it
    is positive whenever the slip follows the force."""
    kn, kt, mu, dt = 1e4, 5e3, 0.5, 1e-3
    limit = mu * kn * 0.01
    cone = limit / kt
    pi, pj, s, r, radii, slip = _one_contact([0.0, 2.0, 1.0])
    u0 = np.array([[0.0, 0.6 * cone, 0.8 * cone]])  # on the cone: slid last step
    t = u0 / cone
    spring = u0.copy()
    diss, unpaid = ck.advance_springs(pi, pj, s, r, radii, kn, kt, mu, spring, slip, dt,
                                      np.array([1], np.int8), t, True)
    trial = u0[0] + slip[0, :3] * dt
    np.testing.assert_allclose(spring[0], cone * trial / np.linalg.norm(trial), rtol=1e-12)
    work = limit * (t[0] @ slip[0, :3]) * dt
    assert diss == pytest.approx(work, rel=1e-12) and diss > 0 and unpaid == 0  # |u| stays: no energy gained
    # a contact that starts sliding this step (from inside the cone) books the spring energy it gained
    u_in = np.array([[0.0, 0.0, 0.5 * cone]])
    spring = u_in.copy()
    diss, _ = ck.advance_springs(pi, pj, s, r, radii, kn, kt, mu, spring, slip, dt, np.array([1], np.int8), t, True)
    gained = 0.5 * kt * (cone**2 - u_in[0] @ u_in[0])
    assert np.linalg.norm(spring[0]) == pytest.approx(cone) and diss == pytest.approx(work - gained, rel=1e-12)
    # a sticking implicit spring just stretches; explicit stepping reports the unpaid kt |v dt|^2 / 2
    for implicit, expected in ((True, 0.0), (False, 0.5 * kt * 5.0 * dt**2)):
        spring = u0.copy()
        diss, unpaid = ck.advance_springs(pi, pj, s, r, radii, kn, kt, mu, spring, slip, dt,
                                          np.array([0], np.int8), t, implicit)
        np.testing.assert_allclose(spring[0], u0[0] + slip[0, :3] * dt, rtol=1e-12)
        assert diss == 0 and unpaid == pytest.approx(expected, rel=1e-12, abs=1e-300)


def test_sliding_contact_pushes_with_the_coulomb_force_along_its_direction():
    kn, kt, mu = 1e4, 5e3, 0.5
    sep = np.array([1.99, 0, 0])
    t = np.array([0.0, 0.6, 0.8])
    gen, _, e, _, _ = _forces(sep, 1, 1, kn, kt, [0, 1e-4, 0], mu=mu, sliding=1, direction=t)
    np.testing.assert_allclose(gen[0, 1:3], mu * kn * 0.01 * t[1:], rtol=1e-12)
    assert e == pytest.approx(0.5 * kn * 1e-4 + 0.5 * kt * 1e-8)  # energy is the stored spring's

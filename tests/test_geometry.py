"""Lees-Edwards geometry, cell-list neighbour search and the block solver, against numpy twins."""
from __future__ import annotations

import numpy as np
import pytest

from sim_server.geometry import le_shift, minimum_image_np, pair_geometry, wrap_positions, wrap_positions_np
from sim_server.kernels.blocks import block_inverse, block_matvec, pcg, to_csc, to_dense_np
from sim_server.neighbours import bin_by_cell, carry_pair_state, find_pairs, find_pairs_np

RNG = np.random.default_rng(7)


def test_le_shift_and_minimum_image():
    box = np.array([10.0, 8.0, 12.0])
    shift = le_shift(box, 0.3, -0.2)
    np.testing.assert_allclose(shift, [2.4, np.mod(-1.6, 12.0)])
    # j just above the top boundary, seen from i near the bottom: the image below is shifted by -shift
    d = np.array([[1.0, 7.5, 0.5]])
    out = minimum_image_np(d, box, shift)
    # z: 0.5 - 10.4 = -9.9, wrapped periodically to 2.1
    np.testing.assert_allclose(out, [[1.0 - 2.4, -0.5, 2.1]], atol=1e-12)


def test_wrap_applies_shift_and_matches_twin():
    box = np.array([10.0, 10.0, 10.0])
    shift = np.array([3.0, 1.5])
    pos = RNG.uniform(-5, 15, size=(200, 3))
    ref = wrap_positions_np(pos, box, shift)
    out = pos.copy()
    wrap_positions(out, box, shift)
    np.testing.assert_allclose(out, ref, atol=1e-12)
    assert (out >= 0).all() and (out < box).all()
    # one crossing of the top: x and z reduced by the shift
    p = np.array([[2.0, 10.5, 4.0]])
    wrap_positions(p, box, shift)
    np.testing.assert_allclose(p, [[9.0, 0.5, 2.5]])


def test_wrap_puts_round_off_at_zero_as_its_twin_does():
    """A coordinate a hair below 0 would wrap to L by round-off; both the kernel and its twin put it at 0."""
    box = np.array([10.0, 10.0, 10.0])
    shift = np.zeros(2)
    pos = np.array([[-1e-17, 3.0, 10.0], [5.0, -1e-300, 2.0]])
    out = pos.copy()
    wrap_positions(out, box, shift)
    np.testing.assert_array_equal(out, [[0.0, 3.0, 0.0], [5.0, 0.0, 2.0]])
    np.testing.assert_array_equal(wrap_positions_np(pos, box, shift), out)


def test_cell_list_bins_every_particle_in_its_cell_in_index_order():
    """The shared cell list (engine pair search and packing): cell c holds exactly the particles whose
    floor(x n / L) gives c, in ascending index, for a box with unequal cells per side."""
    box = np.array([12.0, 9.0, 15.0])
    ncell = np.array([4, 3, 5])
    pos = RNG.uniform(0, 1, size=(300, 3)) * box
    pos[0] = [0.0, 0.0, 0.0]
    pos[1] = np.nextafter(box, 0.0)  # the far corner stays in the last cell
    cell_start = np.empty(ncell.prod() + 1, dtype=np.int64)
    order = np.empty(300, dtype=np.int64)
    inv = ncell / box
    bin_by_cell(pos, inv[0], inv[1], inv[2], ncell[0], ncell[1], ncell[2], cell_start, order)
    coords = np.minimum((pos * inv).astype(np.int64), ncell - 1)
    expected = (coords[:, 0] * ncell[1] + coords[:, 1]) * ncell[2] + coords[:, 2]
    assert cell_start[0] == 0 and cell_start[-1] == 300
    assert sorted(order.tolist()) == list(range(300))
    for c in range(ncell.prod()):
        members = order[cell_start[c]:cell_start[c + 1]]
        assert members.tolist() == np.flatnonzero(expected == c).tolist()


@pytest.mark.parametrize("strains", [(0.0, 0.0), (0.37, 0.0), (0.0, -0.61), (1.23, 0.45)])
def test_cell_list_equals_brute_force_under_lees_edwards(strains):
    n = 600
    box = np.array([18.0, 18.0, 18.0])
    pos = RNG.uniform(0, 18.0, size=(n, 3))
    radii = np.where(RNG.random(n) < 0.5, 1.0, 1.4)
    shift = le_shift(box, *strains)
    pi, pj = find_pairs(pos, radii, box, shift, 1.25, 0.3)
    bi, bj = find_pairs_np(pos, radii, box, shift, 1.25, 0.3)
    assert set(zip(pi.tolist(), pj.tolist())) == set(zip(bi.tolist(), bj.tolist()))
    assert len(pi) == len(set(zip(pi.tolist(), pj.tolist())))  # no duplicates
    keys = pi * n + pj
    assert (np.diff(keys) > 0).all()  # sorted


def test_small_box_falls_back_to_all_pairs():
    box = np.array([6.0, 6.0, 6.0])
    pos = RNG.uniform(0, 6, size=(20, 3))
    radii = np.ones(20)
    shift = le_shift(box, 0.7, 0.2)
    pi, pj = find_pairs(pos, radii, box, shift, 1.25, 0.3)
    bi, bj = find_pairs_np(pos, radii, box, shift, 1.25, 0.3)
    assert set(zip(pi.tolist(), pj.tolist())) == set(zip(bi.tolist(), bj.tolist()))


def test_carry_pair_state():
    old = np.array([3, 7, 11])
    state = np.array([[1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0]])
    new = np.array([1, 7, 11, 20])
    out = carry_pair_state(old, state, new)
    np.testing.assert_allclose(out[:, 0], [0, 2, 3, 0])


def test_pair_geometry_gap():
    pos = np.array([[1.0, 0.2, 1.0], [1.0, 9.7, 1.0]])
    radii = np.array([1.0, 1.4])
    box = np.array([10.0, 10.0, 10.0])
    pi, pj = np.array([0]), np.array([1])
    sep, dist, gap = np.zeros((1, 3)), np.zeros(1), np.zeros(1)
    pair_geometry(pos, radii, box, np.zeros(2), pi, pj, sep, dist, gap)
    assert dist[0] == pytest.approx(0.5)
    assert gap[0] == pytest.approx(2 * (0.5 - 2.4) / 2.4)


def _random_spd_blocks(n, m, d):
    diag = np.zeros((n, d, d))
    for i in range(n):
        a = RNG.normal(size=(d, d))
        diag[i] = a @ a.T + 5 * d * np.eye(d)
    pi = RNG.integers(0, n - 1, m)
    pj = np.minimum(pi + 1 + RNG.integers(0, 3, m), n - 1)
    keep = pi < pj
    pi, pj = pi[keep], pj[keep]
    off = RNG.normal(size=(pi.size, d, d)) * 0.3
    return diag, off, pi, pj


@pytest.mark.parametrize("d", [3, 6])
def test_block_matvec_and_pcg_against_dense(d):
    diag, off, pi, pj = _random_spd_blocks(40, 60, d)
    a = to_dense_np(diag, off, pi, pj)
    # make it SPD with a diagonal shift (Gershgorin) — shift the blocks, not the dense copy
    shift = np.abs(a).sum(axis=1).max()
    diag += shift * np.eye(d)[None]
    a = to_dense_np(diag, off, pi, pj)
    x = RNG.normal(size=40 * d)
    y = np.empty_like(x)
    block_matvec(diag, off, pi, pj, x, y)
    np.testing.assert_allclose(y, a @ x, rtol=1e-12)
    np.testing.assert_allclose(to_csc(diag, off, pi, pj).toarray(), a)
    dinv = np.empty_like(diag)
    block_inverse(diag, dinv)
    b = RNG.normal(size=40 * d)
    sol = np.zeros_like(b)
    it, res = pcg(diag, off, pi, pj, dinv, b, sol, 1e-10, 500)
    assert it > 0 and res <= 1e-10
    np.testing.assert_allclose(sol, np.linalg.solve(a, b), rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("dof", [3, 6])
def test_speed_stats_match_the_twin_and_the_definitions(dof):
    """The step control's largest speeds and the drag's sums, against numpy and against the
    particle that sets each maximum."""
    from sim_server.kernels.speeds import speed_stats, speed_stats_np

    vel = RNG.normal(size=(300, dof))
    radii = RNG.uniform(1.0, 1.4, 300)
    vel[17, :3] = [5.0, -4.0, 3.0]  # the fastest translation, |U| = sqrt(50)
    out = speed_stats(vel, radii)
    np.testing.assert_allclose(out, speed_stats_np(vel, radii), rtol=1e-13)
    assert out[0] == pytest.approx(np.sqrt(50.0), rel=1e-15)
    if dof == 6:
        k = int(np.argmax(radii * np.linalg.norm(vel[:, 3:], axis=1)))
        assert out[1] == pytest.approx(radii[k] * np.linalg.norm(vel[k, 3:]), rel=1e-14)
    else:
        assert out[1] == 0.0 and out[3] == 0.0

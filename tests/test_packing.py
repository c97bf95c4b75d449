"""Tests for sim_server.packing: radii, box, overlap kernel and random packings."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sim_server import packing
from sim_server.packing import (
    PHI_MAX,
    Packing,
    bidisperse_radii,
    box_edge,
    max_overlap,
    random_packing,
)


def _phi(radii: np.ndarray, box: np.ndarray) -> float:
    return 4.0 / 3.0 * math.pi * float(np.sum(radii**3)) / float(np.prod(box))


def _kernel(pos, radii, box_length, ncell):
    """Call the numba kernel with freshly allocated scratch."""
    n = pos.shape[0]
    cell_start = np.empty(max(ncell, 1) ** 3 + 1, dtype=np.int64)
    order = np.empty(n, dtype=np.int64)
    forces = np.full((n, 3), np.nan)  # must be overwritten
    energy, delta = packing._overlap_forces(
        np.ascontiguousarray(pos), radii, box_length, ncell, cell_start, order, forces
    )
    return forces, energy, delta


# --------------------------------------------------------------------------- #
# radii and box
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("n", [1, 2, 3, 7, 100, 1001, 4000])
@pytest.mark.parametrize("size_ratio", [1.4, 2.0])
def test_equal_volume_radii(n, size_ratio):
    radii = bidisperse_radii(n, size_ratio, "equal-volume")
    assert radii.shape == (n,) and radii.dtype == np.float64
    r3 = size_ratio**3
    n_small = int(np.sum(radii == 1.0))
    assert n_small + int(np.sum(radii == size_ratio)) == n
    assert n_small == round(n * r3 / (1 + r3))
    # small first, then large
    assert np.all(radii[:n_small] == 1.0) and np.all(radii[n_small:] == size_ratio)
    # the split is the integer closest to equal species volumes
    imbalance = [abs(k - r3 * (n - k)) for k in range(n + 1)]
    assert abs(n_small - r3 * (n - n_small)) == pytest.approx(min(imbalance))


def test_equal_volume_split_1000():
    radii = bidisperse_radii(1000)  # defaults: 1.4, equal-volume
    assert np.sum(radii == 1.0) == 733 and np.sum(radii == 1.4) == 267
    v_small = np.sum(radii[radii == 1.0] ** 3)
    v_large = np.sum(radii[radii == 1.4] ** 3)
    assert abs(v_small - v_large) < 1.4**3  # within one particle


@pytest.mark.parametrize("n", [1, 2, 7, 500])
def test_equal_number_radii(n):
    radii = bidisperse_radii(n, 1.4, "equal-number")
    assert np.sum(radii == 1.0) == n // 2
    assert np.sum(radii == 1.4) == n - n // 2
    assert np.all(np.diff(radii) >= 0.0)


def test_monodisperse_radii():
    assert np.all(bidisperse_radii(11, 1.0) == 1.0)


@pytest.mark.parametrize("phi", [1e-3, 0.3, 0.55, 0.62, 0.639])
@pytest.mark.parametrize("mixture", ["equal-volume", "equal-number"])
def test_box_edge_gives_phi(phi, mixture):
    radii = bidisperse_radii(777, 1.4, mixture)
    edge = box_edge(radii, phi)
    assert _phi(radii, np.full(3, edge)) == pytest.approx(phi, rel=1e-14, abs=0.0)


# --------------------------------------------------------------------------- #
# kernel vs numpy twin, max_overlap
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize(
    "n, box_length, seed",
    [
        (400, 20.0, 0),  # cell list, 7 cells per side
        (150, 9.0, 1),  # cell list, 3 cells per side (smallest allowed)
        (60, 8.0, 2),  # all pairs, minimum image only
        (12, 4.0, 3),  # all pairs, pairs touching through several images
        (2, 2.9, 4),
    ],
)
def test_kernel_matches_numpy_twin(n, box_length, seed):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0.0, box_length, size=(n, 3))
    radii = rng.choice([1.0, 1.4], size=n)
    ncell = packing._cells_per_side(box_length, 2.0 * radii.max(), n)
    if box_length == 20.0:
        assert ncell == 7
    elif box_length == 9.0:
        assert ncell == 3
    else:
        assert ncell == 0
    f_ref, e_ref, d_ref = packing._overlap_forces_numpy(pos, radii, box_length)
    assert e_ref > 0.0
    for m in {ncell, 0}:  # the all-pairs path must agree too
        forces, energy, delta = _kernel(pos, radii, box_length, m)
        np.testing.assert_allclose(forces, f_ref, rtol=0.0, atol=1e-12)
        assert energy == pytest.approx(e_ref, rel=1e-12, abs=1e-12)
        assert delta == pytest.approx(d_ref, rel=0.0, abs=1e-12)
        # forces are minus the gradient of the energy: they sum to zero
        np.testing.assert_allclose(forces.sum(axis=0), 0.0, atol=1e-10)


def test_twin_forces_are_energy_gradient():
    rng = np.random.default_rng(5)
    box_length = 7.0
    pos = rng.uniform(0.0, box_length, size=(30, 3))
    radii = rng.choice([1.0, 1.4], size=30)
    forces, _, _ = packing._overlap_forces_numpy(pos, radii, box_length)
    h = 1e-6
    for i, k in [(0, 0), (3, 1), (17, 2)]:
        plus, minus = pos.copy(), pos.copy()
        plus[i, k] += h
        minus[i, k] -= h
        e_p = packing._overlap_forces_numpy(plus, radii, box_length)[1]
        e_m = packing._overlap_forces_numpy(minus, radii, box_length)[1]
        assert forces[i, k] == pytest.approx(-(e_p - e_m) / (2 * h), abs=1e-6)


def test_max_overlap_two_spheres():
    box = np.full(3, 10.0)
    radii = np.array([1.0, 1.4])
    # 2.0 apart inside the box: overlap 2.4 - 2.0
    pos = np.array([[5.0, 5.0, 5.0], [7.0, 5.0, 5.0]])
    assert max_overlap(pos, radii, box) == pytest.approx(0.4, abs=1e-12)
    # across the periodic boundary in x: 0.2 and 9.9 are 0.3 apart
    pos = np.array([[0.2, 5.0, 5.0], [9.9, 5.0, 5.0]])
    assert max_overlap(pos, radii, box) == pytest.approx(2.1, abs=1e-12)
    # across a corner: separation (0.6, 0.6, 0.6) through all three faces
    pos = np.array([[0.3, 0.3, 0.3], [9.7, 9.7, 9.7]])
    expected = 2.4 - math.sqrt(3 * 0.6**2)
    assert max_overlap(pos, radii, box) == pytest.approx(expected, abs=1e-12)
    # same pair given outside the box is wrapped first
    assert max_overlap(pos + 30.0, radii, box) == pytest.approx(expected, abs=1e-12)
    # far apart (4.5 > 2.4 in x, and the image is 5.5 away): no overlap
    pos = np.array([[1.0, 5.0, 5.0], [5.5, 5.0, 5.0]])
    assert max_overlap(pos, radii, box) == 0.0
    # just touching through the boundary (0.5 and 8.1 are 2.4 apart): zero to rounding
    pos = np.array([[0.5, 5.0, 5.0], [8.1, 5.0, 5.0]])
    assert max_overlap(pos, radii, box) == pytest.approx(0.0, abs=1e-12)
    # in units of the small radius
    pos = np.array([[5.0, 5.0, 5.0], [7.0, 5.0, 5.0]])
    assert max_overlap(pos, 2.0 * radii, box) == pytest.approx((4.8 - 2.0) / 2.0)
    # fewer than two particles
    assert max_overlap(np.zeros((1, 3)), np.ones(1), box) == 0.0


def test_max_overlap_matches_twin_in_big_box():
    rng = np.random.default_rng(6)
    box_length = 25.0
    pos = rng.uniform(0.0, box_length, size=(800, 3))
    radii = rng.choice([1.0, 1.4], size=800)
    _, _, d_ref = packing._overlap_forces_numpy(pos, radii, box_length)
    assert max_overlap(pos, radii, np.full(3, box_length)) == pytest.approx(d_ref, abs=1e-12)


# --------------------------------------------------------------------------- #
# random packings
# --------------------------------------------------------------------------- #


@pytest.fixture(scope="module")
def packings() -> dict[float, Packing]:
    return {
        0.3: random_packing(300, 0.3, seed=1),
        0.55: random_packing(500, 0.55, seed=2),
        0.62: random_packing(400, 0.62, seed=3),
    }


@pytest.mark.parametrize("phi", [0.3, 0.55, 0.62])
def test_random_packing_valid(packings, phi):
    p = packings[phi]
    n = p.radii.shape[0]
    assert isinstance(p, Packing)
    assert p.positions.shape == (n, 3) and p.positions.dtype == np.float64
    assert p.radii.shape == (n,) and p.box.shape == (3,)
    np.testing.assert_array_equal(p.radii, bidisperse_radii(n))
    assert p.box[0] == p.box[1] == p.box[2] == box_edge(p.radii, phi)
    assert np.all(p.positions >= 0.0) and np.all(p.positions < p.box)
    assert max_overlap(p.positions, p.radii, p.box) < 1e-3
    assert _phi(p.radii, p.box) == pytest.approx(phi, rel=1e-14, abs=0.0)
    assert p.phi == pytest.approx(phi, rel=1e-14, abs=0.0)
    assert p.n == n


def test_random_packing_is_frozen(packings):
    with pytest.raises(dataclasses.FrozenInstanceError):
        packings[0.3].positions = np.zeros((300, 3))


def test_random_packing_tighter_bound_and_other_mixtures():
    p = random_packing(200, 0.6, mixture="equal-number", size_ratio=1.4, seed=7,
                       max_overlap=1e-6)  # fmt: skip
    assert max_overlap(p.positions, p.radii, p.box) < 1e-6
    np.testing.assert_array_equal(p.radii, bidisperse_radii(200, 1.4, "equal-number"))
    p = random_packing(150, 0.62, size_ratio=1.0, seed=8)
    assert np.all(p.radii == 1.0)
    assert max_overlap(p.positions, p.radii, p.box) < 1e-3


@pytest.mark.parametrize("n, phi", [(1, 0.3), (2, 0.62), (10, 0.62), (40, 0.62)])
def test_random_packing_small_systems(n, phi):
    p = random_packing(n, phi, seed=0)
    assert max_overlap(p.positions, p.radii, p.box) < 1e-3
    assert np.all(p.positions >= 0.0) and np.all(p.positions < p.box)


def test_random_packing_deterministic(packings):
    a = random_packing(500, 0.55, seed=2)
    b = packings[0.55]
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.radii, b.radii)
    np.testing.assert_array_equal(a.box, b.box)
    c = random_packing(500, 0.55, seed=4)
    assert not np.array_equal(a.positions, c.positions)
    np.testing.assert_array_equal(a.radii, c.radii)


def test_random_packing_impossible_tiny_system_fails_fast():
    # Three spheres (1, 1, 1.4) cannot fill 62 % of a cubic periodic cell.
    with pytest.raises(RuntimeError, match=r"phi=0\.\d+.*overlap"):
        random_packing(3, 0.62)


def test_random_packing_out_of_budget(monkeypatch):
    monkeypatch.setattr(packing, "_WORK_BUDGET", 0)
    monkeypatch.setattr(packing, "_MIN_TOTAL_STEPS", 20)
    with pytest.raises(RuntimeError) as info:
        random_packing(200, 0.62, seed=0)
    message = str(info.value)
    assert "did not converge" in message and "phi=" in message and "overlap" in message


# --------------------------------------------------------------------------- #
# bad arguments
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(n=0), "n"),
        (dict(n=-5), "n"),
        (dict(n=2.5), "n"),
        (dict(n=True), "n"),
        (dict(size_ratio=0.9), "size_ratio"),
        (dict(size_ratio=float("nan")), "size_ratio"),
        (dict(mixture="equal-mass"), "mixture"),
    ],
)
def test_bidisperse_radii_bad_arguments(kwargs, name):
    args = dict(n=10, size_ratio=1.4, mixture="equal-volume") | kwargs
    with pytest.raises(ValueError, match=rf"^{name}\b"):
        bidisperse_radii(**args)


def test_unknown_mixture_is_named():
    with pytest.raises(ValueError, match="equal-mass"):
        bidisperse_radii(10, 1.4, "equal-mass")


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(n=0), "n"),
        (dict(n=3.0), "n"),
        (dict(phi=0.0), "phi"),
        (dict(phi=-0.1), "phi"),
        (dict(phi=PHI_MAX), "phi"),
        (dict(phi=0.7), "phi"),
        (dict(phi=float("inf")), "phi"),
        (dict(phi="0.5"), "phi"),
        (dict(size_ratio=0.5), "size_ratio"),
        (dict(mixture="random"), "mixture"),
        (dict(seed=-1), "seed"),
        (dict(seed=1.5), "seed"),
        (dict(max_overlap=0.0), "max_overlap"),
        (dict(max_overlap=-1e-3), "max_overlap"),
        (dict(max_overlap=float("nan")), "max_overlap"),
    ],
)
def test_random_packing_bad_arguments(kwargs, name):
    args = dict(n=20, phi=0.5) | kwargs
    with pytest.raises(ValueError, match=rf"^{name}\b"):
        random_packing(**args)


def test_random_packing_sphere_larger_than_box():
    with pytest.raises(ValueError, match="phi"):
        random_packing(1, 0.62)


@pytest.mark.parametrize(
    "radii, phi, match",
    [([], 0.5, "radii"), ([1.0, -1.0], 0.5, "radii"), ([1.0], 0.0, "phi"),
     ([1.0], 1.0, "phi")],
)  # fmt: skip
def test_box_edge_bad_arguments(radii, phi, match):
    with pytest.raises(ValueError, match=match):
        box_edge(np.array(radii), phi)


@pytest.mark.parametrize(
    "pos, radii, box, match",
    [
        (np.zeros((2, 2)), np.ones(2), np.full(3, 5.0), "positions"),
        (np.zeros((2, 3)), np.ones(3), np.full(3, 5.0), "radii"),
        (np.zeros((2, 3)), np.ones(2), np.array([5.0, 5.0, 6.0]), "box"),
        (np.zeros((2, 3)), np.ones(2), np.full(2, 5.0), "box"),
        (np.zeros((2, 3)), np.ones(2), np.full(3, -5.0), "box"),
        (np.full((2, 3), np.nan), np.ones(2), np.full(3, 5.0), "positions"),
    ],
)
def test_max_overlap_bad_arguments(pos, radii, box, match):
    with pytest.raises(ValueError, match=match):
        max_overlap(pos, radii, box)

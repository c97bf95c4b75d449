"""Measurement definitions (protocols.measurements) on synthetic inputs with known answers, and the
engine's primary-phase / power accounting (sim_server.simulation) on a tiny real run."""
from __future__ import annotations

import math

import numpy as np
import pytest

from protocols import measurements as M
from protocols.flows import AlternatingOscillatory


# ---------------------------------------------------------------------------------------------
# block averages
# ---------------------------------------------------------------------------------------------

def test_block_ratio_is_ratio_of_sums_with_block_error():
    num = np.array([1.0, 2, 3, 4, 5, 6, 7, 8, 9, 10])
    den = np.ones(10)
    r, sem = M.block_ratio(num, den, blocks=5)
    assert r == pytest.approx(5.5)
    blocks = np.array([1.5, 3.5, 5.5, 7.5, 9.5])
    assert sem == pytest.approx(blocks.std(ddof=1) / math.sqrt(5))
    # too short for 5 blocks: the error bar is unknown, not zero
    assert math.isnan(M.block_ratio(num[:9], den[:9], blocks=5)[1])


def test_block_average_weights_and_nan():
    v = np.array([1.0, 3.0, np.nan])
    w = np.array([1.0, 3.0, 1.0])
    mean, _ = M.block_average(v, w, blocks=1)
    assert mean == pytest.approx((1 + 9) / 4)


# ---------------------------------------------------------------------------------------------
# viscosity and dissipation on synthetic signals
# ---------------------------------------------------------------------------------------------

def test_window_viscosity_weights_by_strain_not_by_window():
    # two windows: rate 1 for 1 time unit with sigma 10, rate 3 for 1 time unit with sigma 60
    eta, _ = M.window_viscosity([10.0, 60.0], [1.0, 3.0], [1.0, 1.0], blocks=1)
    assert eta == pytest.approx(70.0 / 4.0)  # not the mean of 10 and 20


def test_dissipation_of_synthetic_so_signal():
    """sigma_xy = eta1 * rate, sigma_zy = eta3 * rate_zy(t) with rate_zy = g0 w cos(w t):
    W_xy = eta1 * rate and W_zy = eta3 (g0 w)^2 / (2 rate) per unit primary strain."""
    eta1, eta3, rate, g0, w = 40.0, 7.0, 1.0, 0.01, 300.0
    period = 2 * math.pi / w
    t = np.linspace(0.0, 20 * period, 200001)
    dt = np.diff(t)
    tm = 0.5 * (t[1:] + t[:-1])
    rzy = g0 * w * np.cos(w * tm)
    pxy = (eta1 * rate) * rate * np.ones_like(tm)
    pzy = (eta3 * rzy) * rzy
    out = M.dissipation_per_strain(pxy, pzy, dt, rate * dt)
    assert out["W_xy"] == pytest.approx(eta1 * rate, rel=1e-12)
    assert out["W_zy"] == pytest.approx(eta3 * (g0 * w) ** 2 / (2 * rate), rel=1e-6)
    assert out["W"] == pytest.approx(out["W_xy"] + out["W_zy"], rel=1e-12)
    # steady shear: W equals eta_r
    ss = M.dissipation_per_strain(pxy, 0 * pzy, dt, rate * dt)
    assert ss["W"] == pytest.approx(eta1)


def _ao_steps(flow: AlternatingOscillatory, cycles: int, eta_pri: float, osc_stress: float):
    """Per-step series of an AO protocol: sigma = eta_pri * rate in primary phases, a large
    unrelated stress in the oscillatory ones; steps never straddle a phase boundary."""
    t, ts, rs, ss = 0.0, [], [], []
    end = cycles * flow.period
    while t < end - 1e-15:
        nb = min(flow.next_boundary(t), end)
        for k in range(10):
            a, b = t + (nb - t) * k / 10, t + (nb - t) * (k + 1) / 10
            rxy, _ = flow.rates(a)
            ts.append(b - a)
            rs.append(rxy)
            ss.append(eta_pri * rxy if rxy != 0 else osc_stress)
        t = nb
    return np.array(ss), np.array(rs), np.array(ts)


def test_primary_phase_viscosity_ignores_the_oscillatory_phases():
    flow = AlternatingOscillatory(rate=1.0, gamma0=0.01, Gamma=0.01, n=1, alpha=0.8)
    sigma, rate, dt = _ao_steps(flow, cycles=12, eta_pri=25.0, osc_stress=1e3)
    eta, sem = M.primary_phase_viscosity(sigma, rate, dt)
    assert eta == pytest.approx(25.0, rel=1e-12)
    assert sem == pytest.approx(0.0, abs=1e-9)
    # the naive all-time ratio is something else (oscillatory-phase stress leaks in)
    assert np.sum(sigma * dt) / np.sum(rate * dt) > 100
    # primary time is (1 - alpha) of the total
    assert dt[rate != 0].sum() == pytest.approx(0.2 * dt.sum(), rel=1e-9)


# ---------------------------------------------------------------------------------------------
# geometry: G(h) on lattices, Lees-Edwards minimum image
# ---------------------------------------------------------------------------------------------

def _cubic_lattice(m: int, spacing: float):
    g = (np.arange(m) + 0.5) * spacing
    pos = np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T
    return pos, np.full(3, m * spacing)


def test_neighbour_count_on_simple_cubic_lattice():
    d, a = 2.2, 1.0
    pos, box = _cubic_lattice(6, d)
    radii = np.full(len(pos), a)
    h1 = 2 * (d - 2 * a) / (2 * a)  # nearest neighbours (6) at gap 0.2
    h2 = 2 * (math.sqrt(2) * d - 2 * a) / (2 * a)  # next (12) at sqrt(2) d
    g = M.neighbour_count(pos, radii, box, (0.0, 0.0), np.array([0.0, h1 - 1e-9, h1 + 1e-9, h2 + 1e-9]))
    np.testing.assert_allclose(g, [0.0, 0.0, 6.0, 18.0])
    assert M.neighbour_count(pos, radii, box, (0, 0), h1 + 1e-9) == pytest.approx(6.0)


def test_neighbour_count_respects_lees_edwards_shift():
    """Shift the image above by half a lattice spacing: a lattice plane at the top now faces the
    bottom plane offset by d/2, so the 1 neighbour across y (per boundary particle) at distance d
    becomes 4 at distance sqrt(d^2 + (d/2)^2)... checked against a brute-force image sum."""
    d, a = 2.2, 1.0
    pos, box = _cubic_lattice(5, d)
    radii = np.full(len(pos), a)
    shift = np.array([0.5 * d, 0.0])
    hs = np.array([0.2 + 1e-9, 0.6])
    g = M.neighbour_count(pos, radii, box, shift, hs)
    # brute force over explicit images: image (k, l, m) of the box sits at (k Lx + l sx, l Ly, m Lz + l sz)
    n = len(pos)
    gaps = []
    for i in range(n):
        for j in range(i + 1, n):
            best = math.inf
            for l in (-1, 0, 1):
                for k in (-2, -1, 0, 1, 2):
                    for m_ in (-1, 0, 1):
                        off = np.array([k * box[0] + l * shift[0], l * box[1], m_ * box[2] + l * shift[1]])
                        best = min(best, np.linalg.norm(pos[j] + off - pos[i]))
            gaps.append(2 * (best - 2 * a) / (2 * a))
    gaps = np.array(gaps)
    expect = [2 * np.sum(gaps <= h) / n for h in hs]
    np.testing.assert_allclose(g, expect)
    # and the shift really changes the count (the test can fail)
    assert not np.allclose(g, M.neighbour_count(pos, radii, box, (0.0, 0.0), hs))


def test_pair_gaps_refuse_a_box_too_small_for_the_minimum_image():
    pos, box = _cubic_lattice(2, 2.2)  # box 4.4: nearest image exact only below 2.2
    assert M.neighbour_count(pos, np.ones(8), box, (0, 0), 0.09) == 0.0  # reach 2.09: fine
    with pytest.raises(ValueError, match="too small"):
        M.neighbour_count(pos, np.ones(8), box, (0, 0), 0.5)  # reach 2.5


def test_minimum_image_matches_engine_twin():
    from sim_server.geometry import minimum_image_np

    rng = np.random.default_rng(3)
    box = np.array([7.0, 8.0, 9.0])
    d = rng.uniform(-12, 12, size=(200, 3))
    shift = np.array([2.3, 5.1])
    np.testing.assert_allclose(M.minimum_image(d, box, shift), minimum_image_np(d, box, shift))


# ---------------------------------------------------------------------------------------------
# irreversibility
# ---------------------------------------------------------------------------------------------

def test_irreversible_fraction_counts_against_each_radius():
    radii = np.array([1.0, 1.4, 1.0, 1.4])
    disp = np.zeros((4, 3))
    disp[0, 0] = 2e-5  # above 1e-5 * 1.0
    disp[1, 1] = 1.2e-5  # below 1e-5 * 1.4
    disp[2, 2] = 0.5e-5
    disp[3] = [1e-5, 1e-5, 0.0]  # |d| = 1.41e-5 > 1.4e-5
    assert M.irreversible_fraction(disp, radii) == pytest.approx(0.5)
    assert M.irreversible_fraction(disp, radii, threshold=1e-3) == 0.0


def test_cycle_displacements_undo_periodic_and_lees_edwards_wrapping():
    from sim_server.geometry import le_shift, wrap_positions_np

    rng = np.random.default_rng(7)
    box = np.array([6.0, 7.0, 8.0])
    n = 300
    start = rng.uniform(0, 1, size=(n, 3)) * box
    true = rng.normal(scale=0.4, size=(n, 3))  # net displacement over the "cycle"
    true[:20] = 0.0  # reversible particles
    true[20:40] *= 1e-7
    # particles near the top/bottom move across y: their wrapped positions jump by the LE shift
    strains = (0.83, 0.27)  # strains at the end (start and end shift equal for a full cycle)
    shift = le_shift(box, *strains)
    p0 = wrap_positions_np(start, box, shift)
    p1 = wrap_positions_np(p0 + true, box, shift)
    crossed = np.floor((p0 + true)[:, 1] / box[1]) != 0
    assert crossed.sum() > 5  # the wrapping is really exercised
    disp = M.cycle_displacements(p0, p1, box, shift)
    np.testing.assert_allclose(disp, true, atol=1e-9)
    frac = M.irreversible_fraction(disp, np.ones(n))
    assert frac == pytest.approx((n - 40) / n)
    # ignoring the LE shift gets the crossing particles wrong
    naive = M.cycle_displacements(p0, p1, box, (0.0, 0.0))
    assert np.abs(naive - true)[crossed].max() > 0.1


def test_cycle_displacements_remove_the_affine_part():
    box = np.array([10.0, 10.0, 10.0])
    p0 = np.array([[1.0, 2.0, 3.0], [4.0, 8.0, 6.0]])
    d_strain = (0.0, 0.05)
    p1 = p0.copy()
    p1[:, 2] += d_strain[1] * p0[:, 1]  # purely affine motion
    disp = M.cycle_displacements(p0, p1, box, (0.0, 0.5), d_strain)
    np.testing.assert_allclose(disp, 0.0, atol=1e-12)


def test_sliding_fraction():
    assert M.sliding_fraction(3, 12) == 0.25
    assert M.sliding_fraction(0, 0) == 0.0


# ---------------------------------------------------------------------------------------------
# the engine's accounting (simulation.py columns) on a tiny AO run
# ---------------------------------------------------------------------------------------------

def test_engine_primary_phase_and_power_columns_on_ao():
    from sim_server.scene import load_scene
    from sim_server.simulation import simulate

    scene = load_scene("ao", ["system.n=12", "system.phi=0.3", "run.preshear=0", "run.strain=0.04",
                              "run.sample_every=0.01", "protocol.alpha=0.6"])
    rows = simulate(scene).rows
    assert len(rows) == 4  # one window per AO cycle (Gamma = 0.01)
    for r in rows:
        # every window covers one whole cycle: (1 - alpha) of it in primary shear, strain Gamma
        assert r["t_primary"] == pytest.approx(0.4 * r["duration"], rel=1e-9)
        assert r["strain_primary"] == pytest.approx(0.01, rel=1e-9)
        assert r["eta_r_primary"] == pytest.approx(r["sigma_xy_primary"] / 2.5, rel=1e-9)  # rate 1/(1-alpha)
        assert (r["sigma_xy_primary"] == pytest.approx(1.0 * 2.5 + r["sigma_xy_hydro_primary"]
                                                       + r["sigma_xy_contact_primary"], rel=1e-9))
        # the cross shear costs power although its window-mean rate is ~0
        assert r["power_zy"] > 0 and abs(r["rate_zy"]) < 1e-6 * abs(r["power_zy"])
        assert r["power_xy"] > 0

"""The surrogate plant (protocols/surrogate.py): the paper's shape, exact first-order dynamics, noise."""
from __future__ import annotations

import math

import numpy as np
import pytest

from protocols import surrogate as sg

P = sg.SurrogateParams(a_lo=0.86, a_hi=0.42, omega_c=1.0, p=2.0, strain_scale=0.3)


def test_steady_state_has_the_papers_shape():
    w = np.logspace(-2, math.log10(20), 400)
    eta = sg.eta_ss(w, 0.55, P)
    assert np.all(np.diff(eta) < 0), "viscosity must fall as omega grows"
    # steepest on a log-omega axis near omega ~ 1 (omega_c)
    slope = -np.gradient(eta, np.log(w))
    assert 0.5 < w[np.argmax(slope)] < 2.0
    # levels off above ~6-10: less than 3 % of the drop is left at omega = 10
    lo, hi = sg.eta_lo(0.55, P), sg.eta_hi(0.55, P)
    assert (sg.eta_ss(10.0, 0.55, P) - hi) / (lo - hi) < 0.03
    assert sg.eta_ss(0.0, 0.55, P) == pytest.approx(lo)
    # the drop grows with phi (about a decade at 0.56 with these parameters)
    ratio = [sg.eta_lo(ph, P) / sg.eta_ss(10.0, ph, P) for ph in (0.50, 0.53, 0.55, 0.56)]
    assert np.all(np.diff(ratio) > 0)
    assert 5 < ratio[-1] < 15


def test_local_gain_matches_finite_differences_and_vanishes_at_the_ends():
    for w in (0.05, 0.5, 1.0, 2.0, 7.0):
        h = 1e-6
        fd = (sg.eta_ss(w + h, 0.55, P) - sg.eta_ss(w - h, 0.55, P)) / (2 * h)
        assert sg.d_eta_ss_d_omega(w, 0.55, P) == pytest.approx(fd, rel=1e-5)
        assert sg.d_eta_ss_d_omega(w, 0.55, P) < 0
    assert sg.d_eta_ss_d_omega(0.0, 0.55, P) == 0.0  # p > 1: no authority at omega = 0
    assert abs(sg.d_eta_ss_d_omega(20.0, 0.55, P)) < 0.01 * abs(sg.d_eta_ss_d_omega(1.0, 0.55, P))


def test_omega_for_eta_inverts_eta_ss():
    for w in (0.1, 0.7, 1.0, 3.0, 12.0):
        assert sg.omega_for_eta(sg.eta_ss(w, 0.55, P), 0.55, P) == pytest.approx(w, rel=1e-9)
    assert sg.omega_for_eta(1e9, 0.55, P) == 0.0
    assert sg.omega_for_eta(0.0, 0.55, P, omega_max=20.0) == 20.0


def test_step_relaxes_exponentially_in_strain_and_returns_the_window_average():
    st = sg.initial_state(0.0, 0.55, P)
    target = sg.eta_ss(3.0, 0.55, P)
    d = sg.relaxation_strain(3.0, P)  # one relaxation strain in one step
    st2, avg = sg.surrogate_step(st, 3.0, d, P, phi=0.55)
    assert st2.eta == pytest.approx(target + (st.eta - target) * math.exp(-1.0), rel=1e-12)
    assert avg == pytest.approx(target + (st.eta - target) * (1 - math.exp(-1.0)), rel=1e-12)
    assert st2.strain == pytest.approx(d)
    # many small steps give the same end state as one big one (exact discretisation)
    s = st
    for _ in range(100):
        s, _ = sg.surrogate_step(s, 3.0, d / 100, P, phi=0.55)
    assert s.eta == pytest.approx(st2.eta, rel=1e-12)


def test_relaxation_is_faster_at_high_frequency_about_twenty_cycles():
    slow = sg.relaxation_strain(0.0, P)
    assert slow == pytest.approx(P.strain_scale)
    taus = [sg.relaxation_strain(w, P) for w in (0.0, 0.5, 1.0, 3.0, 10.0)]
    assert np.all(np.diff(taus) < 0)
    # at high omega the OCS rate dominates: ~relax_cycles cycles of 2 pi gamma0 / omega strain each
    w = 1000.0
    cycles = sg.relaxation_strain(w, P) / (2 * math.pi * P.gamma0_ref / w)
    assert cycles == pytest.approx(P.relax_cycles, rel=0.01)
    assert sg.relaxation_strain(10.0, P.replace(relax_cycles=0.0)) == pytest.approx(P.strain_scale)


def test_noise_is_deterministic_when_seeded_absent_without_rng_and_has_the_set_level():
    pn = P.replace(noise_rel=0.1, noise_corr_strain=0.0)
    st = sg.initial_state(1.0, 0.55, pn)
    _, a = sg.simulate_open_loop(np.full(2000, 1.0), 0.05, pn, state=st, rng=np.random.default_rng(3))
    _, b = sg.simulate_open_loop(np.full(2000, 1.0), 0.05, pn, state=st, rng=np.random.default_rng(3))
    _, c = sg.simulate_open_loop(np.full(2000, 1.0), 0.05, pn, state=st)
    np.testing.assert_array_equal(a, b)
    assert np.allclose(c, st.eta)
    rel = a / st.eta - 1.0
    assert rel.std() == pytest.approx(0.1, rel=0.1)  # 2000 samples: s.e. of the std ~1.6 %
    # white noise averages down with the window; AR(1) noise is correlated over noise_corr_strain
    _, big = sg.simulate_open_loop(np.full(2000, 1.0), 0.2, pn, state=st, rng=np.random.default_rng(4))
    assert (big / st.eta - 1).std() == pytest.approx(0.05, rel=0.12)
    pc = pn.replace(noise_corr_strain=0.5)
    _, ar = sg.simulate_open_loop(np.full(4000, 1.0), 0.05, pc, state=st, rng=np.random.default_rng(5))
    r = ar / st.eta - 1
    assert np.corrcoef(r[:-1], r[1:])[0, 1] == pytest.approx(math.exp(-0.05 / 0.5), abs=0.05)


def test_params_round_trip_validate_and_rescale_noise():
    d = P.to_dict()
    assert sg.SurrogateParams.from_dict(d) == P
    with pytest.raises(ValueError, match="'colour'"):
        sg.SurrogateParams.from_dict({**d, "colour": 1})
    with pytest.raises(ValueError, match="strain_scale"):
        sg.SurrogateParams(strain_scale=0.0)
    with pytest.raises(ValueError, match="phi_hi"):
        sg.SurrogateParams(phi_lo=0.6, phi_hi=0.58)
    with pytest.raises(ValueError, match="phi"):
        sg.eta_ss(1.0, 0.59, P)  # jammed without OCS: outside the model
    q = P.replace(noise_rel=0.2, noise_n=50).for_n(200)
    assert q.noise_rel == pytest.approx(0.1) and q.noise_n == 200
    with pytest.raises(ValueError):
        sg.surrogate_step(sg.initial_state(0.0, None, P), 1.0, 0.0, P)


def test_default_params_are_usable_for_control():
    p = sg.DEFAULT_PARAMS
    lo, hi = sg.eta_lo(None, p), sg.eta_hi(None, p)
    assert lo > 2 * hi, "the default plant must have control authority (a real drop)"
    # the extruder-surrogate scene's set points (120, 200, 250) lie inside the reachable range
    for r in (120.0, 200.0, 250.0):
        assert hi < r < lo


def test_fit_recovers_parameters_from_synthetic_engine_like_data():
    """fit-surrogate's fitting step (no engine): data generated by a known surrogate."""
    from shearloop.fit_surrogate import FitSettings, GridPoint, fit_params

    true = sg.SurrogateParams(a_lo=0.9, a_hi=0.4, omega_c=1.2, p=2.0, strain_scale=0.25, noise_rel=0.05,
                              noise_ref_strain=0.05, k_zy=0.5)
    rng = np.random.default_rng(7)
    grid = []
    for w in (0.0, 0.5, 1.0, 2.0, 5.0, 10.0):
        eta = sg.eta_ss(w, 0.55, true)
        samples = eta * (1 + 0.05 * rng.standard_normal(20))
        grid.append(GridPoint(phi=0.55, omega=w, eta=float(samples.mean()), sem=float(samples.std() / math.sqrt(20)),
                              w=sg.dissipation_per_strain(eta, w, 0.55, true), samples=list(samples)))
    u = np.r_[np.zeros(20), np.full(60, 10.0)]
    s, y = sg.simulate_open_loop(u, 0.05, true, rng=rng, phi=0.55)
    settings = FitSettings(n=48, phis=(0.55,), omegas=(0.0, 0.5, 1.0, 2.0, 5.0, 10.0), step_from=0.0, step_to=10.0,
                           fit_shape=True)
    res = fit_params(grid, s - 20 * 0.05, y, settings)
    fp = res.params
    assert fp.omega_c == pytest.approx(1.2, rel=0.15)
    assert fp.strain_scale == pytest.approx(0.25, rel=0.25)
    assert sg.eta_lo(0.55, fp) == pytest.approx(sg.eta_lo(0.55, true), rel=0.05)
    assert sg.eta_hi(0.55, fp) == pytest.approx(sg.eta_hi(0.55, true), rel=0.1)
    assert fp.noise_rel == pytest.approx(0.05, rel=0.3)
    assert fp.k_zy == pytest.approx(0.5, rel=0.1)
